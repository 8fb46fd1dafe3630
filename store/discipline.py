"""The write discipline from a writer's side: a writer whose model is a fold of the log.

Every writer names, at each append, the position it expects of each stream of the batch (the
seq of the stream's last event that its fold has taken; ``Recorder.append(expected=...)``),
and the log checks it under its write lock in the append's transaction: a writer whose
streams another writer moved meanwhile is refused (:class:`ConcurrencyConflict`), nothing is
stored.  :class:`FoldWriter` keeps those positions for a writer with a fold of its own (the
service, the demo, an experiment), and finds the rows that other writers stored, so that the
writer folds them (or, where it cannot, says so) and never leaves a row both stored and
ignored:

    writer = FoldWriter(log, seen=result.last_seq)   # the replay folded the log up to there
    receipt = writer.append(events)                  # events the fold has taken already
    for stored in writer.others():                   # rows other writers stored meanwhile
        fold.apply(stored.event)
    ...
    except ConcurrencyConflict as conflict:          # the fold went past the log: put back
        writer.reload(fold, conflict.conflicts)      # those streams as the log has them,
        ...                                          # then fold others() and refuse the batch

or, for a batch of many streams, ``receipt, moved = writer.append_folded(fold, events)``:
the events of the ``moved`` streams are not stored and the fold holds those streams as the
log has them; the rest is stored.

``seen`` is the seq up to which every row is folded (or, for a stream the writer does not
follow, deliberately left: ``follows``); the positions of the streams it wrote or folded past
``seen`` are kept, and a snapshot records them (:meth:`FoldWriter.positions_for`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence

from sct_model.events import Event
from sct_model.fold import Fold
from sensorimotor.store.errors import ConcurrencyConflict
from sensorimotor.store.recorder import NO_STREAM, Receipt, Recorder, StoredEvent, Stream

__all__ = ["ConcurrencyConflict", "FoldWriter", "positions_of"]


def positions_of(
    recorder: Recorder, upto: int | None, streams: Iterable[Stream]
) -> dict[Stream, int]:
    """The position of each of ``streams`` as of seq ``upto`` (None: now); NO_STREAM for a
    stream without an event by then."""
    wanted = list(streams)
    out = dict.fromkeys(wanted, NO_STREAM)
    find = getattr(recorder, "positions", None)
    if callable(find):  # the SQL log: by its stream index
        out.update(find(upto=upto, streams=wanted))
        return out
    keep = set(wanted)
    for stored in recorder.read(0, upto):
        stream = (stored.event.run, stored.event.agent)
        if stream in keep:
            out[stream] = stored.seq
    return out


class FoldWriter:
    """Appends under the write discipline for a writer with a fold (module docstring).

    ``seen``: every row of the log at or before it has been folded (a replay's
    ``last_seq``).  ``follows(stream)``: whether the writer folds that stream's rows (a shard
    follows the agents it owns; default: every stream)."""

    def __init__(
        self,
        recorder: Recorder,
        seen: int = 0,
        *,
        follows: Callable[[Stream], bool] | None = None,
    ) -> None:
        self.recorder = recorder
        self.seen = seen
        self.follows = follows or _every
        self._positions: dict[Stream, int] = {}
        self._last = seen
        """The latest seq this writer knows of (its own appends', or a read's)."""
        self._behind = False
        """Whether other writers stored rows after ``seen`` that :meth:`others` has not
        handed over."""
        self.others_seen = 0
        """Rows of other writers handed over by :meth:`others` (a statistic)."""
        self._unstored: list[Event] = []
        """The batch of the latest append refused with a conflict (the fold took it)."""

    # -- the positions ------------------------------------------------------------------
    def expected(self, streams: Iterable[Stream]) -> dict[Stream, int]:
        """The position this writer expects of each of ``streams``."""
        wanted = list(dict.fromkeys(streams))
        missing = [s for s in wanted if s not in self._positions]
        if missing:
            self._positions.update(positions_of(self.recorder, self.seen, missing))
        return {s: self._positions[s] for s in wanted}

    def positions_for(self, fold: Fold) -> dict[Stream, int]:
        """The position of each stream of ``fold`` (what a snapshot of it records); call
        :meth:`others` first, so that it covers what other writers stored."""
        return {s: at for s, at in self.expected(fold.agents).items() if at != NO_STREAM}

    # -- appending ----------------------------------------------------------------------
    def append(self, events: Sequence[Event]) -> Receipt:
        """Append ``events`` (taken by the writer's fold already) naming the positions this
        writer expects; :class:`ConcurrencyConflict` where another writer moved one of their
        streams (nothing stored; see :meth:`reload`)."""
        expected = self.expected((e.run, e.agent) for e in events)
        try:
            receipt = self.recorder.append(events, expected=expected)
        except ConcurrencyConflict as conflict:
            self._behind = True
            self._last = max(self._last, conflict.last_seq)
            self._unstored = list(events)
            raise
        self._unstored = []
        self._positions.update(receipt.positions)
        if receipt.preceding > self._last:
            self._behind = True  # others stored rows since this writer last looked
        elif not self._behind:
            self.seen = max(self.seen, receipt.last_seq)
        self._last = max(self._last, receipt.last_seq)
        return receipt

    def append_folded(self, fold: Fold, events: Sequence[Event]) -> tuple[Receipt, set[Stream]]:
        """Append ``events``, which ``fold`` has taken already, under the discipline; the
        receipt, and the streams that other writers had moved: their events are not stored,
        and ``fold`` holds those streams as the log has them now (:meth:`reload`).  The
        events of the other streams are stored (a batch of several agents' events, say a
        service's burst, loses only those of the moved streams).  The caller then folds
        :meth:`others` and publishes nothing of the moved streams."""
        moved: set[Stream] = set()
        batch = list(events)
        while True:
            try:
                return self.append(batch), moved
            except ConcurrencyConflict as conflict:
                streams = set(conflict.conflicts)
                self.reload(fold, streams)
                moved |= streams
                batch = [e for e in batch if (e.run, e.agent) not in moved]

    def behind(self) -> bool:
        """Whether an append found rows of other writers that :meth:`others` has not handed
        over yet."""
        return self._behind

    def others(self, *, look: bool = False) -> Iterator[StoredEvent]:
        """The rows other writers stored after ``seen`` of the streams this writer follows,
        in seq order, for the writer to fold; ``seen`` moves past them.  Without ``look``,
        only where an append found some (:meth:`behind`); with it, the log is read (before a
        snapshot: it must cover everything)."""
        if not (self._behind or look):
            return
        high = self.seen
        for stored in self.recorder.read(self.seen):
            high = stored.seq
            stream = (stored.event.run, stored.event.agent)
            mine = self._positions.get(stream)
            if mine is not None and stored.seq <= mine:
                continue  # this writer's own row, or one it folded by reload
            if mine is None and not self.follows(stream):
                continue
            self._positions[stream] = stored.seq
            self.others_seen += 1
            yield stored
        self.seen = max(self.seen, high)
        self._last = max(self._last, high)
        self._behind = False

    def adopt(self, streams: Iterable[Stream], upto: int) -> None:
        """The writer's fold now holds ``streams`` as the log had them at seq ``upto`` (a
        shard took an agent and loaded it from the log): their positions from there."""
        self._positions.update(positions_of(self.recorder, upto, streams))

    def reload(
        self, fold: Fold, streams: Iterable[Stream], unstored: Sequence[Event] | None = None
    ) -> None:
        """Put ``streams`` in ``fold`` back as the log has them now (after a
        :class:`ConcurrencyConflict`: the fold took events the log then refused), by a
        replay of each; :meth:`others` then hands over the other writers' rows of the other
        streams.

        ``fold.events`` (the count of events the fold took) follows: each stream's count as
        the fold had it (the log's rows up to this writer's position of it, and the events
        of ``unstored`` of it: what the fold took and the log refused, by default the batch
        of the append that the conflict refused) is replaced by its count as the log has it
        now.  That holds where the fold took nothing else of those streams since."""
        from sensorimotor.store.replay import replay

        refused = self._unstored if unstored is None else list(unstored)
        upto = self.recorder.last_seq()
        for stream in streams:
            before = self.expected([stream])[stream]

            def folded(upto_seq: int, stream: Stream = stream) -> Fold:
                return replay(
                    self.recorder,
                    histories=fold.histories,
                    belief=fold.belief,
                    run=stream[0],
                    agent=stream[1],
                    upto=upto_seq,
                    progress=False,
                ).fold

            had = folded(before).events if before != NO_STREAM else 0
            had += sum(1 for e in refused if (e.run, e.agent) == stream)
            now = folded(upto)
            state = now.agents.get(stream)
            if state is None:
                fold.agents.pop(stream, None)
            else:
                fold.agents[stream] = state
            fold.events += now.events - had
            self._positions[stream] = positions_of(self.recorder, upto, [stream])[stream]
        self._unstored = [e for e in refused if (e.run, e.agent) not in set(streams)]
        self._behind = True
        self._last = max(self._last, upto)

    # -- for a writer whose fold runs ahead of its appends (a service's log thread) ------
    def writes(self) -> frozenset[Stream]:
        """The streams this writer has a position of (it appended to them, folded them or
        was told of them): another writer's row there moves a stream this writer's fold
        holds."""
        return frozenset(self._positions)

    def moved_to(self, positions: Mapping[Stream, int]) -> None:
        """Expect at least ``positions`` of those streams from now on (a writer that has
        them folded afresh from the log, as far as that at least: a row past it conflicts);
        a position never moves back."""
        for stream, at in positions.items():
            self._positions[stream] = max(self._positions.get(stream, NO_STREAM), at)

    def caught_up(self, upto: int) -> None:
        """Every row up to ``upto`` is folded now (or its stream is put back by a reload):
        ``seen`` moves there."""
        self.seen = max(self.seen, upto)
        self._last = max(self._last, upto)
        self._behind = False

    def forget(self, streams: Iterable[Stream]) -> None:
        """Drop the positions of ``streams`` (their fold left this writer; :meth:`adopt`
        them again before appending to them)."""
        for stream in streams:
            self._positions.pop(stream, None)


def _every(_stream: Stream) -> bool:
    return True

"""Replay: fold a log (all of it, a prefix up to seq N, one run, one agent, a set of streams)
into a fresh :class:`~sct_model.fold.Fold` with any history lengths and belief settings.

The fast path reads the log as numpy columns (:mod:`sensorimotor.store.scan`) and folds each
stretch of obs/action/reward events of one agent with ``Fold.apply_columns``; every other event
goes through ``Fold.apply`` at its place.  Agents are independent, so each agent's events are
folded in seq order, agent after agent (in the order of their first event).  With
``verify=True`` every event goes through ``Fold.apply``, which recomputes each recorded decision
from the state before it (the determinism check).  A snapshot of the same fold version and
scope, when there is one, replaces the prefix it covers.

An event the fold refuses (in a log written before the write-time rule, or by raw SQL) is
skipped and counted (``ReplayResult.skipped``), so that a log never keeps a replay or the
service from starting; ``strict=True`` raises :class:`LogError` naming it instead.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Collection, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
import numpy.typing as npt

from sct_model.belief import BeliefConfig
from sct_model.events import Kind, ObjectEvent
from sct_model.fold import Fold, FoldError, StepColumns
from sensorimotor.store.archive import segments
from sensorimotor.store.codec import column_versions
from sensorimotor.store.errors import BrokenEvent, LogError
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import Recorder, StoredEvent
from sensorimotor.store.scan import NotPacked, Scan, StreamScan, scan_log, stream_scan
from sensorimotor.store.snapshots import load_snapshot, save_snapshot, scope_of

DEFAULT_BELIEF = BeliefConfig()
MIN_CHUNK = 20_000
"""Fewest steps folded between two timeline samples (each cut costs the fold a merge)."""


@dataclass
class ReplayResult:
    """A replayed fold and how it was made."""

    fold: Fold
    last_seq: int
    """The last seq covered (the log's last, or ``upto``)."""
    folded: int
    """Events folded by this replay (those after the snapshot, if one was used)."""
    snapshot_seq: int | None
    """The seq of the snapshot the replay started from, None for a full replay."""
    vectorized: bool
    seconds: float
    timeline: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    skipped: list[tuple[int, str]] = field(default_factory=list)
    """(seq, reason) of every event the fold refused and the replay skipped."""
    """Per agent ("run/agent"): coarse belief samples, each {events (folded so far by this
    replay), episode, t, object (the current object label), belief: {h: {label: p}}, and
    with a mixture belief belief_mix: {label: p}}."""

    def report(self) -> dict[str, Any]:
        """A JSON-ready summary: per agent and h the distinct SMCs and contexts, the belief
        timeline, the determinism share (when verified)."""
        out: dict[str, Any] = {
            "last_seq": self.last_seq,
            "folded_events": self.folded,
            "snapshot_seq": self.snapshot_seq,
            "seconds": round(self.seconds, 3),
            "version_tag": self.fold.version_tag,
            "agents": self.fold.summary()["agents"],
            "timeline": self.timeline,
        }
        if self.fold.verify:
            out["determinism"] = self.fold.verify_stats()
        if self.skipped:
            out["skipped"] = {
                "count": len(self.skipped),
                "first": [{"seq": seq, "reason": why} for seq, why in self.skipped[:10]],
            }
        return out


class ReplayProgress(Protocol):
    """Where a replay tells how far it is (``sct replay`` draws a bar from it): a stage
    begins with the number of units it has (seq positions to read, rows to fold), then
    advances by the units done."""

    def start(self, what: str, total: int) -> None: ...

    def advance(self, n: int) -> None: ...


class _NoProgress:
    def start(self, what: str, total: int) -> None:
        pass

    def advance(self, n: int) -> None:
        pass


def replay(
    source: SqlLog | Recorder | str | None = None,
    *,
    histories: Sequence[int] | None = None,
    belief: BeliefConfig | None = DEFAULT_BELIEF,
    upto: int | None = None,
    run: str | None = None,
    agent: str | None = None,
    streams: Collection[tuple[str, str]] | None = None,
    verify: bool = False,
    use_snapshots: bool = True,
    save: bool = False,
    vectorized: bool = True,
    progress: ReplayProgress | Literal[False] | None = None,
    timeline_points: int = 0,
    strict: bool = False,
    overlap: bool = True,
) -> ReplayResult:
    """Fold the events of ``source`` (a log, a recorder, or a ``--db`` value) with
    ``upto``/``run``/``agent`` as filters into ``Fold(histories, belief, verify)``;
    ``streams``, a collection of (run, agent) pairs, keeps only those streams (resolved to
    stream ids once; one read of their rows folds them all).  A replay of ``streams`` starts
    from a snapshot of all streams (those streams taken from it) and saves none: a
    snapshot's scope is one run / agent or all.

    ``use_snapshots``: start from the latest valid snapshot (never with ``verify``, which
    must see every decision); ``save``: store a snapshot of the result.  ``progress``: told
    how far the replay is (None or False: nobody).  ``timeline_points``: record about that
    many belief samples per agent (0: none; sampling cuts the vectorized fold into more
    pieces, so it costs a little).  ``strict``: an event the fold refuses raises
    :class:`LogError` (default: it is skipped and listed in ``ReplayResult.skipped``); a
    strict replay ignores snapshots, which may cover skipped events.  ``overlap``: the rows of
    a log (or selection) of one stream in a SQLite file are folded while a thread reads the
    next ones (:class:`~sensorimotor.store.scan.StreamScan`); the result is the same.

    One path folds every replay (:func:`_fold_pieces`); what differs is how the log is read
    into pieces: stretches of step columns and single events from a whole scan, the same
    from a streamed scan of one stream, or single events only (``verify``, a recorder, or a
    log whose columns the fold refuses: that finds the failing event and its seq)."""
    if isinstance(source, str) or source is None:
        with SqlLog.open(source, create=False) as log:
            return replay(
                log,
                histories=histories,
                belief=belief,
                upto=upto,
                run=run,
                agent=agent,
                streams=streams,
                verify=verify,
                use_snapshots=use_snapshots,
                save=save,
                vectorized=vectorized,
                progress=progress,
                timeline_points=timeline_points,
                strict=strict,
                overlap=overlap,
            )
    started = time.perf_counter()
    bar: ReplayProgress = progress or _NoProgress()
    if strict:  # a snapshot may cover events a replay skipped: look at every event
        use_snapshots = False
    wanted: list[tuple[str, str]] | None = None
    if streams is not None:  # no snapshot scope names a set of streams: one of all serves
        if save:
            raise ValueError("replay: save=True takes no streams= (a snapshot has no such scope)")
        wanted = [
            s for s in streams if (run is None or s[0] == run) and (agent is None or s[1] == agent)
        ]
    scope = scope_of(run, agent) if streams is None else scope_of()
    result: ReplayResult | None = None
    if isinstance(source, SqlLog) and vectorized and not verify:

        def start() -> tuple[int, Fold]:
            fresh = Fold(histories, belief, verify)
            if use_snapshots:
                found = load_snapshot(
                    source, fresh.version_tag, scope=scope, upto=upto, streams=wanted
                )
                if found is not None:
                    return found
            return 0, fresh

        since, fold = start()
        try:
            if overlap:
                try:
                    result = _replay_stream(
                        source, fold, since, upto, run, agent, streams, bar, timeline_points
                    )
                except NotPacked:  # fold it again, from its start, the ordinary way
                    since, fold = start()
            if result is None:
                result = _replay_columns(
                    source, fold, since, upto, run, agent, streams, bar, timeline_points
                )
        except (FoldError, BrokenEvent):
            result = None  # find the failing event (and its seq) the slow way
    if result is None:
        fold = Fold(histories, belief, verify)
        result = _replay_events(
            source, fold, upto, run, agent, streams, bar, timeline_points, strict
        )
    result.seconds = time.perf_counter() - started
    if save and isinstance(source, SqlLog) and not verify and result.folded:
        save_snapshot(source, result.fold, result.last_seq, scope=scope)
    return result


@dataclass(frozen=True, slots=True)
class _Stretch:
    """Step rows of one stream, to fold at once (``Fold.apply_columns``)."""

    run: str
    agent: str
    columns: StepColumns


_Piece = _Stretch | StoredEvent
"""What a reading strategy hands the fold: a stretch of step columns, or one event."""


def _fold_pieces(
    fold: Fold,
    pieces: Iterable[_Piece],
    bar: ReplayProgress,
    timeline: _Timeline,
    skipped: list[tuple[int, str]] | None = None,
    strict: bool = False,
    sample_events: bool = False,
    done: int = 0,
) -> int:
    """**The replay's one fold**: every piece in order, stretches by ``apply_columns`` and
    events by ``apply``; the number of events (rows) folded.  A belief sample follows each
    stretch (and, with ``sample_events``, every ``timeline.every``-th event).  An event the
    fold refuses raises FoldError, unless ``skipped`` is given: then it is listed there
    (``strict``: :class:`LogError` naming its seq).  ``done``: events folded before these
    (the count goes on from it)."""
    for piece in pieces:
        if isinstance(piece, _Stretch):
            n = len(piece.columns)
            fold.apply_columns(piece.run, piece.agent, piece.columns)
            done += n
            bar.advance(n)
            timeline.sample(piece.run, piece.agent, done)
            continue
        event = piece.event
        try:
            fold.apply(event)
        except FoldError as exc:
            if skipped is None:
                raise
            if strict:
                raise LogError(f"event seq {piece.seq}: {exc}") from None
            skipped.append((piece.seq, str(exc)))
            continue
        done += 1
        bar.advance(1)
        if sample_events and done % timeline.every == 0:
            timeline.sample(event.run, event.agent, done)
    return done


def _replay_events(
    source: SqlLog | Recorder,
    fold: Fold,
    upto: int | None,
    run: str | None,
    agent: str | None,
    streams: Collection[tuple[str, str]] | None,
    bar: ReplayProgress,
    timeline_points: int,
    strict: bool = False,
) -> ReplayResult:
    """Step by step: every event through ``Fold.apply``; one the fold refuses is skipped
    (``strict``: an error naming its seq)."""
    end = source.last_seq() if upto is None else min(upto, source.last_seq())
    timeline = _Timeline(fold, timeline_points, end)
    skipped: list[tuple[int, str]] = []
    if isinstance(source, SqlLog) and not strict:  # a row raw SQL made: skipped alike
        events = source.read(
            0,
            upto,
            run=run,
            agent=agent,
            streams=streams,
            on_broken=lambda seq, why: skipped.append((seq, why)),
        )
    elif isinstance(source, SqlLog):
        events = source.read(0, upto, run=run, agent=agent, streams=streams)
    else:
        events = source.read(0, upto, run=run, agent=agent)
        if streams is not None:
            among = set(streams)
            events = (e for e in events if (e.event.run, e.event.agent) in among)
    bar.start("folding", max(end, 0))
    folded = _fold_pieces(fold, events, bar, timeline, skipped, strict, sample_events=True)
    points = timeline.finish(folded)
    return ReplayResult(fold, max(end, 0), folded, None, False, 0.0, points, skipped)


def _replay_columns(
    log: SqlLog,
    fold: Fold,
    since: int,
    upto: int | None,
    run: str | None,
    agent: str | None,
    streams: Collection[tuple[str, str]] | None,
    bar: ReplayProgress,
    timeline_points: int,
) -> ReplayResult:
    """By columns, from one scan of the whole selection (:func:`scan_log`): per stream, its
    step rows in stretches cut by its decoded rows.  Archived rows are read and folded a
    segment at a time (a stretch cut at a segment's end folds as one), then the live rows,
    so that memory holds one segment's columns, not the whole history's."""
    last = log.last_seq() if upto is None else upto
    with log.read_tx() as conn:
        cuts = [s.last_seq for s in segments(conn) if since < s.last_seq < last]
    if cuts:
        return _replay_segments(
            log, fold, [since, *cuts, last], run, agent, streams, bar, timeline_points
        )
    total = max(0, last - since)
    bar.start("reading", total)
    scan = scan_log(
        log, since=since, upto=upto, run=run, agent=agent, streams=streams, progress=bar.advance
    )
    bar.start("folding", len(scan))
    timeline = _Timeline(fold, timeline_points, len(scan))
    done = _fold_pieces(fold, _scan_pieces(scan, timeline.every), bar, timeline)
    points = timeline.finish(done)
    return ReplayResult(fold, scan.last_seq, done, since or None, True, 0.0, points)


def _replay_segments(
    log: SqlLog,
    fold: Fold,
    bounds: list[int],
    run: str | None,
    agent: str | None,
    streams: Collection[tuple[str, str]] | None,
    bar: ReplayProgress,
    timeline_points: int,
) -> ReplayResult:
    """:func:`_replay_columns` window by window: ``(bounds[i], bounds[i + 1]]``."""
    since = bounds[0]
    bar.start("folding", max(0, bounds[-1] - since))
    timeline = _Timeline(fold, timeline_points, max(0, bounds[-1] - since))
    done = 0
    last = since
    for lo, hi in itertools.pairwise(bounds):
        scan = scan_log(log, since=lo, upto=hi, run=run, agent=agent, streams=streams)
        done = _fold_pieces(fold, _scan_pieces(scan, timeline.every), bar, timeline, done=done)
        last = scan.last_seq
    points = timeline.finish(done)
    return ReplayResult(fold, last, done, since or None, True, 0.0, points)


def _scan_pieces(scan: Scan, every: int) -> Iterator[_Piece]:
    """The pieces of a whole scan: stream after stream (in the order of their first row),
    the step rows in stretches of at most ``every`` rows counted from the stretch's start,
    cut by each decoded row other than an object event of a column version (those fold
    inside a stretch: their label is a column), which comes as an event."""
    event_index = np.cumsum(scan.decoded) - 1
    breaks = scan.decoded & ~_object_rows(scan)
    for rows in _stream_rows(scan):
        run, agent = scan.streams[int(scan.stream[rows[0]])]
        decoded_at = rows[breaks[rows]]
        bounds = np.searchsorted(rows, decoded_at)
        lo = 0
        for b, row in zip([*bounds.tolist(), len(rows)], [*decoded_at.tolist(), -1], strict=True):
            stretch = rows[lo:b]
            for at in range(0, len(stretch), every):
                yield _Stretch(run, agent, _columns(scan, stretch[at : at + every]))
            if row >= 0:
                yield scan.events[int(event_index[row])]
            lo = b + 1


def _replay_stream(
    log: SqlLog,
    fold: Fold,
    since: int,
    upto: int | None,
    run: str | None,
    agent: str | None,
    streams: Collection[tuple[str, str]] | None,
    bar: ReplayProgress,
    timeline_points: int,
) -> ReplayResult | None:
    """:func:`_replay_columns` for one stream, folding the rows read so far while a thread
    reads the next (None where that does not apply): the same cuts, so the same fold and
    timeline."""
    scan = stream_scan(log, since=since, upto=upto, run=run, agent=agent, streams=streams)
    if scan is None:
        return None
    try:
        n = scan.rows
        bar.start("folding", n)
        timeline = _Timeline(fold, timeline_points, n)
        done = _fold_pieces(fold, _stream_pieces(scan, timeline.every, log.where), bar, timeline)
        points = timeline.finish(done)
        return ReplayResult(fold, scan.last_seq, done, since or None, True, 0.0, points)
    finally:
        scan.close()


def _stream_pieces(scan: StreamScan, every: int, where: str) -> Iterator[_Piece]:
    """The pieces of a streamed scan, as :func:`_scan_pieces` cuts them, each as soon as
    its rows are read: a stretch of step rows is cut every ``every`` rows from its start; a
    decoded row other than an object event ends it and comes as an event."""
    n = scan.rows
    run_name, agent_name = scan.stream
    pos = 0  # the next row
    seen = 0  # decoded rows (kinds 4-7) before pos
    decoded = np.zeros(0, np.int64)  # positions of the decoded rows read so far
    taken = 0  # windows whose decoded rows are in ``decoded``
    while pos < n:
        end = min(n, pos + every)
        scan.wait(end)
        new = scan.decoded_parts(taken)
        if new:
            decoded = np.concatenate([decoded, *new])
            taken += len(new)
        ahead = decoded[seen:]
        ahead = ahead[ahead < end]
        breaks = ahead[scan.kind[ahead] != Kind.OBJECT]
        stop = int(breaks[0]) if len(breaks) else end
        if stop > pos:
            cols = _columns_of(scan.kind, scan.t, scan.x, scan.label, scan.labels, pos, stop)
            yield _Stretch(run_name, agent_name, cols)
        seen += int(np.count_nonzero(ahead < stop))
        if len(breaks):
            yield scan.events[seen]
            seen += 1
            pos = stop + 1
        else:
            pos = stop
    if scan.finish() != n or len(decoded) + sum(map(len, scan.decoded_parts(taken))) != len(
        scan.events
    ):
        raise LogError(f"{where}: the log changed while it was being read")


def _stream_rows(scan: Scan) -> Iterator[npt.NDArray[np.intp]]:
    """Row positions of each stream, streams in the order of their first row."""
    n = len(scan)
    if n == 0:
        return
    stream = scan.stream
    if int(np.min(stream)) == int(np.max(stream)):
        yield np.arange(n)
        return
    order = np.argsort(stream, kind="stable")
    sorted_streams = stream[order]
    cuts = np.flatnonzero(np.diff(sorted_streams)) + 1
    groups = np.split(order, cuts)
    groups.sort(key=lambda g: int(g[0]))
    yield from groups


def _object_rows(scan: Scan) -> npt.NDArray[np.bool_]:
    """Rows of object events whose stored columns say all there is to say about them."""
    rows: npt.NDArray[np.bool_] = np.asarray(scan.kind == Kind.OBJECT, dtype=bool)
    if rows.any():
        index = np.cumsum(scan.decoded) - 1
        versions = column_versions()
        for row in np.flatnonzero(rows).tolist():
            event = scan.events[int(index[row])].event
            if not isinstance(event, ObjectEvent) or event.v not in versions:
                rows[row] = False
    return rows


def _columns(scan: Scan, rows: npt.NDArray[np.intp]) -> StepColumns:
    return _step_columns(scan.kind[rows], scan.t[rows], scan.x[rows], scan.label[rows], scan.labels)


def _columns_of(
    kind: npt.NDArray[np.int8],
    t: npt.NDArray[np.int64],
    x: npt.NDArray[np.int64],
    label: npt.NDArray[np.int32],
    labels: dict[int, str],
    lo: int,
    hi: int,
) -> StepColumns:
    return _step_columns(kind[lo:hi].copy(), t[lo:hi].copy(), x[lo:hi].copy(), label[lo:hi], labels)


def _step_columns(
    kind: npt.NDArray[np.int8],
    t: npt.NDArray[np.int64],
    x: npt.NDArray[np.int64],
    label: npt.NDArray[np.int32],
    labels: dict[int, str],
) -> StepColumns:
    obj = np.full(len(kind), -1, dtype=np.int32)
    named = ((kind == Kind.OBS) | (kind == Kind.OBJECT)) & (label > 0)
    names: tuple[str, ...] = ()
    if named.any():
        ids = label[named]
        unique = np.unique(ids)
        obj[named] = np.searchsorted(unique, ids).astype(np.int32)
        names = tuple(labels[int(i)] for i in unique.tolist())
    return StepColumns(
        kind=kind,  # the stored codes are the model's kinds
        t=t,
        value=x,
        obj=obj,
        labels=names,
    )


class _Timeline:
    """Coarse belief samples per agent: at the end of every stretch of steps (before each
    object, phase, ... event), every ``every`` folded events, and at the end; thinned to
    about ``points`` per agent.  ``points`` = 0 records nothing."""

    def __init__(self, fold: Fold, points: int, total: int) -> None:
        self.fold = fold
        self.wanted = max(0, points)
        self.every = max(MIN_CHUNK, total // points) if points > 0 else max(total, 1)
        self._series: dict[str, list[dict[str, Any]]] = {}

    def sample(self, run: str, agent: str, events: int) -> None:
        if not self.wanted:
            return
        state = self.fold.agents.get((run, agent))
        if state is None:
            return
        model = state.model
        belief = {str(h): model.belief_values(h) for h in model.histories}
        if not any(belief.values()):
            return  # no object met yet: nothing to believe
        series = self._series.setdefault(f"{run}/{agent}", [])
        if series and series[-1]["events"] == events:
            return
        series.append(
            {
                "events": events,
                "episode": model.episodes,
                "t": state.t,
                "object": state.object,
                "belief": belief,
                **({"belief_mix": model.belief_values("mix")} if model.mixture_belief else {}),
            }
        )

    def finish(self, events: int) -> dict[str, list[dict[str, Any]]]:
        for run, agent in self.fold.agents:
            self.sample(run, agent, events)
        out = {}
        for name, series in self._series.items():
            if len(series) > self.wanted:
                keep = np.unique(np.linspace(0, len(series) - 1, self.wanted).round().astype(int))
                series = [series[i] for i in keep.tolist()]
            out[name] = series
        return out

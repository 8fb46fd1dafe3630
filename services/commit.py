"""Group commit and durability: what the service stores before it publishes anything.

The worker hands over each message's outcome (:meth:`Committer.add`: one agent's events and
the actions that follow them) and, at the end of a burst, :meth:`Committer.commit` stores all
of the burst's events in one transaction and only then publishes its actions, in order; so
many agents' decisions share one commit (a lone message is a burst of one).

**Pipelining** (``pipeline``; by default on PostgreSQL, where a commit waits for the server's
disk): a log thread commits each burst and then publishes its actions while the worker goes
on with the next burst; every burst waiting when the thread is free goes into its next
transaction, in the order handed over, and the worker waits only while :data:`MAX_QUEUED`
messages are handed over and not committed.  A burst of one message while nothing is in
flight (one agent's closed loop) the worker commits itself: there is nothing to overlap.
On SQLite a commit is mostly work under the interpreter's lock, so there the worker always
commits itself.  Whoever else uses the log's
connection (a claim, a snapshot, a state query) holds :attr:`Committer.connection`.

**What a failure stops.**  Where a burst's transaction fails, each message is committed alone,
in order, each followed by its actions.  A message the store refuses for what it holds (a
``DataError`` of the database, text it cannot encode) is refused: counted, never stored,
its actions never published, and every later message of the same agent in flight with it
too, since they were decided after it; the agent is then folded afresh from the log
(:attr:`Committer.poisoned`).  Any other error means the store itself is gone (a full disk,
a lost connection): the service stops, since what it acknowledges must be stored; a restart
resumes from the log.

**Other writers** (the write discipline, docs/store.md).  Every append names the position the
service expects of each of its streams (``sensorimotor.store.discipline.FoldWriter``): where
another writer (``sct demo --db``, an experiment, the recorder API) appended to one of them
meanwhile, the log refuses the message (``ConcurrencyConflict``, nothing stored), it is refused
here too, loudly, and its agent is folded afresh from the log as if poisoned, so that the
other writer's rows are folded and nothing decided without them is stored.  The rows other
writers stored between two of the service's appends (each receipt says where they lie) are
handed to the worker (:meth:`Committer.cure`): a row of a stream the service's fold holds makes
its agent folded afresh from the log; a row of a stream it lacks is folded into it.  A row the
fold refuses is stored and cannot be folded: it is said so, loudly (``sct log info --check``
lists it).  A shard (``follow_others`` False) folds only the agents it owns, whose other
writers are refused by their claim, and meets the rest by the conflict alone.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from sct_model.events import ActionEvent, Event
from sct_model.fold import Fold, FoldError
from sensorimotor.store.discipline import FoldWriter
from sensorimotor.store.errors import ConcurrencyConflict
from sensorimotor.store.recorder import Recorder, Stream

log = logging.getLogger("sct.service")

MAX_QUEUED = 2048
"""Messages handed to the log thread and not yet committed, at most."""
MAX_GAPS = 4096
"""Stretches of other writers' rows kept for the worker at most (then merged into one)."""


class StorageFailure(RuntimeError):
    """The log could not store what the service must acknowledge: the service stops."""


def refuses_the_event(exc: BaseException) -> bool:
    """Whether a failed append says the store is up but cannot hold these events (a
    ``DataError`` of the driver or of SQLAlchemy, text the driver cannot encode)."""
    if isinstance(exc, UnicodeError):
        return True
    return any(cls.__name__ == "DataError" for cls in type(exc).__mro__)


@dataclass(slots=True)
class Entry:
    """One message's outcome: ``agent``'s events to store, then its actions to publish."""

    agent: str
    events: list[Event]
    actions: list[ActionEvent]


class Committer:
    """Stores bursts and publishes their actions after their commit (module docstring).

    ``put`` publishes one action; ``refused(entry, why)`` hears of a message the store
    refused (``why`` None: refused after an earlier one of its agent); ``stored(new,
    duplicates)`` of each commit's counts."""

    def __init__(
        self,
        recorder: Recorder,
        put: Callable[[ActionEvent], None],
        refused: Callable[[Entry, BaseException | None], None],
        stored: Callable[[int, int], None],
        *,
        pipeline: bool,
        seen: int | None = None,
        follow_others: bool = True,
    ) -> None:
        self.recorder = recorder
        self.writer = FoldWriter(recorder, recorder.last_seq() if seen is None else seen)
        """Names the expected positions of each append (``seen``: the log is folded up to
        there, by default its last seq now)."""
        self.follow_others = follow_others
        self._last = self.writer.seen
        """The last seq of this service's latest append (or ``seen``)."""
        self._gaps: list[tuple[int, int]] = []
        """(after, upto]: stretches of rows other writers stored, for :meth:`cure`."""
        self.conflicts = 0
        """Messages refused because another writer had moved their stream."""
        self.others_folded = 0
        self.others_refused = 0
        """Rows of other writers folded, and refused by the fold (stored all the same)."""
        self._put = put
        self._refused = refused
        self._stored = stored
        self.pipeline = pipeline
        self.connection = threading.Lock()
        """Held by whoever uses the log's connection (the log thread while it commits)."""
        self.poisoned: set[str] = set()
        """Agents with a message the store refused: fold them afresh from the log (after
        :meth:`drain`), then :meth:`cure` them; until then their messages are refused."""
        self.unstorable: list[Event] = []
        """The events the store refused (the host's own actions aside), for the host to
        refuse when they come again (:meth:`cure` empties it)."""
        self.failed: BaseException | None = None
        self.on_commit: Callable[[float], None] | None = None
        """Hears the seconds of each commit to the log (``sct serve --metrics``'s histogram)."""
        self._burst: list[Entry] = []
        self._handed = threading.Condition()
        self._queue: list[list[Entry]] = []
        self._queued = 0
        self._committing = False
        self._in_commit: list[list[Entry]] = []
        self._closing = False
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if self.pipeline and self._thread is None:
            self._closing = False
            self._thread = threading.Thread(target=self._log_bursts, name="sct-log", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        """Let the log thread commit what it was given, and end it; safe to call twice."""
        if self._thread is None:
            return
        with self._handed:
            self._closing = True
            self._handed.notify_all()
        self._thread.join()
        self._thread = None

    @property
    def threaded(self) -> bool:
        return self._thread is not None

    def add(self, agent: str, events: list[Event], actions: list[ActionEvent]) -> None:
        """One message's outcome, committed with the rest of the burst."""
        if events or actions:
            self._burst.append(Entry(agent, events, actions))

    @property
    def pending(self) -> bool:
        return bool(self._burst)

    @property
    def busy(self) -> bool:
        """Whether the log thread has bursts to commit (the worker then sleeps, not spins)."""
        return bool(self._queue or self._committing)

    def commit(self) -> None:
        """The burst's events in one transaction, then its actions: in the log thread where it
        runs (the worker goes on), else here.  After a failure nothing more is stored."""
        burst, self._burst = self._burst, []
        if not burst or self.failed is not None:
            return
        if self._thread is not None:
            with self._handed:
                alone = len(burst) == 1 and not (self._queue or self._committing)
                if not alone:
                    self._handed.wait_for(
                        lambda: self._queued < MAX_QUEUED or self.failed is not None
                    )
                    self._queue.append(burst)
                    self._queued += len(burst)
                    self._handed.notify_all()
                    return
            # one message and nothing in flight (one agent's closed loop): there is nothing
            # to overlap, and handing it over would only add the log thread's wake-up
        try:
            self._store_then_publish(burst)
        except StorageFailure as exc:
            self.fail(exc)

    def holds(self, agents: list[str]) -> bool:
        """Whether anything of ``agents`` is handed over and not stored yet (a claim of an
        agent with nothing in flight is let go at once: the worker does not wait for the
        log thread, which may itself wait on the bus the worker is to drain)."""
        wanted = set(agents)
        with self._handed:
            waiting = [self._burst, *self._queue, *self._in_commit]
            return any(entry.agent in wanted for burst in waiting for entry in burst)

    def flush(self) -> None:
        """Commit the burst and wait for everything handed over; :class:`StorageFailure`
        where the log failed (now or before)."""
        self.commit()
        self.drain()
        if self.failed is not None:
            raise StorageFailure(str(self.failed)) from self.failed

    def drain(self) -> None:
        """Wait until the log thread has committed and published everything given to it."""
        if self._thread is None:
            return
        with self._handed:
            self._handed.wait_for(lambda: not (self._queue or self._committing))

    @property
    def needs_care(self) -> bool:
        """Whether :meth:`cure` has something to do: poisoned agents, or rows of other
        writers to fold."""
        return bool(self.poisoned or self._gaps)

    def cure(
        self, fold: Fold | None = None, hosts: Callable[[str], bool] | None = None
    ) -> tuple[set[str], list[Event]]:
        """The poisoned agents and the unstorable events, taken (the caller folds those
        agents afresh, after a :meth:`flush`, and refuses those events from now on).  With
        ``fold`` (the worker's, lock held, after a :meth:`flush`), first the rows other
        writers stored: folded into ``fold``, but where their agent runs here (``hosts``)
        or the fold refuses one, that agent is among the poisoned (folded afresh)."""
        if fold is not None:
            self._fold_others(fold, hosts or (lambda _agent: False))
        with self._handed:
            agents, self.poisoned = self.poisoned, set()
            events, self.unstorable = self.unstorable, []
        return agents, events

    def fail(self, exc: BaseException) -> None:
        """The store is gone: nothing more is stored or published."""
        log.error("stopping: %s (nothing more is stored or answered)", exc)
        with self._handed:
            self.failed = exc
            self._handed.notify_all()

    def positions_for(self, fold: Fold) -> dict[Stream, int]:
        """(``connection`` held; after a :meth:`flush` and a :meth:`cure`.) The position of
        each stream of ``fold`` as far as it is folded, for a snapshot: the rows of other
        writers it has not folded lie past them, so the snapshot never hides them."""
        with self._handed:
            behind = set(self.poisoned)  # their fold lags the log: left uncovered
        return {s: at for s, at in self.writer.positions_for(fold).items() if s[1] not in behind}

    def _fold_others(self, fold: Fold, hosts: Callable[[str], bool]) -> None:
        """(After a flush: nothing of this service is in flight.)  The fold holds every
        stream up to this writer's position of it, and the rows of the gaps are all the rows
        other writers stored since; so each row folds onto the stream as the fold has it."""
        with self.connection:
            gaps, self._gaps = self._gaps, []
            rows = [stored for lo, hi in gaps for stored in self.recorder.read(lo, hi)]
            poisoned: set[str] = set()
            for stored in rows:
                e = stored.event
                stream = (e.run, e.agent)
                self.writer.moved_to({stream: stored.seq})
                if e.agent in poisoned or hosts(e.agent):
                    poisoned.add(e.agent)  # its slot follows the log too: folded afresh
                    continue
                try:
                    fold.apply(e)
                except FoldError as exc:
                    self.others_refused += 1
                    poisoned.add(e.agent)  # as a replay folds it (skipping what it refuses)
                    log.error(
                        "the log holds a row of another writer that the fold refuses (seq %d, "
                        "run %s, agent %s: %s); it stays in the log, unfolded: `sct log info "
                        "--check` lists it, `sct replay --strict` refuses the log",
                        *(stored.seq, e.run, e.agent, exc),
                    )
                    continue
                self.others_folded += 1
            if gaps:  # every row up to the latest append is folded, or its agent poisoned
                self.writer.caught_up(self._last)
        if poisoned:
            log.warning(
                "another writer appended to the runs of %d agent(s) running here (%s): they "
                "are folded afresh from the log",
                len(poisoned),
                ", ".join(sorted(poisoned)[:3]),
            )
            with self._handed:
                self.poisoned |= poisoned

    def _store(self, entries: list[Entry], answers: list[ActionEvent]) -> None:
        """(With :attr:`connection` held.) Commit ``entries`` in one transaction, then add
        their actions to ``answers``; where that fails, each alone (see the module
        docstring).  The caller publishes ``answers`` once it has let the connection go
        (even where a later entry failed: they are stored), so that the bus never waits
        with the connection held: a claim waits for the connection, and while a put from
        the service's own session waits on its full channel, a publish waits on that put."""
        if not self.poisoned:
            events = [e for entry in entries for e in entry.events]
            try:
                if events:
                    self._append(events)
            except ConcurrencyConflict:
                pass  # another writer moved a stream of the burst: each message alone
            except StorageFailure as exc:
                if len(entries) == 1 and not refuses_the_event(exc.__cause__ or exc):
                    raise
            else:
                for entry in entries:
                    answers += entry.actions
                return
        for entry in entries:
            if entry.agent in self.poisoned:
                self._refused(entry, None)
                continue
            try:
                if entry.events:
                    self._append(entry.events)
            except ConcurrencyConflict as exc:
                self._moved(entry, exc)
                continue
            except StorageFailure as exc:
                if not refuses_the_event(exc.__cause__ or exc):
                    raise
                with self._handed:
                    self.poisoned.add(entry.agent)
                    self.unstorable += [e for e in entry.events if e.kind != "action"]
                self._refused(entry, exc.__cause__)
                continue
            answers += entry.actions

    def _store_then_publish(self, entries: list[Entry]) -> None:
        answers: list[ActionEvent] = []
        try:
            with self.connection:
                self._store(entries, answers)
        finally:  # what is stored is answered, the connection let go
            for action in answers:
                self._put(action)

    def _moved(self, entry: Entry, conflict: ConcurrencyConflict) -> None:
        """Another writer moved the stream(s) of ``entry``: refused, and its agent folded
        afresh from the log (every later message of it in flight is refused too)."""
        self.conflicts += 1
        log.warning(
            "agent %s: %s; its %s message is refused and the agent is folded afresh from the log",
            *(entry.agent, conflict, entry.events[0].kind),
        )
        self.writer.moved_to({s: have for s, (_want, have) in conflict.conflicts.items()})
        with self._handed:
            self.poisoned.add(entry.agent)
        self._refused(entry, conflict)

    def _append(self, events: list[Event]) -> None:
        began = time.perf_counter()
        try:
            receipt = self.writer.append(events)
        except ConcurrencyConflict:
            raise
        except Exception as exc:  # nothing of it is stored
            raise StorageFailure(
                f"the log cannot store events ({len(events)} {events[0].kind} event(s) and "
                f"after: {exc})"
            ) from exc
        if self.on_commit is not None:
            self.on_commit(time.perf_counter() - began)
        if self.follow_others and receipt.preceding > self._last:  # rows of other writers
            if len(self._gaps) >= MAX_GAPS:
                self._gaps[-1:] = [(self._gaps[-1][0], receipt.preceding)]
            else:
                self._gaps.append((self._last, receipt.preceding))
        self._last = max(self._last, receipt.last_seq)
        self._stored(receipt.stored, receipt.duplicates)

    def _log_bursts(self) -> None:
        """The log thread: every burst waiting is committed in one transaction, then their
        actions are published, all in the order handed over."""
        while True:
            with self._handed:
                self._handed.wait_for(lambda: bool(self._queue) or self._closing)
                if not self._queue:
                    return
                bursts, self._queue = self._queue, []
                self._committing = True
                self._in_commit = bursts
            try:
                if self.failed is None:
                    self._store_then_publish([entry for burst in bursts for entry in burst])
            except Exception as exc:  # the log or the bus failed: stop (a restart resumes)
                self.fail(exc)
            finally:
                with self._handed:
                    self._committing = False
                    self._in_commit = []
                    self._queued -= sum(len(b) for b in bursts)
                    self._handed.notify_all()

"""The SMC service: the only writer of the log, and the agents' model is a fold of it.

**The log only holds what the fold takes.**  Every event goes through the fold first
(``Fold.apply``: new, a duplicate, or refused with a reason); only a new one is appended, so
the log folds from its first event to its last and a replay gives the live model.  For each
observation the service folds it, lets the fold act (``Fold.act``: the decision of the agent's
strategy within the observation's action mask, with the generator of (seed, episode, t), so a
replay recomputes it; the action names its episode), appends the observation and the action in
one transaction, and only then publishes the action.  A refused event is counted and logged
once per reason and key, and never stored.

Messages arrive in one zenoh FIFO channel; one worker thread takes them from it and handles
them in arrival order, so an agent's events are folded in the order they are logged.
**Group commit**: the worker handles every message that is waiting (a burst, up to
:data:`MAX_BURST`) before it appends what they logged, all agents' events in one transaction,
and only after that commit publishes the burst's actions; so many agents' decisions share one
commit instead of each waiting on the others' (a lone message is a burst of one).
**Pipelining** (:data:`PIPELINE`; by default on PostgreSQL, where a commit waits for the
server's disk): the worker hands each burst to the service's log thread, which commits it and
then publishes its actions, while the worker goes on with the next burst; every burst waiting
when the log thread is free goes into its next transaction, in the order handed over.  Whoever
else uses the log's connection (a claim of an agent, a snapshot, a state query) holds ``_db``,
which the log thread holds while it commits; what must follow every commit so far (a mark of
:meth:`wait_idle`, a snapshot, an append outside a burst) waits for the log thread to drain.
On SQLite the commit is mostly work under the interpreter's lock (binding rows, the B-tree):
a log thread only contends with the worker for it (measured: a little more CPU, no more
throughput), so there the worker commits itself.
Whatever goes wrong while handling one message (malformed, over a limit of
:class:`~sensorimotor.services.limits.Limits`, out of order, or a failure of the service's own
code) drops that message: it is counted by reason, logged once per reason, shown in the state
reply, and never reaches the log.  Only a failure of the log itself (a full disk, a lost
database) stops the service, since what it acknowledges must be stored; a restart resumes
from the log.

After each message the worker polls the channel for ``spin_s`` (2 ms by default, yielding the
CPU between polls) before it blocks: in a closed loop the next observation comes well within
that, and a thread that went to sleep in between runs its next step about 2.5 times slower
(measured on these 2-core VMs; docs/performance.md).  An idle service does not spin.
"""

from __future__ import annotations

import logging
import os
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import zenoh

from sct_model.events import (
    ActionEvent,
    EndEvent,
    Event,
    EventError,
    ObjectEvent,
    ObsEvent,
    PhaseEvent,
    RewardEvent,
    RunEvent,
)
from sct_model.fold import Fold, FoldError
from sct_model.selection import STRATEGIES
from sensorimotor.services import protocol
from sensorimotor.services.bus import undeclare_all
from sensorimotor.services.limits import DEFAULT_LIMITS, Limits
from sensorimotor.services.ownership import Ownership
from sensorimotor.services.parking import Parking
from sensorimotor.services.rejections import Rejections
from sensorimotor.store.recorder import Recorder

log = logging.getLogger("sct.service")

_INBOUND = frozenset(protocol.INBOUND)
RECENT_ACTIONS = 64
"""Actions remembered per agent, to answer a retried observation with the same action."""
SPIN_S = 0.002
"""How long the worker polls for the next message before it blocks (see the docstring)."""
CHANNEL_CAPACITY = 1 << 16
"""Messages the inbound channel holds; a full channel holds up the session's receiving."""
MAX_BURST = 512
"""Messages the worker handles at most before it commits what they logged (group commit)."""
ORPHAN_SCAN_S = 60.0
"""(Shards.) Seconds at least between two looks for open runs that nobody owns."""
PIPELINE: bool | None = None
"""Commit each burst in the service's log thread while the worker handles the next one: True,
False, or None for where the commit waits on a server (PostgreSQL: yes; SQLite: no, see the
module doc)."""
SPARSE_S = 1.0
"""An agent of another service silent this long is claimed even while a commit is in flight
(see :meth:`SMCService._take`)."""
MAX_REFUSED = 100_000
"""Agents of other services remembered at most (then forgotten all at once)."""
MAX_QUEUED = 4 * MAX_BURST
"""Messages' events handed to the log thread and not yet committed, at most: the worker waits
for the log thread beyond that."""


@dataclass
class ServiceStats:
    received: int = 0
    logged: int = 0
    actions: int = 0
    duplicates: int = 0
    rejected: int = 0
    retries: int = 0
    snapshots: int = 0
    abandoned: int = 0
    parked: int = 0
    returned: int = 0
    foreign: int = 0
    """Messages of agents another service owns (not answered)."""
    taken: int = 0
    """Agents this service took (new ones, and those whose owner went away)."""
    started: float = field(default_factory=time.time)

    def as_dict(self) -> dict[str, Any]:
        return {
            "received": self.received,
            "logged": self.logged,
            "actions": self.actions,
            "duplicates": self.duplicates,
            "rejected": self.rejected,
            "retries": self.retries,
            "snapshots": self.snapshots,
            "abandoned": self.abandoned,
            "parked": self.parked,
            "returned": self.returned,
            "foreign": self.foreign,
            "taken": self.taken,
            "uptime_s": time.time() - self.started,
        }


@dataclass
class AgentSlot:
    """The service's view of one agent: its current run and recent decisions."""

    run: str
    agent: str
    paused: bool = False
    last_obs: ObsEvent | None = None
    recent: OrderedDict[tuple[int, int], ActionEvent] = field(default_factory=OrderedDict)
    """(episode, t) -> the action published for it."""
    seen: float = field(default_factory=time.monotonic)
    """When the agent last sent something (or the service started)."""


class StorageFailure(RuntimeError):
    """The log could not store what the service must acknowledge: the service stops."""


class SMCService:
    """Folds, decides, logs and publishes for any number of agents on one zenoh session."""

    def __init__(
        self,
        session: zenoh.Session,
        recorder: Recorder,
        fold: Fold | None = None,
        *,
        service_id: str | None = None,
        snapshot_every: int = 0,
        snapshot: Any = None,
        spin_s: float = SPIN_S,
        limits: Limits = DEFAULT_LIMITS,
        parking: Parking | None = None,
        ownership: Ownership | None = None,
        pipeline: bool | None = None,
    ) -> None:
        self.session = session
        if pipeline is None:
            pipeline = PIPELINE
        if pipeline is None:
            pipeline = getattr(recorder, "dialect", None) == "postgresql"
        self.pipeline = pipeline
        """Whether the running service commits in its log thread (see the module doc)."""
        self.limits = limits
        self.rejections = Rejections(log)
        self._parking = parking
        self._ownership = ownership
        self._owned: set[str] = set()
        """With ``ownership``: the agents this service owns (it answers no other)."""
        self._away: dict[str, tuple[str, float]] = {}
        """Agents parked out of memory (services/parking.py): agent -> (run, last seen)."""
        self.recorder = recorder
        self.fold = fold if fold is not None else Fold()
        self.id = service_id or uuid.uuid4().hex[:8]
        self.stats = ServiceStats()
        self.snapshot_every = snapshot_every
        self._snapshot = snapshot  # callable(fold, seq) or None
        self._since_snapshot = 0
        self.spin_s = spin_s
        # the worker's own messages (stop, and marks for wait_idle) come through the same
        # channel, after what arrived before them, on a key that only this subscriber sees
        # (one chunk deeper than sct/<agent>/<topic>, and never leaving this session)
        self._own_key = f"{protocol.key('_service', uuid.uuid4().hex)}/worker"
        self._inbound: Any = None
        self._grouping = False
        """Set while the worker handles a burst: appends and actions wait for its commit."""
        self._grouped_events: list[list[Event]] = []
        self._grouped_actions: list[tuple[int, ActionEvent]] = []
        """Each action with the number of grouped appends that must commit before it."""
        self._db = threading.Lock()
        """Held by whoever uses the log's connection while the log thread runs."""
        self._handed = threading.Condition()
        self._queue: list[tuple[list[list[Event]], list[tuple[int, ActionEvent]]]] = []
        """Bursts handed to the log thread, oldest first (under ``_handed``)."""
        self._queued = 0
        self._committing = False
        self._logger: threading.Thread | None = None
        self._refused: dict[str, float] = {}
        """With ``ownership``: agents another service owns -> when this one last did not
        take it."""
        self._closing_log = False
        self._marks = threading.Condition()
        self._marks_sent = 0
        self._marks_seen = 0
        self._lock = threading.Lock()
        self._orphan_scan_at = 0.0
        """(Shards.) When the worker next looks for runs nobody would end (monotonic)."""
        self._slots: dict[str, AgentSlot] = {}
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared: list[Any] = []
        self._worker: threading.Thread | None = None
        self._closing = False  # set by stop(): a query still in flight gets no answer
        self._sweeper: threading.Thread | None = None
        self._sweeping = threading.Event()
        self.failed: BaseException | None = None
        """Set when the worker stopped on an error of the log or the bus (a restart resumes
        from the log)."""
        for (run, agent), pos in self.fold.positions():  # a restart continues every run
            if not pos.ended:
                self._slots[agent] = AgentSlot(run, agent)
        self._recall_last_actions()

    # -- lifecycle ------------------------------------------------------------------------
    def start(self) -> SMCService:
        self._closing = False
        s = self.session
        # one subscriber for every inbound topic, so messages keep the order they were sent in
        # (a run announcement before its first observation); sct/** for the worker's own key
        self._inbound = s.declare_subscriber(
            f"{protocol.ROOT}/**", zenoh.handlers.FifoChannel(CHANNEL_CAPACITY)
        )
        self._declared.append(self._inbound)
        self._declared.append(s.declare_queryable(protocol.key("*", "state"), self._answer))
        self._declared.append(s.liveliness().declare_token(protocol.live_key("service", self.id)))
        if self.pipeline:
            self._logger = threading.Thread(target=self._log_bursts, name="sct-log", daemon=True)
            self._logger.start()
        self._worker = threading.Thread(target=self._work, name="sct-service", daemon=True)
        self._worker.start()
        if self.limits.abandon_after_s > 0 or self._parks() or self._heartbeat_s() > 0:
            self._sweeping.clear()
            self._sweeper = threading.Thread(target=self._sweep_now_and_then, daemon=True)
            self._sweeper.start()
        log.info("service %s up: %d agent(s) continue", self.id, len(self._slots))
        return self

    def stop(self) -> None:
        """Finish what is queued, snapshot, undeclare everything; safe to call twice."""
        self._closing = True
        if self._sweeper is not None:
            self._sweeping.set()
            self._sweeper.join()
            self._sweeper = None
        if self._worker is not None:
            self._tell_worker(b"stop")
            self._worker.join()
            self._worker = None
            self._stop_logger()
            if self.failed is None:  # after a failure the fold may be ahead of the log
                self.take_snapshot()
        self._stop_logger()
        undeclare_all([*reversed(self._declared), *self._publishers.values()])
        self._declared.clear()
        self._publishers.clear()

    def __enter__(self) -> SMCService:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def wait_idle(self, timeout: float = 5.0) -> bool:
        """Block until the worker has handled every message that arrived before this call
        (for tests and demos); True at once where the worker is not running or has failed."""
        if self._worker is None or not self._worker.is_alive():
            return True
        with self._marks:
            self._marks_sent += 1
            mark = self._marks_sent
        self._tell_worker(b"mark %d" % mark)
        with self._marks:
            return self._marks.wait_for(
                lambda: self._marks_seen >= mark or self.failed is not None, timeout
            )

    def _tell_worker(self, message: bytes) -> None:
        self.session.put(self._own_key, message, allowed_destination=zenoh.Locality.SESSION_LOCAL)

    def take_snapshot(self) -> None:
        if self._snapshot is None or self.failed is not None or self._away:
            return  # with agents parked the fold is not all of the log: the next one will be
        with self._lock:
            self._flush()
            with self._db:
                seq = self.recorder.last_seq()
                if seq == 0:
                    return
                self._snapshot(self.fold, seq)
            self.stats.snapshots += 1
            self._since_snapshot = 0

    def _recall_last_actions(self, tail: int = 4096) -> None:
        """After a restart: the last logged observation and action of each running agent, so
        that the adapter's retry of the observation it was waiting on gets that action again
        (and a retried first observation is not taken for a new episode)."""
        if not self._slots:
            return
        since = max(0, self.recorder.last_seq() - tail)
        for stored in self.recorder.read(since):
            e = stored.event
            slot = self._slots.get(e.agent)
            if slot is None or slot.run != e.run:
                continue
            st = self.fold.position(e.run, e.agent)
            if isinstance(e, ObsEvent) and e.t == st.t:
                slot.last_obs = e
                self.fold.recall(e)  # what a replay by columns does not read: mask, raw
            elif isinstance(e, ActionEvent) and st.last_action == (e.t, e.a):
                slot.recent[(st.episode, e.t)] = e
        for slot in self._slots.values():  # older than the tail: the fold still knows a(t)
            self._recall_from_fold(slot)

    def _recall_from_fold(self, slot: AgentSlot) -> None:
        st = self.fold.position(slot.run, slot.agent)
        last = st.last_action
        if last is not None and (st.episode, last[0]) not in slot.recent:
            slot.recent[(st.episode, last[0])] = ActionEvent(
                run=slot.run, agent=slot.agent, t=last[0], a=last[1], mode="recalled"
            )

    # -- receiving ------------------------------------------------------------------------
    def _work(self) -> None:
        inbound = self._inbound
        burst = 0
        while True:
            sample = inbound.try_recv() if burst < MAX_BURST else None
            if sample is None and (burst or self._grouped):
                burst = 0
                self._commit_burst()  # nothing more waiting: commit, then publish
                continue
            if sample is None and self.spin_s > 0 and not self._queue and not self._committing:
                # (while the log thread commits, the next messages wait for its answers: the
                # worker sleeps and leaves the CPU to it, the bus and the agents)
                sample = self._spin(inbound)
            if sample is None:
                try:
                    sample = inbound.recv()
                except zenoh.ZError:  # undeclared under us: nothing more will come
                    return
            key_expr = str(sample.key_expr)
            if key_expr == self._own_key:
                self._commit_burst()  # a mark means handled and published; a stop, all of it
                self._drain()
                try:
                    if self._own_message(sample.payload.to_bytes()):
                        return
                except StorageFailure as exc:
                    self._fail(exc)
                continue
            if self.failed is not None or key_expr.count("/") != 2:
                continue  # not sct/<agent>/<topic>; anything after a failure
            if key_expr.rpartition("/")[2] not in _INBOUND:
                continue  # actions (ours), monitor traffic
            try:
                self._grouping = True
                burst += 1
                self.handle(key_expr, sample.payload.to_bytes())
            except Exception as exc:  # the log or the bus failed: the fold may be ahead of it
                log.error("stopping: could not handle a message on %s: %s", key_expr, exc)
                with self._marks:
                    self.failed = exc
                    self._marks.notify_all()

    @property
    def _grouped(self) -> bool:
        return bool(self._grouped_events or self._grouped_actions)

    def _commit_burst(self) -> None:
        """Append what the burst logged in one transaction, then publish its actions: in the
        log thread where it runs (the worker goes on with the next burst), else here."""
        self._grouping = False
        if self.failed is not None:  # nothing more is stored or published
            self._grouped_events, self._grouped_actions = [], []
        if not self._grouped:
            return
        try:
            if self._logger is not None:
                self._hand_over()
            else:
                with self._lock:
                    self._flush()
        except StorageFailure as exc:
            self._fail(exc)

    def _fail(self, exc: BaseException) -> None:
        log.error("stopping: %s", exc)
        with self._marks:
            self.failed = exc
            self._marks.notify_all()
        with self._handed:
            self._handed.notify_all()

    def _flush(self) -> None:
        """(With the lock held.) Commit the grouped events in one transaction, then publish
        the actions; with the log thread, wait until it has done so with all it was given.
        Raises :class:`StorageFailure` where the log failed."""
        if self._logger is not None:
            if self._grouped:
                self._hand_over()
            self._drain()
            if self.failed is not None:
                raise StorageFailure(f"the log failed before: {self.failed}")
            return
        groups, self._grouped_events = self._grouped_events, []
        actions, self._grouped_actions = self._grouped_actions, []
        with self._db:
            self._store(groups, actions)

    def _store(self, groups: list[list[Event]], actions: list[tuple[int, ActionEvent]]) -> None:
        """(With ``_db`` held.) Commit ``groups`` (each message's events) in one transaction,
        then publish ``actions``.  Where that transaction fails, each message's events are
        committed alone, in order, each followed by its actions, up to the one that fails (so
        what was stored before a full disk is still answered); that one stops the service."""
        if groups:
            try:
                self._store_events([e for group in groups for e in group])
            except StorageFailure:
                if len(groups) == 1:
                    raise
                for i, group in enumerate(groups):
                    self._store_events(group)
                    while actions and actions[0][0] <= i + 1:
                        self._put(actions.pop(0)[1])
        for _after, action in actions:
            self._put(action)

    # -- the log thread -------------------------------------------------------------------
    def _hand_over(self) -> None:
        """Give the burst to the log thread, which commits it after those given before it
        (the worker waits only while the thread holds :data:`MAX_QUEUED` messages)."""
        burst = (self._grouped_events, self._grouped_actions)
        self._grouped_events, self._grouped_actions = [], []
        with self._handed:
            self._handed.wait_for(lambda: self._queued < MAX_QUEUED or self.failed is not None)
            self._queue.append(burst)
            self._queued += len(burst[0]) + len(burst[1])
            self._handed.notify_all()

    def _drain(self) -> None:
        """Wait until the log thread has committed and published everything given to it."""
        if self._logger is None:
            return
        with self._handed:
            self._handed.wait_for(lambda: not (self._queue or self._committing))

    def _log_bursts(self) -> None:
        """The log thread: every burst waiting is committed in one transaction (so bursts
        that pile up while a commit waits for the disk share the next one), then their
        actions are published, all in the order the worker handed them over.  After a
        failure of the log nothing more is stored or published."""
        while True:
            with self._handed:
                self._handed.wait_for(lambda: bool(self._queue) or self._closing_log)
                if not self._queue:
                    return
                bursts, self._queue = self._queue, []
                self._committing = True
            groups: list[list[Event]] = []
            actions: list[tuple[int, ActionEvent]] = []
            for burst_groups, burst_actions in bursts:
                actions += [(after + len(groups), action) for after, action in burst_actions]
                groups += burst_groups
            try:
                if self.failed is None:
                    with self._db:
                        self._store(groups, actions)
            except Exception as exc:  # the log or the bus failed: stop (a restart resumes)
                self._fail(exc)
            finally:
                with self._handed:
                    self._committing = False
                    self._queued -= sum(len(g) + len(a) for g, a in bursts)
                    self._handed.notify_all()

    def _stop_logger(self) -> None:
        """Let the log thread commit what it was given, and end it."""
        if self._logger is None:
            return
        with self._handed:
            self._closing_log = True
            self._handed.notify_all()
        self._logger.join()
        self._logger = None
        self._closing_log = False

    def _spin(self, inbound: Any) -> Any:
        """Poll for the next message for ``spin_s``, giving up the CPU between polls."""
        deadline = time.perf_counter() + self.spin_s
        while time.perf_counter() < deadline:
            os.sched_yield()
            sample = inbound.try_recv()
            if sample is not None:
                return sample
        return None

    def _own_message(self, message: bytes) -> bool:
        """A mark of :meth:`wait_idle` (False) or the stop of :meth:`stop` (True)."""
        if message == b"stop":
            return True
        if message == b"sweep":
            if self.failed is None:
                with self._lock:
                    self._keep_ownership()
                    self._abandon_silent_runs()
                    self._park_idle_agents()
                self._end_orphan_runs()
            return False
        with self._marks:
            self._marks_seen = max(self._marks_seen, int(message.split()[1]))
            self._marks.notify_all()
        return False

    def handle(self, key_expr: str, payload: bytes) -> None:
        """Handle one message (the worker calls this; tests may call it directly)."""
        self.stats.received += 1
        try:
            agent, topic = protocol.split_key(key_expr)
            if (
                self._ownership is not None
                and agent not in self._owned
                and not self._take(agent, topic)
            ):
                self.stats.foreign += 1  # another service's agent: it answers, not this one
                return
            if topic == "control":
                self._control(protocol.decode_control(payload, agent, self.limits))
                return
            event = protocol.decode_event(payload, agent, topic, self.limits)
            with self._lock:
                self._event(event)
                self._maybe_snapshot()
        except StorageFailure:
            raise
        except protocol.ProtocolError as exc:
            self._reject(key_expr, exc.reason, str(exc))
        except _Refused as exc:
            self._reject(key_expr, exc.reason, str(exc))
        except (FoldError, EventError) as exc:
            self._reject(key_expr, "bad-event", str(exc))
        except Exception as exc:  # the service's own code failed on this message: drop it
            self._reject(key_expr, "internal", f"{type(exc).__name__}: {exc}", traceback=True)

    def _take(self, agent: str, topic: str | None = None) -> bool:
        """Own ``agent`` if nobody does (services/ownership.py): load every run of it from
        the shared log, so that a run another service was serving goes on where the log has
        it.  False where another service owns it.

        The claim asks the database on the connection the log thread commits with.  For an
        agent another service owns and steps right now (its messages come thick and fast),
        the worker asks only while that connection is free, rather than wait for a commit in
        flight; a new agent, a run announcement, or an agent silent for :data:`SPARSE_S`
        (the retry of an adapter whose service went away) waits for it."""
        own = self._ownership
        assert own is not None
        with self._lock:
            if agent in self._owned:  # taken meanwhile, for a state query
                return True
            now = time.monotonic()
            refused = self._refused.get(agent)
            wait = refused is None or topic in (None, "run") or now - refused > SPARSE_S
            if not self._db.acquire(blocking=wait):
                self._refused[agent] = now
                return False
            try:  # the connection the log thread appends with
                if not own.claim(agent):
                    if len(self._refused) >= MAX_REFUSED:
                        self._refused.clear()
                    self._refused[agent] = now
                    return False
                states = own.load(self.fold, agent)
            except Exception as exc:  # holding a lock on an agent it cannot serve: stop
                raise StorageFailure(f"could not take agent {agent!r} from the log: {exc}") from exc
            finally:
                self._db.release()
            self._refused.pop(agent, None)
            for key in [k for k in self.fold.agents if k[1] == agent]:
                del self.fold.agents[key]
            self.fold.agents.update(states)
            self._slots.pop(agent, None)
            running = [run for (run, _a), st in states.items() if not st.ended]
            if running:
                slot = self._slots[agent] = AgentSlot(running[-1], agent)
                self._recall_from_fold(slot)
            self._owned.add(agent)
            self.stats.taken += 1
        if running:
            log.info("agent %s taken: run %s goes on from the log", agent, running[-1])
        return True

    def _heartbeat_s(self) -> float:
        return self._ownership.heartbeat_s if self._ownership is not None else 0.0

    def _keep_ownership(self) -> None:
        """(Worker, on each sweep.) Show the database this owner is alive; where its locks
        may be gone (the session ended), stop: another service may own its agents now."""
        if self._ownership is None:
            return
        try:
            with self._db:  # the connection the log thread commits with
                self._ownership.keepalive()
        except Exception as exc:
            raise StorageFailure(f"lost the ownership of its agents: {exc}") from exc

    def _end_orphan_runs(self) -> None:
        """(Worker, on a sweep; shards only, now and then.) Take the agents of open runs that
        have been silent for ``limits.abandon_after_s`` and that no service owns (their owner
        and their robot are both gone, so nobody else would ever end them), and end those
        runs as abandoned, as the owner would have."""
        own = self._ownership
        if own is None or self.limits.abandon_after_s <= 0:
            return
        now = time.monotonic()
        if now < self._orphan_scan_at:
            return
        self._orphan_scan_at = now + max(ORPHAN_SCAN_S, self.limits.abandon_after_s / 10)
        try:
            with self._db:
                orphans = own.orphans(self.limits.abandon_after_s)
        except Exception as exc:
            raise StorageFailure(f"could not look for abandoned runs: {exc}") from exc
        for run, agent, silent in orphans:
            if agent in self._owned or not self._take(agent):
                continue  # its owner is alive and ends it itself
            with self._lock:
                slot = self._slots.get(agent)
                if slot is not None and slot.run == run:
                    slot.seen = time.monotonic() - silent  # silent since its last step
                elif self.fold.knows(run, agent):
                    end = EndEvent(run=run, agent=agent)
                    if self.fold.apply(end):
                        self._append([end])
                        self._abandoned(run, agent, silent)
        with self._lock:
            self._abandon_silent_runs()

    def _parks(self) -> bool:
        return self._parking is not None and self.limits.idle_after_s > 0

    def _sweep_now_and_then(self) -> None:
        """Ask the worker to look for silent runs and idle agents, a tenth of the shorter
        of the two times apart."""
        times = [self.limits.abandon_after_s, self.limits.idle_after_s if self._parks() else 0]
        periods = [t / 10 for t in times if t > 0]
        if self._heartbeat_s() > 0:  # an owner's sign of life (services/ownership.py)
            periods.append(self._heartbeat_s())
        period = min(60.0, max(0.05, min(periods)))
        while not self._sweeping.wait(period):
            self._tell_worker(b"sweep")

    def _park_idle_agents(self) -> None:
        """Agents idle for ``limits.idle_after_s`` leave memory (services/parking.py)."""
        if self._parking is None or not self._parks():
            return
        now, seq = time.monotonic(), None
        self._drain()  # a parked agent's snapshot covers all of its events
        for slot in list(self._slots.values()):
            if now - slot.seen < self.limits.idle_after_s:
                continue
            key = (slot.run, slot.agent)
            try:
                with self._db:
                    seq = self.recorder.last_seq() if seq is None else seq
                    self._parking.park(self.fold, self.fold.agents[key], seq)
            except Exception as exc:  # it stays in memory; the log is the truth anyway
                self.rejections.add("park-failed", slot.agent, str(exc))
                continue
            del self.fold.agents[key], self._slots[slot.agent]
            self._away[slot.agent] = (slot.run, slot.seen)
            self.stats.parked += 1

    def _come_back(self, agent: str, run: str | None = None) -> AgentSlot | None:
        """The slot of a parked agent, brought back from its snapshot and the log."""
        away = self._away.get(agent)
        if away is None or self._parking is None or (run is not None and away[0] != run):
            return None
        with self._db:
            st = self._parking.fetch(self.fold, away[0], agent)  # may fail: it stays parked
        del self._away[agent]
        if st is None or st.ended:
            return None
        self.fold.agents[(away[0], agent)] = st
        slot = self._slots[agent] = AgentSlot(away[0], agent)
        self._recall_from_fold(slot)
        self.stats.returned += 1
        return slot

    def _abandon_silent_runs(self) -> None:
        """End every run silent for ``limits.abandon_after_s``: an ``end`` event in the log,
        so that no run stays open forever (an adapter that comes back gets its run refused
        as ended, and starts a new one)."""
        if self.limits.abandon_after_s <= 0:
            return
        now = time.monotonic()
        for slot in list(self._slots.values()):
            silent = now - slot.seen
            if silent < self.limits.abandon_after_s:
                continue
            end = EndEvent(run=slot.run, agent=slot.agent)
            if self.fold.apply(end):  # the fold first: the log holds only what it takes
                self._append([end])
            del self._slots[slot.agent]
            self._abandoned(slot.run, slot.agent, silent)
        for agent, (run, seen) in list(self._away.items()):  # parked: the log only
            if now - seen >= self.limits.abandon_after_s:
                self._append([EndEvent(run=run, agent=agent)])
                del self._away[agent]
                self._abandoned(run, agent, now - seen)

    def _abandoned(self, run: str, agent: str, silent: float) -> None:
        self.stats.abandoned += 1
        log.warning(
            "run %s of agent %s abandoned: nothing from it for %.0f s; its run is ended",
            run,
            agent,
            silent,
        )

    def _reject(self, key_expr: str, reason: str, why: str, *, traceback: bool = False) -> None:
        self.stats.rejected += 1
        self.rejections.add(reason, key_expr, why, traceback=traceback)

    # -- events ---------------------------------------------------------------------------
    def _event(self, event: Event) -> None:
        if isinstance(event, RunEvent):
            self._run(event)
            return
        slot = self._slots.get(event.agent) or self._come_back(event.agent, event.run)
        ended = self.fold.knows(event.run, event.agent) and self._ended(event)
        if isinstance(event, EndEvent) and (slot is None or slot.run != event.run) and ended:
            self.stats.duplicates += 1  # a repeated end of a run that has ended
            return
        if slot is not None and slot.run == event.run:
            slot.seen = time.monotonic()
        if slot is None or slot.run != event.run:
            raise _Refused(
                "no-run",
                f"{event.kind} event for run {event.run!r} of agent "
                f"{event.agent!r}, which has no running run here",
            )
        if isinstance(event, ObsEvent):
            self._obs(slot, event)
        elif (
            isinstance(event, RewardEvent)
            and event.t > self.fold.position(event.run, event.agent).t
        ):
            # a reward names a step whose action is decided; a later one is a stray retry
            # from an episode that has ended
            raise FoldError(f"reward for step {event.t}, which has no action yet")
        elif isinstance(event, RewardEvent | ObjectEvent | EndEvent | PhaseEvent):
            if self.fold.apply(event):  # the fold takes it (or refuses it): then the log
                self._append([event])
            else:
                self.stats.duplicates += 1
            if isinstance(event, EndEvent):
                del self._slots[event.agent]
        else:
            raise FoldError(f"{event.kind} events are the service's own; not accepted")

    def _ended(self, event: Event) -> bool:
        return self.fold.position(event.run, event.agent).ended

    def _run(self, event: RunEvent) -> None:
        self._come_back(event.agent, event.run)  # a parked run announced again
        if not self.fold.knows(event.run, event.agent):
            self._away.pop(event.agent, None)  # a new run: a parked one stays in the log
            if event.agent not in self._slots and len(self._slots) >= self.limits.max_live_agents:
                raise _Refused(
                    "too-many-agents",
                    f"run {event.run!r} of agent {event.agent!r}: this service already runs "
                    f"{len(self._slots)} agents; allowed: at most {self.limits.max_live_agents} "
                    "(end a run, or start another service)",
                )
        # the fold refuses a run whose strategy or model cannot be, or another run event for
        # a stream that has one; the same one again is a retried announcement
        if not self.fold.apply(event):
            self.stats.duplicates += 1
            return
        self._append([event])
        self._slots[event.agent] = AgentSlot(event.run, event.agent)
        log.info(
            "run %s of agent %s starts (%s, h=%s)",
            event.run,
            event.agent,
            event.world,
            list(event.histories),
        )

    def _obs(self, slot: AgentSlot, event: ObsEvent) -> None:
        st = self.fold.position(event.run, event.agent)
        retry = event == slot.last_obs or (event.t != 0 and event.t <= st.t)
        if retry:  # a repeated publish: answer with the action already decided, count nothing
            self.stats.retries += 1
            recent = slot.recent.get((st.episode, event.t))
            if recent is not None:
                self._publish(recent)
            elif event.t == st.t and not slot.paused and not st.decided:
                self._decide(slot, [])  # it waited (for a pause a restart forgot): decide now
            return
        if not self.fold.apply(event):  # the fold knows it already: a retry after a restart
            self.stats.retries += 1
            recent = slot.recent.get((st.episode, event.t))
            if recent is not None:
                self._publish(recent)
            return
        slot.last_obs = event
        if slot.paused:
            self._append([event])
            return
        self._decide(slot, [event])

    def _decide(self, slot: AgentSlot, pending: list[Event]) -> None:
        action = self.fold.act(slot.run, slot.agent)
        st = self.fold.position(slot.run, slot.agent)
        self._append([*pending, action])
        slot.recent[(st.episode, st.t)] = action
        while len(slot.recent) > RECENT_ACTIONS:
            slot.recent.popitem(last=False)
        self.stats.actions += 1
        self._publish(action)

    def _append(self, events: list[Event]) -> None:
        if self._grouping:  # within a burst: committed with the rest of it
            self._grouped_events.append(events)
            return
        self._drain()  # after what the log thread was given
        if self.failed is not None:
            raise StorageFailure(f"the log failed before: {self.failed}")
        with self._db:
            self._store_events(events)

    def _store_events(self, events: list[Event]) -> None:
        try:
            receipt = self.recorder.append(events)
        except Exception as exc:  # nothing of it is stored: stop before acknowledging it
            raise StorageFailure(
                f"the log could not store {events[0].kind} event(s): {exc}"
            ) from exc
        self.stats.logged += receipt.stored
        self.stats.duplicates += receipt.duplicates
        self._since_snapshot += receipt.stored

    def _maybe_snapshot(self) -> None:
        """Snapshot once enough is logged; called after an event is both logged and folded,
        so the snapshot covers exactly the log up to its seq."""
        if not self.snapshot_every or self._since_snapshot < self.snapshot_every or self._away:
            return
        self._flush()  # the snapshot covers the log: what the burst holds goes there first
        if self._snapshot is not None:
            with self._db:
                self._snapshot(self.fold, self.recorder.last_seq())
            self.stats.snapshots += 1
        self._since_snapshot = 0

    def _publish(self, action: ActionEvent) -> None:
        if self._grouping:  # within a burst: after its commit (of what was logged before it)
            self._grouped_actions.append((len(self._grouped_events), action))
            return
        self._drain()  # after the commit of what the log thread holds
        self._put(action)

    def _put(self, action: ActionEvent) -> None:
        pub = self._publishers.get(action.agent)
        if pub is None:
            pub = self._publishers[action.agent] = self.session.declare_publisher(
                protocol.key(action.agent, "action"),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        pub.put(protocol.encode_event(action))

    # -- control and state ----------------------------------------------------------------
    def _control(self, control: protocol.Control) -> None:
        with self._lock:
            slot = self._slots.get(control.agent) or self._come_back(control.agent)
            if slot is None:
                raise _Refused(
                    "no-run", f"control for agent {control.agent!r}, which has no run here"
                )
            st = self.fold.position(slot.run, control.agent)
            slot.seen = time.monotonic()
            if control.command == "pause":
                slot.paused = True
            elif control.command == "resume":
                slot.paused = False
                if st.t >= 0 and not st.decided:
                    self._decide(slot, [])  # the observation that waited gets its action
            else:
                if control.command == "strategy" and control.value not in STRATEGIES:
                    raise FoldError(
                        f"unknown strategy {control.value!r}; allowed: {', '.join(STRATEGIES)}"
                    )
                phase = PhaseEvent(
                    run=slot.run,
                    agent=control.agent,
                    t=max(st.t, 0),
                    phase=control.value if control.command == "phase" else None,
                    strategy=control.value if control.command == "strategy" else None,
                )
                if self.fold.apply(phase):
                    self._append([phase])
                    self._maybe_snapshot()
            log.info("agent %s: %s %s", control.agent, control.command, control.value or "")

    def state(self, agent: str | None = None) -> dict[str, Any]:
        """The model state of one agent (or all), as the queryable answers it; a parked
        agent asked for by name comes back for it (all: only those in memory)."""
        with self._lock:
            if agent is not None and agent in self._away:
                self._come_back(agent)
            agents = [
                {
                    **self.fold.summary_of(r, a),
                    "paused": self._slots.get(a, AgentSlot(r, a)).paused,
                    "running": a in self._slots and self._slots[a].run == r,
                    "owner": self.id,
                }
                for (r, a), _pos in self.fold.positions()
                if (agent is None or a == agent) and self.answers(a)
            ]
            return {
                "service": self.id,
                "stats": self.stats.as_dict(),
                "rejected": self.rejections.as_dict(),
                "last_seq": self._last_seq(),
                "agents": agents,
            }

    def _last_seq(self) -> int:
        with self._db:
            return self.recorder.last_seq()

    def answers(self, agent: str) -> bool:
        """Whether this service answers ``agent`` (with ownership: it owns it)."""
        return self._ownership is None or agent in self._owned

    def _answer(self, query: zenoh.Query) -> None:
        if self._closing:  # stopping: the log may be closed already; the asker retries
            return
        try:
            agent, _ = protocol.split_key(str(query.key_expr))
            if agent != "*" and not self.answers(agent) and not self._take(agent):
                return  # another service's agent: its owner answers
            reply = self.state(None if agent == "*" else agent)
            query.reply(query.key_expr, protocol.encode(reply))
        except Exception as exc:  # a bad query must not take the service down
            # counted by reason, logged once per key (bounded), as any rejected message
            self.rejections.add("bad-query", str(query.key_expr), f"state query failed: {exc}")


class _Refused(ValueError):
    """A message that is well-formed but not accepted now, with the reason it is counted by."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason

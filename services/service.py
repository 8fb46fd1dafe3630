"""The SMC service: zenoh in, the agent host's decision, commit, then publish.

What to do with each message is the agent host's (services/agent.py: admission, episodes,
duplicates, late answers, parking, limits); this shell feeds it the bus and the clock, stores
what it decides (services/commit.py: group commit, the log thread, what a failure stops),
and only then publishes the actions.  On PostgreSQL a shard claims the agents it serves
(services/claims.py, services/ownership.py).  **The log only holds what the fold takes**,
and a refused message is counted by reason (services/rejections.py), never stored.

Messages arrive in one zenoh FIFO channel; one worker thread takes them in arrival order, so
an agent's events are folded in the order they are logged.  The worker handles every message
that is waiting (a burst, up to :data:`MAX_BURST`) before the burst is committed.  After each
message it polls the channel for ``spin_s`` (yielding the CPU) before it blocks: in a closed
loop the next observation comes well within that (docs/performance.md).  The service stops
only when the store itself is gone (``failed``); a restart resumes from the log.
"""

from __future__ import annotations

import itertools
import logging
import os
import threading
import time
import uuid
from typing import Any

import zenoh

from sct_model.events import ActionEvent, RunEvent
from sct_model.fold import Fold
from sensorimotor.services import protocol
from sensorimotor.services.agent import AgentHost, Message, decode
from sensorimotor.services.bus import undeclare_all
from sensorimotor.services.claims import Claims
from sensorimotor.services.commit import Committer, Entry, StorageFailure
from sensorimotor.services.limits import DEFAULT_LIMITS, Limits
from sensorimotor.services.outcome import Need, Outcome
from sensorimotor.services.ownership import Ownership
from sensorimotor.services.parking import Parking
from sensorimotor.services.rejections import Rejections
from sensorimotor.services.stats import ServiceStats
from sensorimotor.store.recorder import Recorder
from sensorimotor.store.replay import replay

__all__ = ["MAX_BURST", "PIPELINE", "SPIN_S", "SMCService", "ServiceStats", "StorageFailure"]

log = logging.getLogger("sct.service")

_INBOUND = frozenset(protocol.INBOUND)
SPIN_S = 0.002
"""How long the worker polls for the next message before it blocks (see the docstring)."""
CHANNEL_CAPACITY = 1 << 16
"""Messages the inbound channel holds; a full channel holds up the session's receiving."""
MAX_BURST = 512
"""Messages the worker handles at most before it commits what they logged (group commit)."""
PIPELINE: bool | None = None
"""Commit in the log thread (services/commit.py): True, False, or None for where the commit
waits on a server (PostgreSQL)."""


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
        self.session, self.recorder, self.limits, self.spin_s = session, recorder, limits, spin_s
        self.id = service_id or uuid.uuid4().hex[:8]
        self.stats = ServiceStats()
        self.rejections = Rejections(log)
        self.snapshot_every, self._snapshot, self._since_snapshot = snapshot_every, snapshot, 0
        self._parking = parking
        pipeline = PIPELINE if pipeline is None else pipeline
        if pipeline is None:
            pipeline = getattr(recorder, "dialect", None) == "postgresql"
        self.committer = Committer(
            recorder, self._put, self._unstorable, self._stored, pipeline=pipeline
        )
        self.pipeline = pipeline
        self._claims = None if ownership is None else Claims(ownership, self.committer.connection)
        self.host = AgentHost(
            fold,
            limits,
            now=time.monotonic(),
            parks=parking is not None,
            shard=ownership is not None,
            stats=self.stats,
        )
        self._lock = threading.Lock()
        """The one lock: whoever asks the host (the worker; a state query) holds it."""
        # the worker's own messages (stop, marks, sweeps) come through the same channel, after
        # what arrived before them, on a key only this subscriber sees (never leaving it)
        self._own_key = f"{protocol.key('_service', uuid.uuid4().hex)}/worker"
        self._marks: dict[int, threading.Event] = {}
        self._mark_ids = itertools.count(1)
        self._in_burst = False
        self._inbound: Any = None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared: list[Any] = []
        self._worker: threading.Thread | None = None
        self._sweeper: threading.Thread | None = None
        self._sweeping = threading.Event()
        self._closing = False  # set by stop(): a query still in flight gets no answer
        if self.host.slots:  # a restart: what each running agent was last answered
            since = max(0, recorder.last_seq() - 4096)
            self.host.recall(s.event for s in recorder.read(since))

    @property
    def fold(self) -> Fold:
        return self.host.fold

    @property
    def failed(self) -> BaseException | None:
        """Set when the store failed and the worker stopped (a restart resumes from the log)."""
        return self.committer.failed

    @failed.setter
    def failed(self, exc: BaseException | None) -> None:
        self.committer.failed = exc

    # -- lifecycle ------------------------------------------------------------------------
    def start(self) -> SMCService:
        self._closing = False
        s = self.session
        # one subscriber for every inbound topic, so messages keep the order they were sent in
        self._inbound = s.declare_subscriber(
            f"{protocol.ROOT}/**", zenoh.handlers.FifoChannel(CHANNEL_CAPACITY)
        )
        self._declared.append(self._inbound)
        self._declared.append(s.declare_queryable(protocol.key("*", "state"), self._answer))
        self._declared.append(s.liveliness().declare_token(protocol.live_key("service", self.id)))
        self.committer.start()
        self._worker = threading.Thread(target=self._work, name="sct-service", daemon=True)
        self._worker.start()
        periods = [t / 10 for t in (self.limits.abandon_after_s, self.limits.idle_after_s) if t > 0]
        if self._claims is not None and self._claims.ownership.heartbeat_s > 0:
            periods.append(self._claims.ownership.heartbeat_s)  # an owner's sign of life
        if periods and (self.limits.abandon_after_s > 0 or self.host.parks or self._claims):
            self._sweeping.clear()
            period = min(60.0, max(0.05, min(periods)))
            self._sweeper = threading.Thread(target=self._sweep_every, args=(period,), daemon=True)
            self._sweeper.start()
        log.info("service %s up: %d agent(s) continue", self.id, len(self.host.slots))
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
            self.committer.stop()
            if self.failed is None:  # after a failure the fold may be ahead of the log
                self.take_snapshot()
        self.committer.stop()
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
        n = next(self._mark_ids)
        done = self._marks[n] = threading.Event()
        self._tell_worker(b"mark %d" % n)
        deadline = time.monotonic() + timeout
        while not done.wait(0.02):
            if self.failed is not None:
                return True
            if time.monotonic() > deadline:
                return False
        return True

    def _tell_worker(self, message: bytes) -> None:
        self.session.put(self._own_key, message, allowed_destination=zenoh.Locality.SESSION_LOCAL)

    def take_snapshot(self) -> None:
        if self._snapshot is None or self.failed is not None or self.host.away:
            return  # with agents parked the fold is not all of the log: the next one will be
        with self._lock:
            self.committer.flush()
            with self.committer.connection:
                seq = self.recorder.last_seq()
                if seq == 0:
                    return
                self._snapshot(self.fold, seq)
            self.stats.snapshots += 1
            self._since_snapshot = 0

    # -- receiving ------------------------------------------------------------------------
    def _work(self) -> None:
        inbound, burst, committer = self._inbound, 0, self.committer
        while True:
            sample = inbound.try_recv() if burst < MAX_BURST else None
            if sample is None and (burst or committer.pending):
                burst, self._in_burst = 0, False
                committer.commit()  # nothing more waiting: commit, then publish
                continue
            if sample is None and self.spin_s > 0 and not committer.busy:
                sample = self._spin(inbound)  # (while the log thread commits, sleep)
            if sample is None:
                try:
                    sample = inbound.recv()
                except zenoh.ZError:  # undeclared under us: nothing more will come
                    return
            key_expr = str(sample.key_expr)
            if key_expr == self._own_key:
                burst, self._in_burst = 0, False
                committer.commit()  # a mark means handled and published; a stop, all of it
                committer.drain()
                if self._own_message(sample.payload.to_bytes()):
                    return
                continue
            if self.failed is not None or key_expr.count("/") != 2:
                continue  # not sct/<agent>/<topic>; anything after a failure
            if key_expr.rpartition("/")[2] not in _INBOUND:
                continue  # actions (ours), monitor traffic
            try:
                self._in_burst = True
                burst += 1
                self.handle(key_expr, sample.payload.to_bytes())
            except Exception as exc:  # the store or the bus failed: the fold may be ahead
                committer.fail(exc)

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
        """A stop (True), a sweep, or a mark of :meth:`wait_idle`."""
        if message == b"stop":
            return True
        if message == b"sweep":
            try:
                self._sweep()
            except StorageFailure as exc:
                self.committer.fail(exc)
            return False
        done = self._marks.pop(int(message.split()[1]), None)
        if done is not None:
            done.set()
        return False

    def handle(self, key_expr: str, payload: bytes) -> None:
        """Handle one message (the worker calls this; tests may call it directly, and then
        it is stored at once).  Raises :class:`StorageFailure` where the store is gone."""
        self.stats.received += 1
        with self._lock:
            if self.committer.poisoned:
                self._reload_poisoned()
            try:
                message = decode(key_expr, payload, self.limits)
            except protocol.ProtocolError as exc:
                self.stats.rejected += 1
                self.rejections.add(exc.reason, key_expr, str(exc))
                return
            now = time.monotonic()
            out = self.host.take(message, now)
            if out.needs is not None:
                states = self._fetch(out.needs, message, key_expr)
                if states is None:
                    return
                out = self.host.take_with(out.needs, states, message, now)
            self._settle(out, key_expr)
            if not self._in_burst:
                self.committer.flush()
            if self.snapshot_every and self._since_snapshot >= self.snapshot_every:
                self._maybe_snapshot()

    def _fetch(self, need: Need, message: Message | None, key_expr: str) -> dict[Any, Any] | None:
        """What ``need`` asks for: a claim and the agent's runs (a shard), or a parked run;
        None where another service owns the agent (or the parked run could not be fetched)."""
        if need.run is None:
            assert self._claims is not None
            urgent = message is None or isinstance(message, RunEvent)
            states = self._claims.take(need.agent, self.fold, urgent=urgent)
            if states is None and message is not None:
                self.stats.foreign += 1  # another service's agent: it answers, not this one
            running = [run for (run, _a), st in (states or {}).items() if not st.ended]
            if running:
                log.info("agent %s taken: run %s goes on from the log", need.agent, running[-1])
            return states
        assert self._parking is not None
        try:
            with self.committer.connection:
                st = self._parking.fetch(self.fold, need.run, need.agent)
        except Exception as exc:  # it stays parked; the log is the truth anyway
            self.stats.rejected += 1
            self.rejections.add("internal", key_expr, f"could not bring back: {exc}")
            return None
        return {} if st is None else {(need.run, need.agent): st}

    def _settle(self, out: Outcome, key_expr: str) -> None:
        """(Lock held.) Count the refusal; hand the events and actions to the committer."""
        if out.refusal is not None:
            r = out.refusal
            self.rejections.add(r.reason, key_expr, r.why, traceback=r.internal)
        if out.released:
            self._release(out.released)
        by_agent: dict[str, list[Any]] = {}
        for e in out.events:
            by_agent.setdefault(e.agent, []).append(e)
            if e.kind == "run":
                log.info("run %s of agent %s starts (%s)", e.run, e.agent, e.world)  # type: ignore[attr-defined]
        for agent, events in by_agent.items():  # (one agent but for a sweep's)
            self.committer.add(agent, events, [a for a in out.actions if a.agent == agent])
        for action in out.actions:
            if action.agent not in by_agent:
                self.committer.add(action.agent, [], [action])
        for run, agent, silent in out.abandoned:
            log.warning(
                "run %s of agent %s abandoned: nothing from it for %.0f s; its run is ended",
                *(run, agent, silent),
            )

    def _release(self, agents: list[str], flush: bool = True) -> None:
        """Let go of ``agents``' claims, once what this service logged of them is stored
        (the worker's burst is committed by the worker alone: ``flush`` False elsewhere)."""
        if self._claims is not None:
            if flush:
                self.committer.flush()
            self._claims.release(agents)

    def _maybe_snapshot(self) -> None:
        """(Lock held.) Snapshot once enough is logged (covering the log up to its seq)."""
        if self._snapshot is None or self.host.away:
            return
        self.committer.flush()
        with self.committer.connection:
            self._snapshot(self.fold, self.recorder.last_seq())
        self.stats.snapshots += 1
        self._since_snapshot = 0

    # -- the committer's callbacks (worker or log thread) ---------------------------------
    def _put(self, action: ActionEvent) -> None:
        pub = self._publishers.get(action.agent)
        if pub is None:
            pub = self._publishers[action.agent] = self.session.declare_publisher(
                protocol.key(action.agent, "action"),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        pub.put(protocol.encode_event(action))

    def _stored(self, new: int, duplicates: int) -> None:
        self.stats.logged += new
        self.stats.duplicates += duplicates
        self._since_snapshot += new

    def _unstorable(self, entry: Entry, why: BaseException | None) -> None:
        kind = entry.events[0].kind if entry.events else "action"
        key = protocol.key(entry.agent, protocol.KIND_TOPIC[kind])
        self.stats.rejected += 1
        why_text = f"the log refused it: {why}" if why else "an earlier event of it was refused"
        self.rejections.add("unstorable", key, f"{kind} event(s) not stored ({why_text})")

    def _reload_poisoned(self) -> None:
        """(Lock held.) Agents with a message the store refused: folded afresh from the log,
        once everything decided after it is refused too."""
        self.committer.flush()
        fold, now = self.fold, time.monotonic()
        for agent in sorted(self.committer.poisoned):
            with self.committer.connection:
                result = replay(
                    self.recorder, histories=fold.histories, belief=fold.belief, agent=agent,
                    progress=False, use_snapshots=False,
                )  # fmt: skip
                tail = list(self.recorder.read(max(0, self.recorder.last_seq() - 4096)))
            self.host.reload(agent, result.fold.agents, now)
            self.host.recall(s.event for s in tail if s.event.agent == agent)
            self.committer.cure(agent)

    # -- time -----------------------------------------------------------------------------
    def _sweep_every(self, period: float) -> None:
        while not self._sweeping.wait(period):
            self._tell_worker(b"sweep")

    def _sweep(self) -> None:
        """(Worker.) Keep ownership, end silent runs, park idle agents, end orphan runs."""
        if self.failed is not None:
            return
        with self._lock:
            if self._claims is not None:
                self._claims.keepalive()
            self.committer.flush()  # a parked agent's snapshot covers all of its events
            self._settle_sweep(self.host.sweep(time.monotonic()))
        if self._claims is None:
            return
        for run, agent, silent in self._claims.orphans(self.limits.abandon_after_s):
            with self._lock:  # a run nobody would end: take it, and end it as abandoned
                if agent in self.host.held:
                    continue
                states = self._fetch(Need(agent), None, protocol.key(agent, "run"))
                if states is None:
                    continue
                now = time.monotonic()
                self.host.adopt(Need(agent), states, now)
                self._settle(self.host.orphan(run, agent, silent, now), protocol.key(agent, "run"))
        with self._lock:
            self._settle_sweep(self.host.sweep(time.monotonic()))

    def _settle_sweep(self, out: Outcome) -> None:
        self._settle(out, f"{protocol.ROOT}/sweep")
        self.committer.flush()
        if not out.parked:
            return
        assert self._parking is not None
        with self.committer.connection:
            seq = self.recorder.last_seq()
        for st in out.parked:
            try:
                with self.committer.connection:
                    self._parking.park(self.fold, st, seq)
            except Exception as exc:  # it stays in memory; the log is the truth anyway
                self.rejections.add("park-failed", st.run.agent, str(exc))
                self.host.keep(st, time.monotonic())
                continue
            if self._claims is not None:
                self._claims.release([st.run.agent])

    # -- state ----------------------------------------------------------------------------
    def state(self, agent: str | None = None) -> dict[str, Any]:
        """The model state of one agent (or all), as the queryable answers it; a parked
        agent asked for by name comes back for it (all: only those in memory)."""
        with self._lock:
            return self._state(agent)

    def _state(self, agent: str | None) -> dict[str, Any]:
        need = None if agent is None or self._claims else self.host.need_for(agent)
        if need is not None:
            states = self._fetch(need, None, protocol.key(agent or "*", "state"))
            if states is not None:
                self.host.adopt(need, states, time.monotonic())
        agents = [
            {**self.fold.summary_of(r, a), **self.host.flags(r, a), "owner": self.id}
            for (r, a), _pos in self.fold.positions()
            if (agent is None or a == agent) and self.answers(a)
        ]
        with self.committer.connection:
            last_seq = self.recorder.last_seq()
        return {
            "service": self.id,
            "stats": self.stats.as_dict(),
            "rejected": self.rejections.as_dict(),
            "last_seq": last_seq,
            "agents": agents,
        }

    def answers(self, agent: str) -> bool:
        """Whether this service answers ``agent`` (a shard: it holds it)."""
        return self._claims is None or agent in self.host.held

    def _answer(self, query: zenoh.Query) -> None:
        if self._closing:  # stopping: the log may be closed already; the asker retries
            return
        try:
            agent, _ = protocol.split_key(str(query.key_expr))
            with self._lock:
                if agent != "*" and not self.answers(agent):  # its owner answers
                    need = Need(agent)
                    states = self._fetch(need, None, str(query.key_expr))
                    if states is None:
                        return
                    self.host.adopt(need, states, time.monotonic())
                    reply = self._state(agent)
                    if not self.host.running(agent):  # claimed only to answer: let go
                        self.host.let_go(agent)
                        self._release([agent], flush=False)
                    else:
                        self.stats.taken += 1
                else:
                    reply = self._state(None if agent == "*" else agent)
            query.reply(query.key_expr, protocol.encode(reply))
        except Exception as exc:  # a bad query must not take the service down
            # counted by reason, logged once per key (bounded), as any rejected message
            self.rejections.add("bad-query", str(query.key_expr), f"state query failed: {exc}")

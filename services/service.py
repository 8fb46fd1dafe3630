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

import logging
import threading
import time
import uuid
from typing import Any

import zenoh

from sct_model.events import RunEvent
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
from sensorimotor.services.publish import Publishers
from sensorimotor.services.rejections import Rejections
from sensorimotor.services.stats import ServiceStats
from sensorimotor.services.supply import TAIL, States, Supply
from sensorimotor.services.worker import Worker
from sensorimotor.store.errors import ConcurrencyConflict
from sensorimotor.store.recorder import Recorder

__all__ = ["MAX_BURST", "PIPELINE", "SPIN_S", "SMCService", "ServiceStats", "StorageFailure"]

log = logging.getLogger("sct.service")

SPIN_S = 0.002
"""How long the worker polls for the next message before it blocks (see the docstring)."""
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
        seen: int | None = None,
    ) -> None:
        self.session, self.recorder, self.limits, self.spin_s = session, recorder, limits, spin_s
        self.id = service_id or uuid.uuid4().hex[:8]
        self.stats = ServiceStats()
        self.rejections = Rejections(log)
        self.snapshot_every, self._snapshot, self._since_snapshot = snapshot_every, snapshot, 0
        self._publishers = Publishers(session)
        pipeline = PIPELINE if pipeline is None else pipeline
        if pipeline is None:
            pipeline = getattr(recorder, "dialect", None) == "postgresql"
        self.committer = Committer(
            recorder,
            self._publishers.put,
            self._unstorable,
            self._stored,
            pipeline=pipeline,
            seen=seen,  # the fold holds the log up to there (services/commit.py)
            follow_others=ownership is None,
        )
        self.pipeline = pipeline
        self._claims = (
            None
            if ownership is None
            else Claims(ownership, self.committer.connection, self.committer.writer)
        )
        self.supply = Supply(recorder, self.committer, self.rejections, self._claims, parking)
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
        self._worker = Worker(session, self.handle, self._sweep, self.committer)
        self._declared: list[Any] = []
        self._closing = False  # set by stop(): a query still in flight gets no answer
        if self.host.slots:  # a restart: what each running agent was last answered
            since = max(0, recorder.last_seq() - TAIL)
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
        self.committer.start()
        self._declared.append(self._worker.start(self.spin_s, MAX_BURST))
        self._declared.append(s.declare_queryable(protocol.key("*", "state"), self._answer))
        self._declared.append(s.liveliness().declare_token(protocol.live_key("service", self.id)))
        periods = [t / 10 for t in (self.limits.abandon_after_s, self.limits.idle_after_s) if t > 0]
        if self._claims is not None and self._claims.ownership.heartbeat_s > 0:
            periods.append(self._claims.ownership.heartbeat_s)  # an owner's sign of life
        if periods and (self.limits.abandon_after_s > 0 or self.host.parks or self._claims):
            self._worker.sweep_every(min(60.0, max(0.05, min(periods))))
        log.info("service %s up: %d agent(s) continue", self.id, len(self.host.slots))
        return self

    def stop(self) -> None:
        """Finish what is queued, snapshot, undeclare everything; safe to call twice."""
        self._closing = True
        if self._worker.stop():
            self.committer.stop()
            if self.failed is None:  # after a failure the fold may be ahead of the log
                self.take_snapshot()
        self.committer.stop()
        undeclare_all(list(reversed(self._declared)))
        self._declared.clear()
        self._publishers.close()

    def __enter__(self) -> SMCService:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def wait_idle(self, timeout: float = 5.0) -> bool:
        """Block until the worker has handled every message that arrived before this call
        (for tests and demos); True at once where the worker is not running or has failed."""
        return self._worker.wait_idle(timeout)

    def take_snapshot(self) -> None:
        with self._lock:
            self._snapshot_now()

    def _snapshot_now(self) -> None:
        """(Lock held.) A snapshot covering the log up to its last seq, where one is wanted."""
        if self._snapshot is None or self.failed is not None or self.host.away:
            return  # with agents parked the fold is not all of the log: the next one will be
        self.committer.flush()
        if self.committer.needs_care:  # other writers' rows first (services/commit.py)
            self._reload_poisoned()
        with self.committer.connection:
            seq = self.recorder.last_seq()
            if seq == 0:
                return
            self._snapshot(self.fold, seq)
        self.stats.snapshots += 1
        self._since_snapshot = 0

    # -- receiving ------------------------------------------------------------------------
    def handle(self, key_expr: str, payload: bytes) -> None:
        """Handle one message (the worker calls this; tests may call it directly, and then
        it is stored at once).  Raises :class:`StorageFailure` where the store is gone."""
        self.stats.received += 1
        with self._lock:
            if self.committer.needs_care:  # a refused event, or another writer's rows
                self._reload_poisoned()
            try:
                message = decode(key_expr, payload, self.limits)
            except protocol.ProtocolError as exc:
                self.stats.rejected += 1
                return self.rejections.add(exc.reason, key_expr, str(exc))
            now = time.monotonic()
            out = self.host.take(message, now)
            if out.needs is not None:
                states = self._fetch(out.needs, message, key_expr)
                if states is None:
                    return
                out = self.host.take_with(out.needs, states, message, now)
            self._settle(out, key_expr)
            if not self._worker.in_burst:
                self.committer.flush()
            if self.snapshot_every and self._since_snapshot >= self.snapshot_every:
                self._snapshot_now()

    def _fetch(self, need: Need, message: Message | None, key: str) -> States | None:
        urgent = message is None or isinstance(message, RunEvent)  # see services/claims.py
        states = self.supply.fetch(need, self.fold, urgent=urgent, key=key)
        if states is None and message is not None:
            self.stats.foreign += need.run is None  # another service's agent answers it
            self.stats.rejected += need.run is not None
        return states

    def _settle(self, out: Outcome, key_expr: str) -> None:
        """(Lock held.) Count the refusal; hand the events and actions to the committer."""
        if out.refusal is not None:
            r = out.refusal
            self.rejections.add(r.reason, key_expr, r.why, traceback=r.internal)
        if out.released:
            self.supply.release(out.released)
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

    # -- the committer's callbacks (worker or log thread) ---------------------------------
    def _stored(self, new: int, duplicates: int) -> None:
        self.stats.logged += new
        self.stats.duplicates += duplicates
        self._since_snapshot += new

    def _unstorable(self, entry: Entry, why: BaseException | None) -> None:
        kind = entry.events[0].kind if entry.events else "action"
        key = protocol.key(entry.agent, protocol.KIND_TOPIC[kind])
        self.stats.rejected += 1
        why_text = f"the log refused it: {why}" if why else "an earlier event of it was refused"
        reason = "conflict" if isinstance(why, ConcurrencyConflict) else "unstorable"
        self.rejections.add(reason, key, f"{kind} event(s) not stored ({why_text})")

    def _reload_poisoned(self) -> None:
        """(Lock held.) Agents with a message the store refused: folded afresh from the log,
        once everything decided after it is refused too."""
        self.committer.flush()
        agents, events = self.committer.cure(self.fold, self.host.running)
        self.host.unstorable(events)
        for agent in sorted(agents):
            states, tail = self.supply.refold(agent, self.fold)
            self.host.reload(agent, states, time.monotonic())
            self.host.recall(tail)

    # -- time -----------------------------------------------------------------------------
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
        for st in self.supply.park(self.fold, out.parked):
            self.host.keep(st, time.monotonic())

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
        agents = [{**a, "owner": self.id} for a in self.host.summaries(agent)]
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
        return self.host.answers(agent)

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
                        self.supply.release([agent], flush=False)
                    else:
                        self.stats.taken += 1
                else:
                    reply = self._state(None if agent == "*" else agent)
            query.reply(query.key_expr, protocol.encode(reply))
        except Exception as exc:  # a bad query must not take the service down
            # counted by reason, logged once per key (bounded), as any rejected message
            self.rejections.add("bad-query", str(query.key_expr), f"state query failed: {exc}")

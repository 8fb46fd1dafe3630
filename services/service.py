"""The SMC service: zenoh in, the agent host's decision, commit, then publish.

What to do with each message is the agent host's (services/agent.py: admission, episodes,
duplicates, late answers, parking, limits); this shell feeds it the bus and the clock, stores
what it decides (services/commit.py: group commit, the log thread, what a failure stops),
and only then publishes the actions.  On PostgreSQL a shard claims the agents it serves
(services/claims.py, services/ownership.py).  **The log only holds what the fold takes**,
and a refused message is counted by reason (services/rejections.py), never stored.

Messages arrive in one zenoh FIFO channel; one worker thread takes them in arrival order, so
an agent's events are folded in the order they are logged.  The worker handles every message
that is waiting (a burst, up to ``max_burst``) before the burst is committed.  After each
message it polls the channel for ``spin_s`` (yielding the CPU) before it blocks: in a closed
loop the next observation comes well within that (docs/performance.md).  The service stops
only when the store itself is gone (``failed``); a restart resumes from the log.  Runs that
end or are replaced leave memory (services/gone.py); state queries are answered a bounded
page at a time off the worker's thread (services/state.py).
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
from sensorimotor.services.state import StateDesk, parse_ask
from sensorimotor.services.stats import ServiceStats, memory_full
from sensorimotor.services.supply import TAIL, States, Supply
from sensorimotor.services.worker import Worker
from sensorimotor.store.errors import ConcurrencyConflict
from sensorimotor.store.recorder import Recorder

__all__ = ["MAX_BURST", "SPIN_S", "SMCService", "ServiceStats", "StorageFailure"]

log = logging.getLogger("sct.service")

SPIN_S = 0.002
"""How long the worker polls for the next message before it blocks (see the docstring)."""
MAX_BURST = 512
"""Messages the worker handles at most before it commits what they logged (group commit)."""
MEMORY_EVERY_S = 1.0
"""How often the service looks at its memory, where it has a budget (``limits.max_memory``)."""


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
        max_burst: int = MAX_BURST,
    ) -> None:
        """``pipeline``: commit in the log thread (services/commit.py), None: where the commit
        waits on a server (PostgreSQL); ``max_burst``: messages handled at most before they
        are committed (group commit; 1: each alone)."""
        self.session, self.recorder, self.limits, self.spin_s = session, recorder, limits, spin_s
        self.max_burst = max_burst
        self.id = service_id or uuid.uuid4().hex[:8]
        self.stats = ServiceStats()
        self.rejections = Rejections(log)
        self.snapshot_every, self._snapshot, self._since_snapshot = snapshot_every, snapshot, 0
        self._publishers = Publishers(session)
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
            forgets=True,
            stats=self.stats,
        )
        self.lock = threading.Lock()
        """The one lock: whoever asks the host (the worker; a state query) holds it."""
        self._worker = Worker(session, self.handle, self._sweep, self.committer)
        self.desk = StateDesk(self)
        self._declared: list[Any] = []
        self.closing = False  # set by stop(): a query still in flight gets no answer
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
        self.closing = False
        s = self.session
        self.committer.start()
        self._declared.append(self._worker.start(self.spin_s, self.max_burst))
        self._declared.append(s.declare_queryable(protocol.key("*", "state"), self.desk.answer))
        self._declared.append(s.liveliness().declare_token(protocol.live_key("service", self.id)))
        periods = [t / 10 for t in (self.limits.abandon_after_s, self.limits.idle_after_s) if t > 0]
        if self._claims is not None and self._claims.ownership.heartbeat_s > 0:
            periods.append(self._claims.ownership.heartbeat_s)  # an owner's sign of life
        budget = self.limits.max_memory > 0  # its look at memory
        if budget:
            periods.append(MEMORY_EVERY_S)
        swept = budget or self.limits.abandon_after_s > 0 or self.host.parks or self._claims
        if periods and swept:
            self._worker.sweep_every(min(60.0, max(0.05, min(periods))))
        log.info("service %s up: %d agent(s) continue", self.id, len(self.host.slots))
        return self

    def stop(self) -> None:
        """Finish what is queued, snapshot, undeclare everything; safe to call twice."""
        self.closing = True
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
        with self.lock:
            self._snapshot_now()

    def _snapshot_now(self) -> None:
        """(Lock held.) A snapshot covering the log up to its last seq, where one is wanted."""
        partial = self.host.away or (self.host.gone and self._claims is None)
        if self._snapshot is None or self.failed is not None or partial:
            return  # with agents parked or runs gone the fold is not all of the log
        self.committer.flush()
        if self.committer.needs_care:  # other writers' rows first (services/commit.py)
            self.supply.cure(self.host, time.monotonic())
        with self.committer.connection:
            seq = self.recorder.last_seq()
            if seq == 0:
                return
            self._snapshot(self.fold, seq)
        self.stats.snapshots += 1
        self._since_snapshot = 0

    # -- receiving ------------------------------------------------------------------------
    def handle(self, key_expr: str, payload: bytes, peer: str | None = None) -> None:
        """Handle one message (the worker calls this; tests may call it directly, and then
        it is stored at once).  Raises :class:`StorageFailure` where the store is gone."""
        self.stats.received += 1
        with self.lock:
            if self.committer.needs_care:  # a refused event, or another writer's rows
                self.supply.cure(self.host, time.monotonic())
            try:
                message = decode(key_expr, payload, self.limits)
            except protocol.ProtocolError as exc:
                self.stats.rejected += 1
                return self.rejections.add(exc.reason, key_expr, str(exc))
            now = time.monotonic()
            out = self.host.take(message, now, peer)
            if out.needs is not None:
                states = self.fetch(out.needs, message, key_expr)
                if states is None:
                    return
                out = self.host.take_with(out.needs, states, message, now, peer)
            self._settle(out, key_expr)
            if not self._worker.in_burst:
                self.committer.flush()
            if self.snapshot_every and self._since_snapshot >= self.snapshot_every:
                self._snapshot_now()

    def fetch(self, need: Need, message: Message | None, key: str) -> States | None:
        urgent = message is None or isinstance(message, RunEvent)  # see services/claims.py
        states = self.supply.fetch(need, self.fold, urgent=urgent, key=key)
        if states is None and message is not None:
            self.stats.foreign += need.run is None  # another service's agent answers it
            self.stats.rejected += need.run is not None
        return states

    def _settle(self, out: Outcome, key_expr: str) -> None:
        """(Lock held.) Count the refusal; hand the events and actions to the committer."""
        events, actions = out.events, out.actions
        if (  # a step: one agent's observation and its action
            len(events) == 2
            and events[0].kind == "obs"
            and len(actions) == 1
            and actions[0] is events[1]
            and not (out.refusal or out.released or out.abandoned)
        ):
            return self.committer.add(actions[0].agent, events, actions)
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

    # -- time -----------------------------------------------------------------------------
    def _sweep(self) -> None:
        """(Worker.) Keep ownership, end silent runs, park idle agents, end orphan runs."""
        if self.failed is not None:
            return
        self.host.memory_full = memory_full(self.limits.max_memory, self.host.memory_full)
        with self.lock:
            if self._claims is not None:
                self._claims.keepalive()
            self.committer.flush()  # a parked agent's snapshot covers all of its events
            self._settle_sweep(self.host.sweep(time.monotonic()))
        if self._claims is None:
            return
        for run, agent, silent in self._claims.orphans(self.limits.abandon_after_s):
            with self.lock:  # a run nobody would end: take it, and end it as abandoned
                if agent in self.host.held:
                    continue
                states = self.fetch(Need(agent), None, protocol.key(agent, "run"))
                if states is None:
                    continue
                now = time.monotonic()
                self.host.adopt(Need(agent), states, now)
                self._settle(self.host.orphan(run, agent, silent, now), protocol.key(agent, "run"))
        with self.lock:
            self._settle_sweep(self.host.sweep(time.monotonic()))

    def _settle_sweep(self, out: Outcome) -> None:
        self._settle(out, f"{protocol.ROOT}/sweep")
        self.committer.flush()
        for st in self.supply.park(self.fold, out.parked):
            self.host.keep(st, time.monotonic())

    # -- state ----------------------------------------------------------------------------
    def state(self, agent: str | None = None, **ask: Any) -> dict[str, Any]:
        """The state reply for ``agent`` (None: every running agent), as a query gets it:
        ``run``, ``after`` and ``limit`` as in services/state.py."""
        asked = protocol.encode(ask) if ask else None
        return self.desk.page(parse_ask(agent or "*", asked)) or {"agents": []}

    def answers(self, agent: str) -> bool:
        """Whether this service answers ``agent`` (a shard: it holds it)."""
        return self.host.answers(agent)

"""The state reply: what the service says of its agents, a bounded page at a time.

A query on ``sct/<agent>/state`` (or ``sct/*/state``: every running agent, and those whose
run left memory lately, services/gone.py) may carry a MessagePack map as its payload:
``run`` (one run of the agent), ``after`` (the cursor: the last agent, or run, of the page
before) and ``limit`` (at most :data:`PAGE` agents, or :data:`RUN_PAGE` runs of one agent).
The reply names the next page's cursor in ``next`` (None: the last page).  A run that left
memory (ended or replaced) is folded from the log for the page that lists it, outside the
service's lock (the latest few are answered as they left).

Queries come on zenoh's threads, not on the worker's; the service's lock is held only to copy
the page's summaries (a bounded number), so the step path waits for at most one page.  Each
peer (where the bus names it; all unnamed peers share one) may ask for the list of agents
``limits.state_per_peer_s`` times a second (and all peers together :data:`LISTS_PER_S`
times), and as often for each one agent; more are counted (``state-rate``) and not answered.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any, Protocol

import zenoh

from sensorimotor.services import protocol
from sensorimotor.services.agent import AgentHost, Message
from sensorimotor.services.commit import Committer
from sensorimotor.services.limits import Buckets, Limits
from sensorimotor.services.outcome import Need
from sensorimotor.services.rejections import Rejections
from sensorimotor.services.stats import ServiceStats
from sensorimotor.services.supply import States, Supply
from sensorimotor.store.recorder import Recorder


class Served(Protocol):
    """What the desk reads of the service (services/service.py)."""

    id: str
    host: AgentHost
    lock: threading.Lock
    limits: Limits
    closing: bool
    committer: Committer
    recorder: Recorder
    supply: Supply
    stats: ServiceStats
    rejections: Rejections

    def fetch(self, need: Need, message: Message | None, key: str) -> States | None: ...


PAGE = 100
"""Agents a page of ``sct/*/state`` lists at most."""
RUN_PAGE = 16
"""Runs of one agent a page lists at most (those out of memory are folded from the log)."""
LISTS_PER_S = 10.0
"""Lists of agents (``sct/*/state``) answered a second, over all peers (a page costs the
worker's lock about a millisecond per ten agents)."""
MAX_ASK = 1024
"""Bytes of a query's payload."""


@dataclass(frozen=True, slots=True)
class Ask:
    """What a state query asks: ``agent`` ("*": every running agent), one ``run`` of it, the
    page after ``after``, at most ``limit`` entries."""

    agent: str
    run: str | None = None
    after: str | None = None
    limit: int = PAGE


def parse_ask(agent: str, payload: bytes | None) -> Ask:
    """The query's payload (empty: the first page), or
    :class:`~sensorimotor.services.protocol.ProtocolError` naming what is wrong."""
    most = PAGE if agent == "*" else RUN_PAGE
    if not payload:
        return Ask(agent, limit=most)
    asked = protocol.decode(payload, MAX_ASK)
    run, after, limit = asked.get("run"), asked.get("after"), asked.get("limit", most)
    for name, value in (("run", run), ("after", after)):
        if value is not None and (not isinstance(value, str) or len(value) > 200):
            raise protocol.ProtocolError(f"state query {name} {value!r}; allowed: an id")
    if isinstance(limit, bool) or not isinstance(limit, int) or not 1 <= limit <= most:
        raise protocol.ProtocolError(f"state query limit {limit!r}; allowed: 1..{most}")
    return Ask(agent, run, after, limit)


class StateDesk:
    """Answers the state queries of one service (see the module docstring)."""

    def __init__(self, service: Served) -> None:
        self.service = service
        rate = service.limits.state_per_peer_s
        self._rate = Buckets(rate, max(1.0, 2 * rate))
        self._lists = Buckets(LISTS_PER_S, LISTS_PER_S)  # lists of agents, of all peers
        self._rate_lock = threading.Lock()  # (the buckets' own: queries come on many threads)

    def answer(self, query: zenoh.Query) -> None:
        """(A zenoh thread.)  Reply to one query; a failing one is counted, never raised."""
        svc = self.service
        if svc.closing:  # stopping: the log may be closed already; the asker retries
            return
        key = str(query.key_expr)
        try:
            agent, _ = protocol.split_key(key)
            source = query.source_info
            peer = "?" if source is None else str(source.source_id.zid)
            bucket = peer if agent == "*" else f"{peer} {agent}"  # (one agent: as often each)
            with self._rate_lock:
                at = time.monotonic()
                allowed = self._rate.take(bucket, at) and (
                    agent != "*" or self._lists.take("*", at)
                )
            if not allowed:
                svc.rejections.add("state-rate", key, "state queries faster than allowed")
                return
            payload = None if query.payload is None else query.payload.to_bytes()
            reply = self.page(parse_ask(agent, payload), key)
            if reply is not None:
                query.reply(query.key_expr, protocol.encode(reply))
        except Exception as exc:  # a bad query must not take the service down
            # counted by reason, logged once per key (bounded), as any rejected message
            svc.rejections.add("bad-query", key, f"state query failed: {exc}")

    def page(self, ask: Ask, key: str | None = None) -> dict[str, Any] | None:
        """The reply to ``ask`` (None: another service answers for the agent)."""
        entries, cursor = self._all(ask) if ask.agent == "*" else self._one(ask, key)
        svc = self.service
        with svc.committer.connection:
            last_seq = svc.recorder.last_seq()
        if entries is None:
            return None
        return {
            "service": svc.id,
            "stats": svc.stats.as_dict(),
            "rejected": svc.rejections.as_dict(),
            "last_seq": last_seq,
            "agents": [{**a, "owner": svc.id} for a in entries],
            "next": cursor,
        }

    def _all(self, ask: Ask) -> tuple[list[dict[str, Any]], str | None]:
        svc, host = self.service, self.service.host
        with svc.lock:  # the running agents, and those whose run left memory lately
            known = {*host.slots, *(a for _r, a in host.gone.recent)}
        names = sorted(a for a in known if ask.after is None or a > ask.after)
        chosen = names[: ask.limit]
        with svc.lock:
            entries = [e for a in chosen for e in host.summaries(a) if e["running"]]
            lately = [(a, s) for (_r, a), s in host.gone.recent.items() if a in set(chosen)]
        entries += [{**s, "paused": False, "running": False} for a, s in lately if host.answers(a)]
        entries.sort(key=lambda e: str(e["agent"]))
        return entries, chosen[-1] if len(names) > ask.limit else None

    def _one(self, ask: Ask, key: str | None) -> tuple[list[dict[str, Any]] | None, str | None]:
        svc, host, agent = self.service, self.service.host, ask.agent
        key = key or protocol.key(agent, "state")
        with svc.lock:
            claimed = False
            need = host.need_for(agent)
            if need is not None:  # parked here, or (a shard) held by none or another
                states = svc.fetch(need, None, key)
                if states is None:
                    if need.run is None:
                        return None, None  # its owner answers
                else:
                    host.adopt(need, states, time.monotonic())
                    claimed = need.run is None
            mine = host.summaries(agent)
            gone = [run for run, _g in host.gone.runs_of(agent)]
            if claimed:
                if host.running(agent):
                    svc.stats.taken += 1
                else:  # claimed only to answer: let go
                    host.let_go(agent)
                    svc.supply.release([agent], flush=False)
            if gone:
                svc.committer.flush()  # what ended lately is in the log before it is read
        mine.sort(key=lambda e: not e["running"])
        runs: list[str | dict[str, Any]] = [*mine, *gone]
        if ask.run is not None:
            runs = [r for r in runs if (r if isinstance(r, str) else r["run"]) == ask.run]
        if ask.after is not None:
            ids = [r if isinstance(r, str) else r["run"] for r in runs]
            runs = runs[ids.index(ask.after) + 1 :] if ask.after in ids else []
        chosen = runs[: ask.limit]
        with svc.lock:  # those that left memory lately: as they left; the others from the log
            kept = {r: host.gone.recent.get((r, agent)) for r in chosen if isinstance(r, str)}
        folded = {r: f for r, f in kept.items() if f is not None}
        folded |= svc.supply.fold_runs(agent, [r for r, f in kept.items() if f is None], host.fold)
        entries = [
            r if not isinstance(r, str) else {**folded[r], "paused": False, "running": False}
            for r in chosen
            if not isinstance(r, str) or r in folded
        ]
        more = len(runs) > ask.limit
        ids = [r if isinstance(r, str) else r["run"] for r in chosen]
        return entries, ids[-1] if more and ids else None

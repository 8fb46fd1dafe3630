"""What the service fetches from the log for the agent host, and keeps for it there.

The host (services/agent.py) does no I/O; where it needs an agent's state it says so
(``Outcome.needs``) and the service asks this module: a shard's claim and the agent's runs
(services/claims.py), a parked run (services/parking.py), or an agent folded afresh after the
store refused one of its events (services/commit.py).  Parked states go the other way.
"""

from __future__ import annotations

import logging
from typing import Any

from sct_model.fold import AgentState, Fold
from sensorimotor.services.agent import AgentHost
from sensorimotor.services.claims import Claims
from sensorimotor.services.commit import Committer
from sensorimotor.services.outcome import Need
from sensorimotor.services.parking import Parking
from sensorimotor.services.rejections import Rejections
from sensorimotor.store.recorder import Recorder
from sensorimotor.store.replay import replay

log = logging.getLogger("sct.service")

States = dict[tuple[str, str], AgentState]
TAIL = 4096
"""Events at the log's end read after a restart (or a refold) for the latest observations."""


class Supply:
    """The log-side errands of the service, each on the log's connection."""

    def __init__(
        self,
        recorder: Recorder,
        committer: Committer,
        rejections: Rejections,
        claims: Claims | None,
        parking: Parking | None,
    ) -> None:
        self.recorder, self.committer, self.rejections = recorder, committer, rejections
        self.claims, self.parking = claims, parking

    def fetch(self, need: Need, fold: Fold, *, urgent: bool, key: str) -> States | None:
        """What ``need`` asks for: a claim and the agent's runs (a shard), or a parked run;
        None where another service owns the agent (or the parked run could not be fetched:
        it stays parked, counted as ``internal``)."""
        if need.run is None:
            assert self.claims is not None
            states = self.claims.take(need.agent, fold, urgent=urgent)
            running = [run for (run, _a), st in (states or {}).items() if not st.ended]
            if running:
                log.info("agent %s taken: run %s goes on from the log", need.agent, running[-1])
            return states
        assert self.parking is not None
        try:
            with self.committer.connection:
                st = self.parking.fetch(fold, need.run, need.agent)
        except Exception as exc:  # the log is the truth anyway: its next message tries again
            self.rejections.add("internal", key, f"could not bring back: {exc}")
            return None
        return {} if st is None else {(need.run, need.agent): st}

    def release(self, agents: list[str], *, flush: bool = True) -> None:
        """Let go of ``agents``' claims (a shard), once what was logged of them is stored;
        ``flush`` False where a burst is committed by the worker alone (not its thread)."""
        if self.claims is not None and agents:
            if flush and self.committer.holds(agents):  # what was logged of them: stored
                self.committer.flush()
            self.claims.release(agents)

    def cure(self, host: AgentHost, now: float) -> None:
        """Agents with a message the store refused: folded afresh from the log, once
        everything decided after it is refused too (services/commit.py)."""
        self.committer.flush()
        agents, events = self.committer.cure(host.fold, host.running)
        host.unstorable(events)
        for agent in sorted(agents):
            states, tail = self.refold(agent, host.fold)
            host.reload(agent, states, now)
            host.recall(tail)

    def refold(self, agent: str, fold: Fold) -> tuple[States, list[Any]]:
        """Every run of ``agent`` folded afresh from the log, and its latest events."""
        with self.committer.connection:
            result = replay(
                self.recorder,
                histories=fold.histories,
                belief=fold.belief,
                agent=agent,
                progress=False,
                use_snapshots=False,
            )
            since = max(0, self.recorder.last_seq() - TAIL)
            tail = [s.event for s in self.recorder.read(since) if s.event.agent == agent]
        return dict(result.fold.agents), tail

    def fold_runs(self, agent: str, runs: list[str], fold: Fold) -> dict[str, dict[str, Any]]:
        """The summary of each of ``runs`` of ``agent`` (runs that left memory), each folded
        from the log on its own (the log's connection is let go in between)."""
        out = {}
        for run in runs:
            with self.committer.connection:
                result = replay(
                    self.recorder,
                    histories=fold.histories,
                    belief=fold.belief,
                    run=run,
                    agent=agent,
                    progress=False,
                )
            if result.fold.knows(run, agent):
                out[run] = result.fold.summary_of(run, agent)
        return out

    def park(self, fold: Fold, parked: list[AgentState]) -> list[AgentState]:
        """Keep ``parked`` states where parked agents wait (as of the log's last seq); those
        that could not be kept (to stay in memory).  A shard lets go of the others."""
        if not parked:
            return []
        assert self.parking is not None
        with self.committer.connection:
            seq = self.recorder.last_seq()
        kept, failed = [], []
        for st in parked:
            try:
                with self.committer.connection:
                    self.parking.park(fold, st, seq)
                kept.append(st.run.agent)
            except Exception as exc:  # it stays in memory; the log is the truth anyway
                self.rejections.add("park-failed", st.run.agent, str(exc))
                failed.append(st)
        self.release(kept, flush=False)
        return failed

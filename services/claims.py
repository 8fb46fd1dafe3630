"""How a shard takes agents: claims paced on the log's connection, then the agent's runs
loaded from the shared log (the claim itself is services/ownership.py's).  The shard's
appends name the positions of the streams it loaded as of the seq the load read up to
(``FoldWriter.adopt``), and forget them when it lets the agent go."""

from __future__ import annotations

import threading
import time

from sct_model.fold import AgentState, Fold
from sensorimotor.services.commit import StorageFailure
from sensorimotor.services.ownership import Ownership
from sensorimotor.store.discipline import FoldWriter

SPARSE_S = 1.0
"""An agent of another service silent this long is claimed even while a commit is in flight."""
MAX_REFUSED = 100_000
"""Agents of other services remembered at most (then forgotten all at once)."""
ORPHAN_SCAN_S = 60.0
"""Seconds at least between two looks for open runs that nobody owns."""


class Claims:
    """A shard's claims, on the connection the log is appended with (``connection`` is held
    while the log thread commits)."""

    def __init__(
        self, ownership: Ownership, connection: threading.Lock, writer: FoldWriter | None = None
    ) -> None:
        self.ownership = ownership
        self.connection = connection
        self.writer = writer
        self._refused: dict[str, float] = {}
        """Agents another service owns -> when this one last did not take it."""
        self._scan_at = 0.0

    def take(
        self, agent: str, fold: Fold, *, urgent: bool
    ) -> dict[tuple[str, str], AgentState] | None:
        """Claim ``agent`` and load every run of it from the log (for ``fold``'s settings);
        None where another service owns it.  For an agent another service steps right now
        (its messages come thick and fast) the claim is tried only while the connection is
        free, rather than wait for a commit in flight; ``urgent`` (a run announcement, a
        state query) or an agent silent for :data:`SPARSE_S` waits for it."""
        now = time.monotonic()
        refused = self._refused.get(agent)
        wait = urgent or refused is None or now - refused > SPARSE_S
        if not self.connection.acquire(blocking=wait):
            self._refused[agent] = now
            return None
        try:
            if not self.ownership.claim(agent):
                if len(self._refused) >= MAX_REFUSED:
                    self._refused.clear()
                self._refused[agent] = now
                return None
            if self.writer is None:
                states = self.ownership.load(fold, agent)
            else:
                upto = self.writer.recorder.last_seq()
                states = self.ownership.load(fold, agent, upto=upto)
                if states:
                    self.writer.adopt(states, upto)
        except Exception as exc:  # holding a lock on an agent it cannot serve: stop
            raise StorageFailure(f"could not take agent {agent!r} from the log: {exc}") from exc
        finally:
            self.connection.release()
        self._refused.pop(agent, None)
        return states

    def release(self, agents: list[str]) -> None:
        if not agents:
            return
        try:
            with self.connection:
                for agent in agents:
                    self.ownership.release(agent)
                if self.writer is not None:
                    gone = set(agents)
                    self.writer.forget(s for s in self.writer.writes() if s[1] in gone)
        except Exception as exc:
            raise StorageFailure(f"could not let go of agent(s) {agents[:3]}: {exc}") from exc

    def keepalive(self) -> None:
        """Show the database this owner is alive; where its locks may be gone, stop."""
        try:
            with self.connection:
                self.ownership.keepalive()
        except Exception as exc:
            raise StorageFailure(f"lost the ownership of its agents: {exc}") from exc

    def orphans(self, silent_s: float) -> list[tuple[str, str, float]]:
        """Open runs silent ``silent_s`` that nobody owns, looked for now and then."""
        now = time.monotonic()
        if silent_s <= 0 or now < self._scan_at:
            return []
        self._scan_at = now + max(ORPHAN_SCAN_S, silent_s / 10)
        try:
            with self.connection:
                return self.ownership.orphans(silent_s)
        except Exception as exc:
            raise StorageFailure(f"could not look for abandoned runs: {exc}") from exc

"""What the agent host counts, and what the service adds to it (the state reply's stats)."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass
class HostStats:
    """What the host counts (the service adds what its shell counts)."""

    actions: int = 0
    duplicates: int = 0
    rejected: int = 0
    retries: int = 0
    abandoned: int = 0
    parked: int = 0
    returned: int = 0
    taken: int = 0
    """Agents a shard took (new ones, and those whose owner went away)."""


@dataclass
class ServiceStats(HostStats):
    """The host's counts and the shell's: messages received, events logged, snapshots."""

    received: int = 0
    logged: int = 0
    snapshots: int = 0
    foreign: int = 0
    """Messages of agents another service owns (not answered)."""
    started: float = field(default_factory=time.time)

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["uptime_s"] = time.time() - out.pop("started")
        return out

"""What the agent host counts, and what the service adds to it (the state reply's stats)."""

from __future__ import annotations

import logging
import os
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


def resident_bytes() -> int:
    """The process's resident memory now (Linux: /proc/self/statm; elsewhere its peak)."""
    try:
        with open("/proc/self/statm", "rb") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        import resource

        return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def memory_full(budget: int, was_full: bool) -> bool:
    """Whether the process holds more than ``budget`` bytes (0: no budget), logging when
    that changes (once each way)."""
    if budget <= 0:
        return False
    held = resident_bytes()
    full = held > budget
    if full and not was_full:
        logging.getLogger("sct.service").warning(
            "memory budget reached: %d MiB held, %d MiB allowed (--max-memory); new runs are "
            "refused until runs end or agents leave memory",
            *(held >> 20, budget >> 20),
        )
    elif was_full and not full:
        logging.getLogger("sct.service").info(
            "memory below the budget again (%d MiB held): new runs are taken", held >> 20
        )
    return full

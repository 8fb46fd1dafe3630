"""Rejected messages, counted by reason: what the service dropped and why, in bounded memory.

A reason is a short fixed name (``too-large``, ``too-deep``, ``bad-shape``, ``limit``, ``bad-text``,
``bad-event``, ``wrong-key``, ``no-run``, ``too-many-agents``, ``unstorable``, ``park-failed``,
``internal``, ``bad-query``),
never the key or anything else the sender chooses, so a flood of distinct keys costs no memory
here.  Each reason is logged once per key it comes on (for the first :data:`MAX_LOGGED` pairs
of reason and key; after that once per reason), later ones are only counted; each keeps its
count, the key and the message of the latest rejection (cut to :data:`MAX_WHY` characters)
for the state reply.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Any

MAX_WHY = 300
"""Characters of a rejection's message kept and shown."""
MAX_LOGGED = 256
"""Pairs of reason and key logged once each; past them a reason is logged once."""
MAX_REASONS = 64
"""Distinct reasons kept (reasons come from the code, so this is never reached in practice)."""


@dataclass
class Rejection:
    count: int
    key: str
    why: str


class Rejections:
    """Counts of rejected messages by reason (see the module docstring)."""

    def __init__(self, log: logging.Logger) -> None:
        self._log = log
        self._lock = threading.Lock()
        self._by_reason: dict[str, Rejection] = {}
        self._logged: set[tuple[str, str]] = set()
        self.total = 0

    def add(self, reason: str, key: str, why: str, *, traceback: bool = False) -> None:
        """Count one rejection; the first of each reason and key is logged (with its traceback where
        asked: a failure of the service's own code rather than of the message)."""
        key, why = key[:MAX_WHY], why[:MAX_WHY]
        with self._lock:
            self.total += 1
            seen = self._by_reason.get(reason)
            if seen is None and len(self._by_reason) >= MAX_REASONS:
                reason, seen = "other", self._by_reason.get("other")
            pair = (reason, key)
            first = seen is None or (pair not in self._logged and len(self._logged) < MAX_LOGGED)
            if first and len(self._logged) < MAX_LOGGED:
                self._logged.add(pair)
            if seen is not None:
                seen.count += 1
                seen.key, seen.why = key, why
            else:
                self._by_reason[reason] = Rejection(1, key, why)
            if not first:
                return
        self._log.warning(
            "dropped a message on %s (%s): %s (further ones like it are only counted, see the "
            "state reply)",
            key,
            reason,
            why,
            exc_info=traceback,
        )

    def count(self, reason: str) -> int:
        with self._lock:
            seen = self._by_reason.get(reason)
            return 0 if seen is None else seen.count

    def as_dict(self) -> dict[str, Any]:
        """{reason: {count, key, why}} of the latest rejection of each reason."""
        with self._lock:
            return {
                reason: {"count": r.count, "key": r.key, "why": r.why}
                for reason, r in sorted(self._by_reason.items())
            }

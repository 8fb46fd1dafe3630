"""Randomness for decisions: one generator state per decision, derived from the run's seed.

A decision's generator depends only on (seed, episode, t), so any recorded action can be
recomputed on its own from the state before it (by the live service, by a replay that starts
at a snapshot, by a determinism check) without replaying every earlier draw.

It is a counter-based Philox generator: the key is the run's seed, the counter starts at
(t, episode).  Setting that state is cheap (a few µs), so one generator per agent is reused.
"""

from __future__ import annotations

from typing import Any

import numpy as np

_MASK64 = (1 << 64) - 1


class DecisionRNG:
    """Hands out the generator of decision (episode, t) of a run with ``seed``."""

    def __init__(self, seed: int) -> None:
        if seed < 0:
            raise ValueError(f"seed {seed}; allowed: an integer >= 0")
        seed %= 1 << 128
        self._key = np.array([seed & _MASK64, seed >> 64], dtype=np.uint64)
        self._bits = np.random.Philox(key=self._key)
        self._generator = np.random.Generator(self._bits)
        self._counter = np.zeros(4, dtype=np.uint64)
        self._state: Any = {
            "bit_generator": "Philox",
            "state": {"counter": self._counter, "key": self._key},
            "buffer": np.zeros(4, dtype=np.uint64),
            "buffer_pos": 4,
            "has_uint32": 0,
            "uinteger": 0,
        }
        """The state set for each decision: the generator copies it in; only the counter's
        first two words change (no arrays or dicts made per decision)."""

    def at(self, episode: int, t: int) -> np.random.Generator:
        """The generator for decision a(t) of episode ``episode`` (counted from 1)."""
        counter = self._counter
        counter[0] = t & _MASK64
        counter[1] = episode & _MASK64
        self._bits.state = self._state
        return self._generator

"""Context encoding: c^h(t) = s(t), ..., s(t-h), a(t-1), ..., a(t-h) as one integer (II-A).

Every SMC (c^h(t), a(t), s(t+1)) of every history length h maps to one non-negative int64
key, a mixed-radix number, so that counts of all history lengths share one sorted key space:

    ctx   = sum_i s(t-i) * S**i            for i = 0..h        (S = n_sensors)
          + S**(h+1) * sum_j a(t-j) * A**(j-1)   for j = 1..h  (A = n_actions)
    pair  = offset_h + ctx * A + a(t)                   the (context, action) key
    smc   = pair * S + s(t+1)                           the (context, action, s(t+1)) key

``offset_h`` separates the history lengths; it is a multiple of A, so that ``smc // S`` is the
pair key and ``pair // A`` a context key.  Keys are computed one at a time (``encode_*``) for
the incremental step and for whole sequences at once with numpy (``smc_keys``) for the batch
fold; both give the same integers (tested).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

INT64_MAX = 2**63 - 1

IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class KeySpace:
    """The mixed-radix layout of SMC keys for a set of history lengths."""

    n_actions: int
    n_sensors: int
    histories: tuple[int, ...]
    offsets: tuple[int, ...]
    """``offsets[i]`` is the first pair key of ``histories[i]``."""
    n_contexts: tuple[int, ...]
    """Number of possible contexts per history length: S**(h+1) * A**h."""

    @classmethod
    def create(cls, n_actions: int, n_sensors: int, histories: Sequence[int]) -> KeySpace:
        offsets: list[int] = []
        sizes: list[int] = []
        total = 0
        for h in histories:
            n_ctx = n_sensors ** (h + 1) * n_actions**h
            offsets.append(total)
            sizes.append(n_ctx)
            total += n_ctx * n_actions
        if total * n_sensors > INT64_MAX:
            raise ValueError(
                f"history lengths {tuple(histories)} with {n_actions} actions and {n_sensors} "
                f"sensor values need {total * n_sensors:.3g} keys, more than int64 holds "
                f"({INT64_MAX:.3g}); use shorter history lengths"
            )
        return cls(n_actions, n_sensors, tuple(histories), tuple(offsets), tuple(sizes))

    def context(self, h: int, sensors: Sequence[int], actions: Sequence[int], t: int) -> int:
        """The code of c^h(t) from an episode's s(0..) and a(0..); needs t >= h."""
        S, A = self.n_sensors, self.n_actions
        code = 0
        for i in range(h, -1, -1):  # s(t-h) ... s(t): s(t) lands in the lowest digit
            code = code * S + sensors[t - i]
        acode = 0
        for j in range(h, 0, -1):  # a(t-h) ... a(t-1): a(t-1) lands in the lowest digit
            acode = acode * A + actions[t - j]
        return int(code + S ** (h + 1) * acode)

    def pair_base(self, index: int, ctx: int) -> int:
        """The pair key of (context, action 0) for ``histories[index]``."""
        return self.offsets[index] + ctx * self.n_actions

    def smc_keys(
        self, index: int, sensors: npt.NDArray[np.int64], actions: npt.NDArray[np.int64]
    ) -> IntArray:
        """SMC keys of every step of an episode that has a context of ``histories[index]``.

        ``sensors`` is s(0..T), ``actions`` a(0..T-1); returns the keys of steps t = h..T-1,
        in order (step t is (c^h(t), a(t), s(t+1))).
        """
        h = self.histories[index]
        S, A = self.n_sensors, self.n_actions
        T = len(actions)
        if h >= T:
            return np.empty(0, dtype=np.int64)
        n = T - h
        code = np.zeros(n, dtype=np.int64)
        for i in range(h, -1, -1):  # s(t-i) for t = h..T-1
            code *= S
            code += sensors[h - i : h - i + n]
        acode = np.zeros(n, dtype=np.int64)
        for j in range(h, 0, -1):  # a(t-j) for t = h..T-1
            acode *= A
            acode += actions[h - j : h - j + n]
        code += acode * (S ** (h + 1))
        # In place: no temporaries, and the key stays typed int64 (numpy 2.4's stubs type the sum
        # of two int64 arrays as signedinteger[Any], which strict mypy then reports as Any).
        code *= A
        code += actions[h:T]
        code += self.offsets[index]
        code *= S
        code += sensors[h + 1 : T + 1]
        return code

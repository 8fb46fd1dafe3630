"""Context encoding: c^h(t) = s(t), ..., s(t-h), a(t-1), ..., a(t-h) as one integer (II-A).

Every SMC (c^h(t), a(t), s(t+1)) of every history length h maps to one non-negative int64
key, a mixed-radix number, so that counts of all history lengths share one sorted key space:

    ctx   = sum_i s(t-i) * S**i            for i = 0..h        (S = n_sensors)
          + S**(h+1) * sum_j a(t-j) * A**(j-1)   for j = 1..h  (A = n_actions)
    pair  = offset_h + ctx * A + a(t)                   the (context, action) key
    smc   = pair * S + s(t+1)                           the (context, action, s(t+1)) key

``offset_h`` separates the history lengths; it is a multiple of A, so that ``smc // S`` is the
pair key and ``pair // A`` a context key.  Where the codes of long history lengths do not fit
in int64 keys, those lengths key their contexts by a checked hash instead of the code
(:mod:`sct_model.hashed`, :class:`KeySpace`).  Keys are computed one at a time (``encode_*``) for
the incremental step and for whole sequences at once with numpy (``smc_keys``) for the batch
fold; both give the same integers (tested).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sct_model.hashed import HashedContexts

INT64_MAX = 2**63 - 1

IntArray = npt.NDArray[np.int64]


class KeyWidthError(ValueError):
    """History lengths whose SMC keys do not fit int64, even with hashed context ids."""


HASHED_MIN_SLOTS = 1 << 40
"""The fewest context ids a hashed history length may have (:mod:`sct_model.hashed`)."""


@dataclass(frozen=True, slots=True)
class KeySpace:
    """The mixed-radix layout of SMC keys for a set of history lengths.

    Where the codes of every history length fit in int64 keys together, each has its own
    range (as above).  Where they do not, the shorter lengths keep their codes, in at most
    half of the range, and each longer one gets an equal share of the other half as context
    ids (``hashed``, :mod:`sct_model.hashed`); its keys are built from the id as from a code.
    """

    n_actions: int
    n_sensors: int
    histories: tuple[int, ...]
    offsets: tuple[int, ...]
    """``offsets[i]`` is the first pair key of ``histories[i]``."""
    n_contexts: tuple[int, ...]
    """Number of possible contexts per history length: S**(h+1) * A**h."""
    slots: tuple[int, ...] = ()
    """Number of context codes or ids per history length (``n_contexts`` where not hashed)."""
    hashed: tuple[bool, ...] = ()
    """Per history length: contexts keyed by an id (True) or by their code."""

    @classmethod
    def create(cls, n_actions: int, n_sensors: int, histories: Sequence[int]) -> KeySpace:
        hs = tuple(histories)
        try:
            return cls._layout(n_actions, n_sensors, hs)
        except ValueError as exc:
            fits = [h for h in range(max(hs), 0, -1) if cls._fits(n_actions, n_sensors, hs, h)]
            longest = f"the longest that fits is {fits[0]}" if fits else "none fits"
            raise KeyWidthError(f"{exc}; {longest}") from None

    @classmethod
    def _fits(cls, n_actions: int, n_sensors: int, hs: tuple[int, ...], h: int) -> bool:
        try:
            cls._layout(n_actions, n_sensors, (*(x for x in hs if x < h), h))
        except ValueError:
            return False
        return True

    @classmethod
    def _layout(cls, n_actions: int, n_sensors: int, hs: tuple[int, ...]) -> KeySpace:
        A, S = n_actions, n_sensors
        sizes = [S ** (h + 1) * A**h for h in hs]
        if sum(sizes) * A * S <= INT64_MAX:  # every code fits: all exact
            offsets = [sum(sizes[:i]) * A for i in range(len(hs))]
            return cls(A, S, hs, tuple(offsets), tuple(sizes), tuple(sizes), (False,) * len(hs))
        order = sorted(range(len(hs)), key=lambda i: hs[i])
        exact: list[int] = []
        total = 0
        for i in order:
            if (total + sizes[i]) * A * S > INT64_MAX // 2:
                break
            exact.append(i)
            total += sizes[i]
        hashed = [i for i in order if i not in exact]
        share = (INT64_MAX - total * A * S) // (len(hashed) * A * S)
        if share < HASHED_MIN_SLOTS:
            raise ValueError(
                f"history lengths {hs}: with {A} actions and {S} sensor values, "
                f"{len(hashed)} of them would get {share:.3g} context ids each in int64 keys, "
                f"fewer than {HASHED_MIN_SLOTS:.3g}; use shorter or fewer history lengths"
            )
        slots = list(sizes)
        offsets = [0] * len(hs)
        at = 0
        for i in order:  # the exact lengths first, then the hashed ones
            if i in hashed:
                continue
            offsets[i] = at
            at += sizes[i] * A
        for i in hashed:
            offsets[i] = at
            slots[i] = share
            at += share * A
        flags = tuple(i in hashed for i in range(len(hs)))
        return cls(A, S, hs, tuple(offsets), tuple(sizes), tuple(slots), flags)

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
        self,
        index: int,
        sensors: npt.NDArray[np.int64],
        actions: npt.NDArray[np.int64],
        contexts: HashedContexts | None = None,
    ) -> IntArray:
        """SMC keys of every step of an episode that has a context of ``histories[index]``.

        ``sensors`` is s(0..T), ``actions`` a(0..T-1); returns the keys of steps t = h..T-1,
        in order (step t is (c^h(t), a(t), s(t+1))).  A hashed history length needs its
        ``contexts``, which give the ids (and take the contexts met for the first time).
        """
        h = self.histories[index]
        S, A = self.n_sensors, self.n_actions
        T = len(actions)
        if h >= T:
            return np.empty(0, dtype=np.int64)
        n = T - h
        if self.hashed[index]:
            if contexts is None:
                raise ValueError(f"history length {h} is hashed: smc_keys needs its contexts")
            ids = contexts.assign_many(contexts.step_words(sensors, actions, h, n))
            pair = ids * A + actions[h:T] + self.offsets[index]
            keys: IntArray = pair * S + sensors[h + 1 : T + 1]
            return keys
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

"""Sparse count histograms: N, N_reward and N_penalty for integer keys (II-A, II-B).

Counts are kept only for keys actually met, in three levels, like a small LSM tree:

* the *main* sorted numpy arrays (a key of 8 bytes and three 8-byte counts per entry);
* a *recent* pair of sorted arrays, at most an eighth of main, that takes merged batches so that
  many small batches do not each copy the whole main arrays;
* a dict of the latest increments of the incremental step (the *delta*), merged into the
  arrays once it grows past a fraction of them.

Lookups add all three.  Because counts are sums, the order in which increments arrive does
not matter: the incremental step and the batch fold give identical arrays.
"""

from __future__ import annotations

import sys

import numpy as np
import numpy.typing as npt

IntArray = npt.NDArray[np.int64]

MIN_DELTA = 1 << 15
"""The delta is merged into the arrays when it holds more than max(MIN_DELTA, len/8) keys,
and the recent arrays into main when they would pass max(MIN_DELTA, len(main)/8)."""
FEW_PAIRS = 256
"""Up to this many pair keys, :meth:`SMCCounts.pair_n_many` sums each pair's SMC keys in the
sorted levels instead of building the pair arrays of the whole table."""


def _empty() -> tuple[IntArray, IntArray]:
    return np.empty(0, dtype=np.int64), np.empty((0, 3), dtype=np.int64)


def _merged(
    keys: IntArray, vals: IntArray, new_keys: IntArray, new_vals: IntArray
) -> tuple[IntArray, IntArray]:
    """Sorted unique ``keys`` with ``new_keys`` (sorted, unique) added: summed where shared."""
    if len(keys) == 0:
        return new_keys.copy(), new_vals.copy()
    pos = keys.searchsorted(new_keys)
    inside = pos < len(keys)
    found = np.zeros(len(new_keys), dtype=bool)
    found[inside] = keys[pos[inside]] == new_keys[inside]
    vals = vals.copy()
    vals[pos[found]] += new_vals[found]
    fresh = ~found
    if fresh.any():
        keys = np.insert(keys, pos[fresh], new_keys[fresh])
        vals = _rows_inserted(vals, pos[fresh], new_vals[fresh])
    return keys, vals


def _rows_inserted(vals: IntArray, at: IntArray, rows: IntArray) -> IntArray:
    """``np.insert(vals, at, rows, axis=0)``, faster: each row of counts moved as one item
    (a 1-d insert of fixed-size records is several times quicker than an axis-0 insert)."""
    row = np.dtype((np.void, vals.shape[1] * vals.itemsize))
    flat = np.ascontiguousarray(vals).view(row).reshape(-1)
    new = np.ascontiguousarray(rows, dtype=vals.dtype).view(row).reshape(-1)
    out: IntArray = np.insert(flat, at, new).view(vals.dtype).reshape(-1, vals.shape[1])
    return out


def _lookup(keys: IntArray, vals: IntArray, query: IntArray, out: IntArray) -> None:
    """Add the counts of ``query`` keys found in (keys, vals) to ``out``."""
    if len(keys) == 0:
        return
    idx = keys.searchsorted(query)
    idx[idx == len(keys)] = 0
    hit = keys[idx] == query
    out[hit] += vals[idx[hit]]


class SparseCounts:
    """Counts (n, reward, penalty) per int64 key: sorted arrays plus a dict of increments."""

    __slots__ = ("_delta", "_limit", "_rk", "_rv", "keys", "vals")

    def __init__(self) -> None:
        self.keys, self.vals = _empty()
        self._rk, self._rv = _empty()
        self._delta: dict[int, list[int]] = {}
        self._limit = MIN_DELTA

    # -- incremental path -------------------------------------------------------------
    def add(self, key: int, n: int, r: int, p: int) -> None:
        """Add ``n`` observations, ``r`` rewards and ``p`` penalties to ``key``."""
        d = self._delta.get(key)
        if d is None:
            self._delta[key] = [n, r, p]
            if len(self._delta) > self._limit:
                self.flush()
        else:
            d[0] += n
            d[1] += r
            d[2] += p

    def get(self, key: int) -> tuple[int, int, int]:
        """(n, reward, penalty) of one key; zeros if never met."""
        n = r = p = 0
        for keys, vals in ((self.keys, self.vals), (self._rk, self._rv)):
            if len(keys):
                i = int(keys.searchsorted(key))
                if i < len(keys) and int(keys[i]) == key:
                    vn, vr, vp = vals[i].tolist()
                    n, r, p = n + vn, r + vr, p + vp
        d = self._delta.get(key)
        if d is not None:
            n += d[0]
            r += d[1]
            p += d[2]
        return n, r, p

    def get_many(self, query: IntArray) -> IntArray:
        """Counts of many keys as an array of shape (len(query), 3)."""
        out = np.zeros((len(query), 3), dtype=np.int64)
        _lookup(self.keys, self.vals, query, out)
        _lookup(self._rk, self._rv, query, out)
        delta = self._delta
        if delta:
            for i, key in enumerate(query.tolist()):
                d = delta.get(key)
                if d is not None:
                    out[i] += d
        return out

    # -- batch path -------------------------------------------------------------------
    def flush(self) -> None:
        """Merge the delta into the sorted arrays."""
        if not self._delta:
            return
        keys = np.fromiter(self._delta.keys(), dtype=np.int64, count=len(self._delta))
        vals = np.array(list(self._delta.values()), dtype=np.int64).reshape(-1, 3)
        self._delta = {}
        order = np.argsort(keys)
        self.merge(keys[order], vals[order])

    def merge(self, keys: IntArray, vals: IntArray) -> None:
        """Add counts for sorted, unique ``keys`` (``vals`` of shape (len(keys), 3))."""
        if len(keys) == 0:
            return
        if len(self.keys) == 0:
            self.keys, self.vals = keys.copy(), vals.copy()
        elif len(self._rk) + len(keys) <= max(MIN_DELTA, len(self.keys) // 8):
            self._rk, self._rv = _merged(self._rk, self._rv, keys, vals)
        else:
            rk, rv = _merged(self._rk, self._rv, keys, vals)
            self.keys, self.vals = _merged(self.keys, self.vals, rk, rv)
            self._rk, self._rv = _empty()
        self._limit = max(MIN_DELTA, len(self.keys) // 8)

    def consolidate(self) -> None:
        """Everything into the main arrays (the delta, then the recent arrays)."""
        self.flush()
        if len(self._rk):
            self.keys, self.vals = _merged(self.keys, self.vals, self._rk, self._rv)
            self._rk, self._rv = _empty()
            self._limit = max(MIN_DELTA, len(self.keys) // 8)

    # -- whole-table views --------------------------------------------------------------
    def arrays(self) -> tuple[IntArray, IntArray]:
        """All keys (sorted) and their counts."""
        self.consolidate()
        return self.keys, self.vals

    def keys_in(self, lo: int, hi: int) -> IntArray:
        """The distinct keys k with lo <= k < hi, sorted, without merging the levels (a
        state query must not copy the main arrays)."""
        parts = []
        for keys in (self.keys, self._rk):
            a, b = keys.searchsorted([lo, hi])
            parts.append(keys[a:b])
        if self._delta:
            delta = np.fromiter(self._delta.keys(), dtype=np.int64, count=len(self._delta))
            parts.append(delta[(delta >= lo) & (delta < hi)])
        if not len(parts[1]) and len(parts) == 2:
            return parts[0]
        return np.unique(np.concatenate(parts))

    def range_n(self, lo: IntArray, hi: IntArray) -> IntArray:
        """Per range, the sum of n over the keys k with lo <= k < hi, in the sorted levels
        (the delta, if any, is not looked at: the caller flushes it or has none)."""
        out = np.zeros(len(lo), dtype=np.int64)
        for keys, vals in ((self.keys, self.vals), (self._rk, self._rv)):
            if not len(keys):
                continue
            a = keys.searchsorted(lo)
            b = keys.searchsorted(hi)
            for i, (x, y) in enumerate(zip(a.tolist(), b.tolist(), strict=True)):
                if y > x:
                    out[i] += int(vals[x:y, 0].sum())
        return out

    def sorted_in(self, lo: int, hi: int) -> tuple[IntArray, IntArray]:
        """The keys k with lo <= k < hi of the main and of the recent arrays (each sorted and
        distinct; a key may be in both), as views; the delta is not looked at."""
        a, b = self.keys.searchsorted([lo, hi])
        c, d = self._rk.searchsorted([lo, hi])
        return self.keys[a:b], self._rk[c:d]

    def count_range(self, lo: int, hi: int) -> int:
        """Number of distinct keys k with lo <= k < hi."""
        if self._delta:
            return len(self.keys_in(lo, hi))
        return union_size(*self.sorted_in(lo, hi))

    def nbytes(self) -> int:
        """Bytes held by the arrays (after consolidating, the other levels are empty)."""
        keys, vals = self.arrays()
        return int(keys.nbytes + vals.nbytes)

    def __len__(self) -> int:
        return len(self.arrays()[0])

    def state(self) -> tuple[IntArray, IntArray]:
        """Arrays for a snapshot (copies)."""
        keys, vals = self.arrays()
        return keys.copy(), vals.copy()

    @classmethod
    def from_state(cls, keys: IntArray, vals: IntArray) -> SparseCounts:
        out = cls()
        out.keys = np.ascontiguousarray(keys, dtype=np.int64)
        out.vals = np.ascontiguousarray(vals, dtype=np.int64).reshape(-1, 3)
        out._limit = max(MIN_DELTA, len(out.keys) // 8)
        return out


def distinct(sorted_keys: IntArray) -> IntArray:
    """The distinct values of a sorted array."""
    if len(sorted_keys) < 2:
        return sorted_keys
    return sorted_keys[np.concatenate(([True], sorted_keys[1:] != sorted_keys[:-1]))]


def union_size(a: IntArray, b: IntArray) -> int:
    """Number of distinct values in two sorted arrays of distinct values, together (without
    merging them)."""
    if not len(a) or not len(b):
        return len(a) + len(b)
    pos = np.minimum(a.searchsorted(b), len(a) - 1)
    return len(a) + len(b) - int(np.count_nonzero(a[pos] == b))


def fold_keys(
    keys: IntArray, rewards: IntArray | None, penalties: IntArray | None
) -> tuple[IntArray, IntArray]:
    """Histogram of a key sequence: sorted unique keys and their (n, reward, penalty) sums.

    ``rewards``/``penalties`` are small non-negative counts per position (mostly 0)."""
    flagged = _flagged_fold(keys, rewards, penalties)
    if flagged is not None:
        return flagged
    uk, n = _unique_counts(keys)
    vals = np.zeros((len(uk), 3), dtype=np.int64)
    vals[:, 0] = n
    for col, extra in ((1, rewards), (2, penalties)):
        if extra is None:
            continue
        hit = extra > 0
        if hit.any():  # few steps are rewarded: count those keys on their own
            rk, rn = _unique_counts(np.repeat(keys[hit], extra[hit]))
            vals[uk.searchsorted(rk), col] = rn
    return uk, vals


def _flagged_fold(
    keys: IntArray, rewards: IntArray | None, penalties: IntArray | None
) -> tuple[IntArray, IntArray] | None:
    """:func:`fold_keys` with one sort where many steps have feedback of at most one reward
    and one penalty each (a step as the model counts it): each key carries its two flags in
    two low bits, so a single sort orders keys and flags at once.  None where that does not
    apply (no feedback to count, counts above 1, keys too large to shift)."""
    if rewards is None or penalties is None or len(keys) == 0:
        return None
    lo, hi = int(np.min(keys)), int(np.max(keys))
    if lo < 0 or hi >= 1 << 61:
        return None
    flags = rewards * 2 + penalties
    if int(np.min(flags)) < 0 or int(np.max(rewards)) > 1 or int(np.max(penalties)) > 1:
        return None
    if np.count_nonzero(flags) * 4 < len(keys):
        return None  # few steps have feedback: counting those apart is cheaper
    sk = np.sort(keys * 4 + flags)
    starts = np.flatnonzero(np.concatenate(([True], sk[1:] != sk[:-1])))
    counts = np.diff(np.append(starts, len(sk)))
    tagged = sk[starts]
    key = tagged >> 2
    first = np.flatnonzero(np.concatenate(([True], key[1:] != key[:-1])))
    vals = np.zeros((len(first), 3), dtype=np.int64)
    vals[:, 0] = np.add.reduceat(counts, first)
    vals[:, 1] = np.add.reduceat(counts * ((tagged >> 1) & 1), first)
    vals[:, 2] = np.add.reduceat(counts * (tagged & 1), first)
    return key[first], vals


def _unique_counts(keys: IntArray) -> tuple[IntArray, IntArray]:
    sk = np.sort(keys)
    if len(sk) == 0:
        return sk, np.empty(0, dtype=np.int64)
    starts = np.flatnonzero(np.concatenate(([True], sk[1:] != sk[:-1])))
    return sk[starts], np.diff(np.append(starts, len(sk)))


def pair_histogram(
    smc_keys: IntArray, smc_vals: IntArray, n_sensors: int
) -> tuple[IntArray, IntArray]:
    """Counts per (context, action) pair from sorted SMC keys: sums over s(t+1)."""
    if len(smc_keys) == 0:
        return smc_keys.copy(), smc_vals.copy()
    pk = smc_keys // n_sensors
    starts = np.flatnonzero(np.concatenate(([True], pk[1:] != pk[:-1])))
    return pk[starts], np.add.reduceat(smc_vals, starts, axis=0)


class SMCCounts:
    """The histograms of one SMC set: N, N_reward, N_penalty per SMC key, and per context the
    pair counts N(a, c), summed over s(t+1), as one row of every action.

    The rows are the hot path of action selection, which asks for N(a, c^h(t)) of every
    action and every h at each step: a dict from a context's base pair key (the pair key of
    action 0) to a list of counts answers that without searching the sorted arrays, however
    many counts there are.  The rows of reward and penalty counts are kept apart and only for
    contexts that have any (most have none).  The rows are derived from the SMC counts: built
    when first needed (a replay that only folds never pays for them), kept up to date by
    :meth:`observe` and :meth:`merge_sequence` from then on.
    """

    __slots__ = ("_feedback", "_pairs", "_rows", "_zeros", "n_actions", "n_sensors", "smc")

    def __init__(self, n_actions: int, n_sensors: int) -> None:
        self.n_actions = n_actions
        self.n_sensors = n_sensors
        self.smc = SparseCounts()
        self._rows: dict[int, list[int]] | None = None
        """Base pair key -> N(a, c) for a = 0..A-1; None until needed (or to be rebuilt)."""
        self._feedback: dict[int, list[int]] = {}
        """Base pair key -> rewards of a = 0..A-1, then penalties; only where any."""
        self._zeros = (0,) * n_actions
        self._pairs: tuple[IntArray, IntArray] | None = None
        """The pair arrays while no count changed since they were made."""

    # -- the incremental path -----------------------------------------------------------
    def observe(self, bases: list[int], a: int, s_next: int, r: int, p: int) -> None:
        """One step: action ``a`` in the contexts of base pair keys ``bases`` (one per history
        length) gave ``s_next``, with a reward (``r`` = 1), a penalty (``p`` = 1) or neither."""
        rows = self._rows
        if rows is None:  # before the delta changes: the rows are built from the counts
            rows = self._build_rows()
        self._pairs = None
        delta = self.smc._delta
        S = self.n_sensors
        for base in bases:
            key = (base + a) * S + s_next
            d = delta.get(key)
            if d is None:
                delta[key] = [1, r, p]
            else:
                d[0] += 1
                if r:
                    d[1] += 1
                if p:
                    d[2] += 1
            row = rows.get(base)
            if row is None:
                rows[base] = row = [0] * self.n_actions
            row[a] += 1
            if r or p:
                self._feedback_row(base)[a if r else self.n_actions + a] += 1
        if len(delta) > self.smc._limit:
            self.smc.flush()

    def add_feedback(self, key: int, base: int, a: int, r: int, p: int) -> None:
        """A reward or penalty that arrives after its step was observed (no observation)."""
        if self._rows is None:
            self._build_rows()
        self._pairs = None
        self.smc.add(key, 0, r, p)
        fb = self._feedback_row(base)
        fb[a] += r
        fb[self.n_actions + a] += p

    def _feedback_row(self, base: int) -> list[int]:
        fb = self._feedback.get(base)
        if fb is None:
            self._feedback[base] = fb = [0] * (2 * self.n_actions)
        return fb

    def rows(self) -> tuple[dict[int, list[int]], dict[int, list[int]], tuple[int, ...]]:
        """The pair-count rows, the feedback rows (rewards of every action, then penalties) and
        a row of zeros for a context without feedback."""
        rows = self._rows
        if rows is None:
            rows = self._build_rows()
        return rows, self._feedback, self._zeros

    def pair(self, key: int) -> tuple[int, int, int]:
        """(N, rewards, penalties) of one pair key (context, action)."""
        rows, feedback, _ = self.rows()
        a = key % self.n_actions
        base = key - a
        row = rows.get(base)
        if row is None:
            return 0, 0, 0
        fb = feedback.get(base)
        if fb is None:
            return row[a], 0, 0
        return row[a], fb[a], fb[self.n_actions + a]

    # -- the batch path -------------------------------------------------------------------
    def merge_sequence(
        self, keys: IntArray, rewards: IntArray | None = None, penalties: IntArray | None = None
    ) -> tuple[IntArray, IntArray]:
        """Add one observation per key of ``keys`` (with per-step reward/penalty counts); the
        histogram added (:func:`fold_keys`), which another table may take as it is."""
        uk, vals = fold_keys(keys, rewards, penalties)
        self.merge_histogram(uk, vals)
        return uk, vals

    def merge_histogram(self, uk: IntArray, vals: IntArray) -> None:
        """Add the counts of sorted, unique SMC keys (``vals``: n, rewards, penalties), which
        are not changed (a table merging them keeps copies)."""
        self.smc.merge(uk, vals)
        self._pairs = None
        rows = self._rows
        if rows is None or not len(uk):
            return
        if len(uk) > len(rows) // 2:  # (len(uk) bounds the contexts): rebuild when needed
            self._rows = None
            self._feedback = {}
            return
        pk, pv = pair_histogram(uk, vals, self.n_sensors)
        bases, n_rows, fb_bases, fb_rows = self._grouped(pk, pv)
        _add_rows(rows, bases, n_rows)
        _add_rows(self._feedback, fb_bases, fb_rows)

    def _grouped(self, pk: IntArray, pv: IntArray) -> tuple[IntArray, IntArray, IntArray, IntArray]:
        """Sorted pair keys and their counts as rows per base: n rows, then feedback rows."""
        A = self.n_actions
        acts = pk % A
        bases = pk - acts
        ub, inv = _groups(bases)
        n_rows = np.zeros((len(ub), A), dtype=np.int64)
        n_rows[inv, acts] = pv[:, 0]
        has = (pv[:, 1] > 0) | (pv[:, 2] > 0)
        fb_bases, fb_inv = _groups(bases[has])
        fb_rows = np.zeros((len(fb_bases), 2 * A), dtype=np.int64)
        fb_rows[fb_inv, acts[has]] = pv[has, 1]
        fb_rows[fb_inv, A + acts[has]] = pv[has, 2]
        return ub, n_rows, fb_bases, fb_rows

    def _build_rows(self) -> dict[int, list[int]]:
        keys, vals = self.smc.arrays()
        pk, pv = pair_histogram(keys, vals, self.n_sensors)
        bases, n_rows, fb_bases, fb_rows = self._grouped(pk, pv)
        rows = dict(zip(bases.tolist(), n_rows.tolist(), strict=True))
        self._feedback = dict(zip(fb_bases.tolist(), fb_rows.tolist(), strict=True))
        self._rows = rows
        return rows

    # -- whole-table views ----------------------------------------------------------------
    def pair_arrays(self) -> tuple[IntArray, IntArray]:
        """All pair keys met (sorted) and their (N, rewards, penalties)."""
        if self._pairs is None:
            keys, vals = self.smc.arrays()
            self._pairs = pair_histogram(keys, vals, self.n_sensors)
        return self._pairs

    def pair_n_many(self, pairs: IntArray) -> IntArray:
        """N(a, c) of many pair keys."""
        if self._pairs is None and len(pairs) <= FEW_PAIRS and not self.smc._delta:
            # a few pairs (the steps of a window belief): the SMC keys of a pair are one run
            # of every sorted level, summed there, without merging the levels or building
            # the pair arrays of every context
            return self.smc.range_n(pairs * self.n_sensors, (pairs + 1) * self.n_sensors)
        pk, pv = self.pair_arrays()
        out = np.zeros(len(pairs), dtype=np.int64)
        if len(pk):
            idx = pk.searchsorted(pairs)
            idx[idx == len(pk)] = 0
            hit = pk[idx] == pairs
            out[hit] = pv[idx[hit], 0]
        return out

    def n_contexts(self, lo: int, hi: int) -> int:
        """Number of contexts with a base pair key in [lo, hi) that have a count."""
        if self._rows is None:  # not worth building the rows for
            S, A = self.n_sensors, self.n_actions
            if self.smc._delta:
                return len(np.unique(self.smc.keys_in(lo * S, hi * S) // (S * A)))
            main, recent = self.smc.sorted_in(lo * S, hi * S)
            return union_size(distinct(main // (S * A)), distinct(recent // (S * A)))
        return sum(1 for base in self._rows if lo <= base < hi)

    def nbytes(self) -> int:
        """Bytes held: the SMC arrays, and the rows where they are built."""
        total = self.smc.nbytes()
        for table in (self._rows, self._feedback):
            if table:
                total += sys.getsizeof(table) + sum(map(sys.getsizeof, table.values()))
                total += sum(map(sys.getsizeof, table))
        return total

    @classmethod
    def from_state(
        cls, n_actions: int, n_sensors: int, keys: IntArray, vals: IntArray
    ) -> SMCCounts:
        """SMC counts from a snapshot's arrays (the rows are rebuilt when first needed)."""
        out = cls(n_actions, n_sensors)
        out.smc = SparseCounts.from_state(keys, vals)
        return out


def _groups(sorted_keys: IntArray) -> tuple[IntArray, IntArray]:
    """Distinct values of a sorted array and, per element, the index of its value."""
    if not len(sorted_keys):
        return sorted_keys.copy(), np.empty(0, dtype=np.int64)
    new = np.concatenate(([True], sorted_keys[1:] != sorted_keys[:-1]))
    return sorted_keys[new], np.cumsum(new) - 1


def _add_rows(table: dict[int, list[int]], bases: IntArray, rows: IntArray) -> None:
    for base, add in zip(bases.tolist(), rows.tolist(), strict=True):
        row = table.get(base)
        if row is None:
            table[base] = add
        else:
            table[base] = [x + y for x, y in zip(row, add, strict=True)]

"""Sparse count histograms: N, N_reward and N_penalty for integer keys (II-A, II-B).

Counts are kept only for keys actually met, in three levels, like a small LSM tree:

* the *main* sorted numpy arrays (a key of 8 bytes and three 8-byte counts per entry);
* *middle* and *recent* sorted arrays, smaller, that take merged batches and flushed deltas,
  so that neither copies the whole main arrays;
* a dict of the latest increments of the incremental step (the *delta*), at most
  :data:`DELTA_KEYS` keys.

On the incremental path no step copies the main arrays: each level that passes its bound
goes into the next larger one a slice at each later flush (:mod:`sct_model.slicedmerge`).
Lookups add all levels.  Because counts are sums, the order in which increments arrive does
not matter: the incremental step and the batch fold give identical arrays.
"""

from __future__ import annotations

from itertools import chain

import numpy as np
import numpy.typing as npt

from sct_model.rows import LOW, SHIFT, Rows
from sct_model.slicedmerge import SlicedMerge

IntArray = npt.NDArray[np.int64]

DELTA_KEYS = 512
"""The incremental step's delta holds at most this many keys; then it is merged into the
recent arrays (a small dict: neither its growth nor its merge is a pause)."""
MIN_DELTA = 1 << 15
"""A batch goes into the recent arrays while they stay within max(MIN_DELTA, len(main)/8)."""
MIN_RECENT = 1 << 14
"""The least number of keys the recent arrays take on the incremental path before they go
down a level (:meth:`SparseCounts._bounds`)."""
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
    """Counts (n, reward, penalty) per int64 key: sorted arrays plus a dict of increments.

    The incremental path never copies the main arrays at once.  The delta (at most
    :data:`DELTA_KEYS` keys) is merged into the *recent* arrays; recent arrays past their
    bound go into the *middle* ones, and middle ones past theirs into main, each a slice at
    every later flush (:class:`SlicedMerge`); meanwhile lookups read the merge's inputs.  With
    the bounds of :meth:`_bounds` a flush copies about 3 (len(main) DELTA_KEYS**2)**(1/3)
    entries.  The batch path (:meth:`merge`) merges at once, as no step waits on it.
    """

    __slots__ = ("_delta", "_into", "_limit", "_mid", "_rk", "_rv", "keys", "vals")

    def __init__(self) -> None:
        self.keys, self.vals = _empty()
        self._mid = _empty()
        self._rk, self._rv = _empty()
        self._delta: dict[int, list[int]] = {}
        self._limit = DELTA_KEYS
        self._into: list[SlicedMerge | None] = [None, None]
        """The merge under way into main (0) and into the middle arrays (1), if any."""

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

    def _levels(self) -> list[tuple[IntArray, IntArray]]:
        """The sorted levels: main, middle, recent, and the arrays on their way into main or
        into the middle ones."""
        out = [(self.keys, self.vals), self._mid, (self._rk, self._rv)]
        out.extend(merge.new for merge in self._into if merge is not None)
        return out

    def get(self, key: int) -> tuple[int, int, int]:
        """(n, reward, penalty) of one key; zeros if never met."""
        n = r = p = 0
        for keys, vals in self._levels():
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
        for keys, vals in self._levels():
            _lookup(keys, vals, query, out)
        delta = self._delta
        if delta:
            for i, key in enumerate(query.tolist()):
                d = delta.get(key)
                if d is not None:
                    out[i] += d
        return out

    def flush(self) -> None:
        """Merge the delta into the recent arrays, and take the next slice of the merges
        under way (the incremental path: a bounded copy, whatever the size of main)."""
        if not self._delta:
            return
        n = len(self._delta)
        keys = np.fromiter(self._delta.keys(), dtype=np.int64, count=n)
        vals = np.fromiter(chain.from_iterable(self._delta.values()), dtype=np.int64, count=3 * n)
        self._delta = {}
        order = np.argsort(keys)
        if len(self._rk) > self._bounds()[1]:  # (after a batch): on their way down first
            self._push(1)
        self._rk, self._rv = _merged(self._rk, self._rv, keys[order], vals.reshape(n, 3)[order])
        for k in (1, 0):
            self._advance(k)
        if len(self._rk) > self._bounds()[1]:
            self._push(1)

    def _bounds(self) -> tuple[int, int]:
        """The most keys the middle and the recent arrays take before they go down a level:
        (N**2 D)**(1/3) and (N D**2)**(1/3) for N keys in main and D = DELTA_KEYS, which
        makes the three copies of a flush (delta into recent, a slice of recent into middle,
        a slice of middle into main) about equal."""
        nd = len(self.keys) * DELTA_KEYS
        recent = max(MIN_RECENT, round((nd * DELTA_KEYS) ** (1 / 3)))
        middle = max(4 * recent, round((nd * nd / DELTA_KEYS) ** (1 / 3)))
        return middle, recent

    def _tier(self, k: int) -> tuple[IntArray, IntArray]:
        return (self.keys, self.vals) if k == 0 else self._mid

    def _set_tier(self, k: int, arrays: tuple[IntArray, IntArray]) -> None:
        if k == 0:
            self.keys, self.vals = arrays
        else:
            self._mid = arrays

    def _push(self, k: int) -> None:
        """Put the arrays above tier ``k`` (main 0, middle 1) on their way into it, to be
        merged a slice per flush, done in half the flushes that can fill them again."""
        if self._into[k] is not None:  # not reached with the bounds above; kept for safety
            self._land(k)
        if k == 1:
            source = (self._rk, self._rv)
            self._rk, self._rv = _empty()
        else:
            source = self._mid
            self._mid = _empty()
        target = self._tier(k)
        if not len(target[0]):
            self._set_tier(k, source)
            self._landed(k)
            return
        flushes = max(1, self._bounds()[k] // (2 * DELTA_KEYS))
        self._into[k] = SlicedMerge(target, source, -(-len(target[0]) // flushes), _merged)
        self._advance(k)

    def _advance(self, k: int) -> None:
        merge = self._into[k]
        if merge is not None and merge.advance():
            self._land(k)
            self._landed(k)

    def _land(self, k: int) -> None:
        """The merge into tier ``k`` done (the rest of it now, if any)."""
        merge = self._into[k]
        assert merge is not None
        self._set_tier(k, merge.finish())
        self._into[k] = None

    def _landed(self, k: int) -> None:
        if k == 1 and len(self._mid[0]) > self._bounds()[0]:
            self._push(0)

    def _settle(self) -> None:
        """Finish the merges under way now (the batch path and whole-table views)."""
        for k in (1, 0):
            if self._into[k] is not None:
                self._land(k)

    # -- batch path -------------------------------------------------------------------
    def merge(self, keys: IntArray, vals: IntArray) -> None:
        """Add counts for sorted, unique ``keys`` (``vals`` of shape (len(keys), 3))."""
        if len(keys) == 0:
            return
        self._settle()
        if len(self.keys) == 0 and not len(self._mid[0]):
            self.keys, self.vals = keys.copy(), vals.copy()
        elif len(self._rk) + len(keys) <= max(MIN_DELTA, len(self.keys) // 8):
            self._rk, self._rv = _merged(self._rk, self._rv, keys, vals)
        else:
            rk, rv = _merged(self._rk, self._rv, keys, vals)
            if len(self._mid[0]):
                rk, rv = _merged(*self._mid, rk, rv)
                self._mid = _empty()
            self.keys, self.vals = _merged(self.keys, self.vals, rk, rv)
            self._rk, self._rv = _empty()

    def consolidate(self) -> None:
        """Everything into the main arrays (the delta, the merges under way, the middle and
        the recent arrays)."""
        self.flush()
        self._settle()
        for arrays in (self._mid, (self._rk, self._rv)):
            if len(arrays[0]):
                self.keys, self.vals = _merged(self.keys, self.vals, *arrays)
        self._mid = _empty()
        self._rk, self._rv = _empty()

    # -- whole-table views --------------------------------------------------------------
    def arrays(self) -> tuple[IntArray, IntArray]:
        """All keys (sorted) and their counts."""
        self.consolidate()
        return self.keys, self.vals

    def keys_in(self, lo: int, hi: int) -> IntArray:
        """The distinct keys k with lo <= k < hi, sorted, without merging the levels (a
        state query must not copy the main arrays)."""
        parts = list(self.sorted_in(lo, hi))
        if self._delta:
            delta = np.fromiter(self._delta.keys(), dtype=np.int64, count=len(self._delta))
            parts.append(delta[(delta >= lo) & (delta < hi)])
        filled = [part for part in parts if len(part)]
        if len(filled) <= 1:
            return filled[0] if filled else parts[0]
        return np.unique(np.concatenate(filled))

    def range_n(self, lo: IntArray, hi: IntArray) -> IntArray:
        """Per range, the sum of n over the keys k with lo <= k < hi, in the sorted levels
        (the delta, if any, is not looked at: the caller flushes it or has none)."""
        out = np.zeros(len(lo), dtype=np.int64)
        for keys, vals in self._levels():
            if not len(keys):
                continue
            a = keys.searchsorted(lo)
            b = keys.searchsorted(hi)
            for i, (x, y) in enumerate(zip(a.tolist(), b.tolist(), strict=True)):
                if y > x:
                    out[i] += int(vals[x:y, 0].sum())
        return out

    def sorted_in(self, lo: int, hi: int) -> tuple[IntArray, ...]:
        """The keys k with lo <= k < hi of each sorted level (main, then the others; each
        sorted and distinct, a key may be in several), as views; the delta is not looked at."""
        out = []
        for keys, _ in self._levels():
            a, b = keys.searchsorted([lo, hi])
            out.append(keys[a:b])
        return tuple(out)

    def count_range(self, lo: int, hi: int) -> int:
        """Number of distinct keys k with lo <= k < hi."""
        if self._delta:
            return len(self.keys_in(lo, hi))
        return union_size(*self.sorted_in(lo, hi))

    def nbytes(self) -> int:
        """Bytes held by the sorted levels (the delta, a few thousand keys at most, aside)."""
        return sum(int(keys.nbytes + vals.nbytes) for keys, vals in self._levels())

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
        return out


def distinct(sorted_keys: IntArray) -> IntArray:
    """The distinct values of a sorted array."""
    if len(sorted_keys) < 2:
        return sorted_keys
    return sorted_keys[np.concatenate(([True], sorted_keys[1:] != sorted_keys[:-1]))]


def union_size(*parts: IntArray) -> int:
    """Number of distinct values in sorted arrays of distinct values, together (two without
    merging them)."""
    filled = sorted((part for part in parts if len(part)), key=len)
    if len(filled) <= 1:
        return sum(len(part) for part in filled)
    # the smaller levels together (a copy of those only), then against the largest one
    b = filled[0] if len(filled) == 2 else np.unique(np.concatenate(filled[:-1]))
    a = filled[-1]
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
    action and every h at each step: :class:`~sct_model.rows.Rows` from a context's base pair
    key (the pair key of action 0) to its counts answers that without searching the sorted
    arrays, however many counts there are.  The rows of reward and penalty counts are kept
    apart and only for contexts that have any (most have none).  The rows are derived from the
    SMC counts: built when first needed (a replay that only folds never pays for them), kept up
    to date by :meth:`observe` and :meth:`merge_sequence` from then on.
    """

    __slots__ = ("_feedback", "_pairs", "_rows", "_zeros", "n_actions", "n_sensors", "smc")

    def __init__(self, n_actions: int, n_sensors: int) -> None:
        self.n_actions = n_actions
        self.n_sensors = n_sensors
        self.smc = SparseCounts()
        self._rows: Rows | None = None
        """Base pair key -> N(a, c) for a = 0..A-1; None until needed (or to be rebuilt)."""
        self._feedback = Rows(2 * n_actions)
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
        A, S = self.n_actions, self.n_sensors
        shards, mod, chunks = rows.shards, rows.mod, rows.chunks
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
            i = shards[base % mod].get(base)
            if i is None:
                i = rows.new(base)
                shards, mod = rows.shards, rows.mod  # (the index may have been split)
            chunks[i >> SHIFT][(i & LOW) * A + a] += 1
            if r or p:
                self._add_feedback(base, a, r, p)
        if len(delta) > self.smc._limit:
            self.smc.flush()

    def add_feedback(self, key: int, base: int, a: int, r: int, p: int) -> None:
        """A reward or penalty that arrives after its step was observed (no observation)."""
        if self._rows is None:
            self._build_rows()
        self._pairs = None
        self.smc.add(key, 0, r, p)
        self._add_feedback(base, a, r, p)

    def _add_feedback(self, base: int, a: int, r: int, p: int) -> None:
        fb = self._feedback
        i = fb.index(base)
        if i is None:
            i = fb.new(base)
        chunk = fb.chunks[i >> SHIFT]
        at = (i & LOW) * fb.width
        chunk[at + a] += r
        chunk[at + self.n_actions + a] += p

    def rows(self) -> tuple[Rows, Rows, tuple[int, ...]]:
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
            self._feedback = Rows(2 * self.n_actions)
            return
        pk, pv = pair_histogram(uk, vals, self.n_sensors)
        bases, n_rows, fb_bases, fb_rows = self._grouped(pk, pv)
        rows.add(bases, n_rows)
        self._feedback.add(fb_bases, fb_rows)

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

    def _build_rows(self) -> Rows:
        keys, vals = self.smc.arrays()
        pk, pv = pair_histogram(keys, vals, self.n_sensors)
        bases, n_rows, fb_bases, fb_rows = self._grouped(pk, pv)
        rows = Rows.build(self.n_actions, bases, n_rows)
        self._feedback = Rows.build(2 * self.n_actions, fb_bases, fb_rows)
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
            levels = self.smc.sorted_in(lo * S, hi * S)
            return union_size(*(distinct(keys // (S * A)) for keys in levels))
        return sum(1 for base in self._rows if lo <= base < hi)

    def nbytes(self) -> int:
        """Bytes held: the SMC arrays, and the rows where they are built."""
        total = self.smc.nbytes()
        for table in (self._rows, self._feedback):
            if table:
                total += table.nbytes()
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

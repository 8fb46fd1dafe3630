"""Ids for contexts too long to be int64 keys: a hash, checked against the context kept.

With 8 actions and 5 sensor values, c^h for h = 11 already has 5**12 * 8**11 codes, and the
SMC keys of all history lengths from 1 to 11 do not fit in int64.  A history length whose
codes do not fit gets ``slots`` context ids instead (:class:`~sct_model.context.KeySpace`),
and its SMC keys are built from the id exactly as from a code.  The id of a context is

    start = hash(context) mod slots,  then start, start + 1, ... : the first id whose kept
    context is this one, or the first free id (linear probing)

so every id keeps its context (the context's digits in a few int64 *words*), every lookup
compares the whole context, and two contexts never share an id: a collision of the hash
costs one probe, never a wrong count.  Ids are given in the order contexts are first
counted, which is the same for the step-by-step and the batch fold (the batch resolves its
new contexts in the order of their first step wherever a probe could be involved), so the
two give the same keys.  The words are the context's sensor digits s(t), ..., s(t-h) and
action digits a(t-1), ..., a(t-h), each run cut into pieces that fit 62 bits; the hash is
SplitMix64's mixer over the words, the same in Python ints and in numpy uint64.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from sct_model.slicedmerge import SlicedMerge

IntArray = npt.NDArray[np.int64]

M64 = (1 << 64) - 1
GOLDEN = 0x9E3779B97F4A7C15
MIX1 = 0xBF58476D1CE4E5B9
MIX2 = 0x94D049BB133111EB
RECENT = 1 << 12
"""Contexts counted one step at a time wait in a dict until there are max(RECENT, n/8); then
they are merged into the sorted arrays a slice per later step (no step copies the arrays)."""
SLICES = 64
"""The merge of a full dict into the arrays is spread over at most this many steps: fewer
than the RECENT steps before the next one is due, so merges never overlap."""


def _merge_distinct(
    keys: IntArray, vals: IntArray, new_keys: IntArray, new_vals: IntArray
) -> tuple[IntArray, IntArray]:
    """Two sorted runs of distinct ids (and their rows of words) as one sorted run."""
    ids = np.concatenate((keys, new_keys))
    order = np.argsort(ids, kind="stable")
    return ids[order], np.concatenate((vals, new_vals))[order]


def _digits_per_word(radix: int) -> int:
    """How many digits of ``radix`` one word holds (below 2**62)."""
    if radix < 2:
        return 1 << 30  # a single value carries no information: one word holds any run
    k = 1
    while radix ** (k + 1) < 1 << 62:
        k += 1
    return k


class HashedContexts:
    """The context ids of one history length ``h`` (see the module)."""

    __slots__ = (
        "_merge",
        "_merging",
        "_recent",
        "h",
        "ids",
        "ka",
        "ks",
        "n_actions",
        "n_sensors",
        "slots",
        "words",
    )

    def __init__(self, h: int, n_actions: int, n_sensors: int, slots: int) -> None:
        self.h = h
        self.n_actions = n_actions
        self.n_sensors = n_sensors
        self.slots = slots
        self.ks = _digits_per_word(n_sensors)
        self.ka = _digits_per_word(n_actions)
        width = -(-(h + 1) // self.ks) + -(-h // self.ka)
        self.ids = np.empty(0, dtype=np.int64)
        """The ids given, sorted, and (row by row) the words of their contexts."""
        self.words = np.empty((0, width), dtype=np.int64)
        self._recent: dict[int, tuple[int, ...]] = {}
        """Ids given one step at a time, not yet in the arrays."""
        self._merging: dict[int, tuple[int, ...]] = {}
        """Ids being merged into the arrays a slice at a time (read here until it is done)."""
        self._merge: SlicedMerge | None = None

    @property
    def width(self) -> int:
        return int(self.words.shape[1])

    def __len__(self) -> int:
        return len(self.ids) + len(self._merging) + len(self._recent)

    # -- words and hash -------------------------------------------------------------------
    def code_words(self, code: int) -> tuple[int, ...]:
        """The words of a context code (the mixed-radix code of :mod:`sct_model.context`)."""
        S, A, h = self.n_sensors, self.n_actions, self.h
        actions, sensors = divmod(code, S ** (h + 1))
        out = []
        for value, radix, digits, per in ((sensors, S, h + 1, self.ks), (actions, A, h, self.ka)):
            unit = radix**per
            for _ in range(-(-digits // per)):
                value, word = divmod(value, unit)
                out.append(word)
        return tuple(out)

    def words_code(self, words: tuple[int, ...] | list[int]) -> int:
        """The context code of a context's words (the inverse of :meth:`code_words`)."""
        S, A, h = self.n_sensors, self.n_actions, self.h
        n_s = -(-(h + 1) // self.ks)
        sensors = sum(w * S ** (self.ks * j) for j, w in enumerate(words[:n_s]))
        actions = sum(w * A ** (self.ka * j) for j, w in enumerate(words[n_s:]))
        return int(sensors + S ** (h + 1) * actions)

    def step_words(self, sensors: IntArray, actions: IntArray, h0: int, n: int) -> IntArray:
        """The words of c^h(t) for the n steps t = h0 .. h0 + n - 1 of s(0..), a(0..)."""
        h = self.h
        out = np.zeros((n, self.width), dtype=np.int64)
        col = 0
        # digit i of the sensors is s(t - i), digit j of the actions a(t - 1 - j)
        runs = (
            (h + 1, self.ks, self.n_sensors, sensors, h0),
            (h, self.ka, self.n_actions, actions, h0 - 1),
        )
        for digits, per, radix, seq, top in runs:
            for lo in range(0, digits, per):
                word = out[:, col]
                for i in range(min(digits, lo + per) - 1, lo - 1, -1):  # highest digit first
                    word *= radix
                    word += seq[top - i : top - i + n]
                col += 1
        return out

    def start(self, words: tuple[int, ...]) -> int:
        """The first id to try for a context's words."""
        x = (self.h * GOLDEN) & M64
        for w in words:
            z = x ^ w
            z = ((z ^ (z >> 30)) * MIX1) & M64
            z = ((z ^ (z >> 27)) * MIX2) & M64
            x = z ^ (z >> 31)
        return x % self.slots

    def starts(self, words: IntArray) -> IntArray:
        """:meth:`start` of many rows of words."""
        x = np.full(len(words), (self.h * GOLDEN) & M64, dtype=np.uint64)
        for col in range(words.shape[1]):
            z = x ^ words[:, col].astype(np.uint64)
            z = (z ^ (z >> np.uint64(30))) * np.uint64(MIX1)
            z = (z ^ (z >> np.uint64(27))) * np.uint64(MIX2)
            x = z ^ (z >> np.uint64(31))
        return (x % np.uint64(self.slots)).astype(np.int64)

    # -- ids ------------------------------------------------------------------------------
    def _kept(self, i: int) -> tuple[int, ...] | None:
        """The words kept for id ``i``, None if it is free."""
        got = self._recent.get(i)
        if got is None:
            got = self._merging.get(i)
        if got is not None:
            return got
        ids = self.ids
        at = int(ids.searchsorted(i))
        if at < len(ids) and int(ids[at]) == i:
            return tuple(self.words[at].tolist())
        return None

    def find(self, words: tuple[int, ...], start: int | None = None) -> int | None:
        """The id of a context, None if it has none (was never counted)."""
        i = self.start(words) if start is None else start
        for _ in range(self.slots):
            kept = self._kept(i)
            if kept is None:
                return None
            if kept == words:
                return i
            i = (i + 1) % self.slots
        return None

    def assign(self, words: tuple[int, ...], start: int | None = None) -> int:
        """The id of a context, given now if it has none."""
        i = self.start(words) if start is None else start
        for _ in range(self.slots):
            kept = self._kept(i)
            if kept is None:
                self._recent[i] = words
                self._advance()
                if len(self._recent) > max(RECENT, len(self.ids) // 8):
                    self._start_merge()
                return i
            if kept == words:
                return i
            i = (i + 1) % self.slots
        raise ValueError(f"all {self.slots} context ids of history length {self.h} are taken")

    def _rows(self, kept: dict[int, tuple[int, ...]]) -> tuple[IntArray, IntArray]:
        """The ids of ``kept`` sorted, with their rows of words."""
        ids = np.fromiter(kept, dtype=np.int64, count=len(kept))
        words = np.array(list(kept.values()), dtype=np.int64).reshape(len(ids), self.width)
        order = np.argsort(ids)
        return ids[order], words[order]

    def _start_merge(self) -> None:
        """Move the dict of recent ids into a merge done a slice per step."""
        self._finish_merge()
        self._merging, self._recent = self._recent, {}
        quota = -(-len(self.ids) // SLICES)
        self._merge = SlicedMerge(
            (self.ids, self.words), self._rows(self._merging), quota, _merge_distinct
        )

    def _advance(self) -> None:
        """One slice of the merge under way, if any; the arrays swapped in once it is done."""
        if self._merge is not None and self._merge.advance():
            self._finish_merge()

    def _finish_merge(self) -> None:
        if self._merge is not None:
            self.ids, self.words = self._merge.finish()
            self._merge, self._merging = None, {}

    def _flush(self) -> None:
        """Every id into the arrays now (the batch fold's and a snapshot's way)."""
        self._finish_merge()
        if self._recent:
            ids, words = self._rows(self._recent)
            self._recent = {}
            self._insert(ids, words)

    def _insert(self, ids: IntArray, words: IntArray) -> None:
        """Free ids (distinct) with their contexts' words into the arrays."""
        order = np.argsort(ids)
        ids, words = ids[order], words[order]
        at = self.ids.searchsorted(ids)
        self.ids = np.insert(self.ids, at, ids)
        self.words = np.insert(self.words, at, words, axis=0)

    def assign_many(self, words: IntArray) -> IntArray:
        """The ids of many contexts (rows of words, in step order), given where needed."""
        if not len(words):
            return np.empty(0, dtype=np.int64)
        starts = self.starts(words)
        rows = np.column_stack((starts, words))
        uniq, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
        u_start = uniq[:, 0]
        u_words = uniq[:, 1:]
        ids = u_start.copy()
        kept, present = self._kept_many(u_start)
        same = present & np.all(kept == u_words, axis=1)
        # a different context at the start: one found further on, or a new one that probes
        moved = np.flatnonzero(present & ~same)
        new = ~present
        probing = False
        for k in moved.tolist():
            found = self.find(tuple(u_words[k].tolist()), int(u_start[k]))
            if found is None:  # new, and its start is taken: it probes
                probing = True
                new[k] = True
            else:
                ids[k] = found
                new[k] = False
        if probing or len(np.unique(u_start[new])) < int(np.count_nonzero(new)):
            # new contexts compete for ids: give them one by one in the order first counted
            new_rows = np.flatnonzero(new)
            for k in new_rows[np.argsort(first[new_rows], kind="stable")].tolist():
                ids[k] = self.assign(tuple(u_words[k].tolist()), int(u_start[k]))
        elif new.any():
            self._flush()
            self._insert(u_start[new], u_words[new])
        return ids[inverse.reshape(-1)]

    def _kept_many(self, ids: IntArray) -> tuple[IntArray, npt.NDArray[np.bool_]]:
        """The words kept for many ids and whether each is taken."""
        self._flush()
        out = np.zeros((len(ids), self.width), dtype=np.int64)
        present = np.zeros(len(ids), dtype=bool)
        if len(self.ids):
            at = np.minimum(self.ids.searchsorted(ids), len(self.ids) - 1)
            present = self.ids[at] == ids
            out[present] = self.words[at[present]]
        return out, present

    def codes(self, ids: IntArray) -> npt.NDArray[np.object_]:
        """The context codes (Python ints) of ids given."""
        self._flush()
        at = self.ids.searchsorted(ids)
        return np.array(
            [self.words_code(row) for row in self.words[at].tolist()], dtype=object
        ).reshape(-1)

    # -- snapshot -------------------------------------------------------------------------
    def state(self) -> tuple[IntArray, IntArray]:
        self._flush()
        return self.ids.copy(), self.words.copy()

    def load(self, ids: IntArray, words: IntArray) -> None:
        self.ids = np.ascontiguousarray(ids, dtype=np.int64)
        self.words = np.ascontiguousarray(words, dtype=np.int64).reshape(len(self.ids), -1)
        self._recent, self._merging, self._merge = {}, {}, None

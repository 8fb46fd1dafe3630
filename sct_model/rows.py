"""Rows of counts per context, looked up by the context's base pair key, without pauses.

Action selection asks for N(a, c^h(t)) of every action at each step; a dict from a context's
base pair key to its row answers that without searching sorted arrays.  Two things about a
plain dict of list rows pause a step once there are millions of contexts: the dict rehashes
all of its keys when it grows (a few hundred ms at 10^7 counts), and a full garbage
collection scans every list.  So here the index from base pair key to row number is split
into :data:`SHARDS` dicts (one rehashes a few thousand keys at most), and holds only ints (a
dict of ints is not tracked by the collector); the counts themselves lie in ``array('q')``
chunks of :data:`CHUNK` rows each, one new chunk at a time as rows are added.
"""

from __future__ import annotations

import sys
from array import array
from collections.abc import Iterator

import numpy as np
import numpy.typing as npt

IntArray = npt.NDArray[np.int64]

SHARDS = 4093
"""Number of index dicts once there are :data:`SPLIT` rows (a prime, so that keys that are
multiples of the number of actions spread over all of them); one dict before."""
SPLIT = 4096
SHIFT = 10
CHUNK = 1 << SHIFT
"""Rows per chunk of counts."""
LOW = CHUNK - 1


class Rows:
    """Base pair key -> a row of ``width`` counts.

    The hot paths reach in: ``shards[base % mod].get(base)`` is the row number ``i`` or
    None, and count ``k`` of row ``i`` is ``chunks[i >> SHIFT][(i & LOW) * width + k]``.
    """

    __slots__ = ("chunks", "count", "mod", "shards", "width")

    def __init__(self, width: int) -> None:
        self.width = width
        self.mod = 1
        self.shards: list[dict[int, int]] = [{}]
        self.chunks: list[array[int]] = []
        self.count = 0
        """Number of rows."""

    def index(self, base: int) -> int | None:
        """The row number of ``base``, None if it has no row."""
        return self.shards[base % self.mod].get(base)

    def new(self, base: int) -> int:
        """A row of zeros for ``base`` (which has none); its row number."""
        i = self.count
        if i & LOW == 0:
            self.chunks.append(array("q", bytes(8 * self.width * CHUNK)))
        if i == SPLIT and self.mod == 1:
            self._split()
        self.shards[base % self.mod][base] = i
        self.count = i + 1
        return i

    def _split(self) -> None:
        """One index dict into :data:`SHARDS` (done once, at :data:`SPLIT` rows)."""
        (one,) = self.shards
        self.mod = SHARDS
        self.shards = [{} for _ in range(SHARDS)]
        for base, i in one.items():
            self.shards[base % SHARDS][base] = i

    def values(self, i: int) -> list[int]:
        """The counts of row ``i``, as a new list."""
        w = self.width
        at = (i & LOW) * w
        return self.chunks[i >> SHIFT][at : at + w].tolist()

    def get(self, base: int) -> list[int] | None:
        """The counts of the row of ``base`` as a new list, None if it has none."""
        i = self.shards[base % self.mod].get(base)
        return None if i is None else self.values(i)

    def __len__(self) -> int:
        return self.count

    def __iter__(self) -> Iterator[int]:
        for shard in self.shards:
            yield from shard

    def add(self, bases: IntArray, rows: IntArray) -> None:
        """Add ``rows`` (shape (len(bases), width)) to the rows of distinct ``bases``."""
        w = self.width
        for base, add in zip(bases.tolist(), rows.tolist(), strict=True):
            i = self.index(base)
            if i is None:
                i = self.new(base)
            chunk = self.chunks[i >> SHIFT]
            at = (i & LOW) * w
            for k, x in enumerate(add):
                if x:
                    chunk[at + k] += x

    @classmethod
    def build(cls, width: int, bases: IntArray, rows: IntArray) -> Rows:
        """Rows of distinct ``bases`` from an array of shape (len(bases), width)."""
        out = cls(width)
        n = len(bases)
        if not n:
            return out
        flat = np.zeros((-(-n // CHUNK) * CHUNK, width), dtype=np.int64)
        flat[:n] = rows
        out.chunks = [array("q", part.tobytes()) for part in np.split(flat, len(flat) // CHUNK)]
        if n >= SPLIT:
            out.mod = SHARDS
            out.shards = [{} for _ in range(SHARDS)]
        shard_of = bases % out.mod
        order = np.argsort(shard_of, kind="stable")
        cuts = np.searchsorted(shard_of[order], np.arange(out.mod + 1)).tolist()
        keys = bases[order].tolist()
        numbers = order.tolist()
        for k, shard in enumerate(out.shards):
            lo, hi = cuts[k], cuts[k + 1]
            if hi > lo:
                shard.update(zip(keys[lo:hi], numbers[lo:hi], strict=True))
        out.count = n
        return out

    def nbytes(self) -> int:
        """Bytes held by the index (dicts and keys) and the chunks of counts."""
        total = sum(map(sys.getsizeof, self.chunks))
        for shard in self.shards:
            total += sys.getsizeof(shard) + sum(map(sys.getsizeof, shard))
        return total

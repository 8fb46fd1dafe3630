"""A merge of two sorted count tables done a slice at a time (no step pays for all of it).

Merging a small sorted table of counts into the main one copies the main one: at 10^7 counts
that is a few hundred megabytes, a pause of 100 ms or more.  :class:`SlicedMerge` does the
same work in slices: each :meth:`~SlicedMerge.advance` merges the next ``quota`` entries of
the main table, with the entries of the small one that fall among them, into a new table
allocated once.  Both inputs stay as they are until the merge is done, so a lookup keeps
reading them (and nothing else) meanwhile; the new table is read only once it is complete.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

IntArray = npt.NDArray[np.int64]
Merger = Callable[[IntArray, IntArray, IntArray, IntArray], tuple[IntArray, IntArray]]


class SlicedMerge:
    """``old`` (keys, vals) and ``new`` (keys, vals), each sorted and distinct, merged into
    one table ``quota`` entries of ``old`` at a time; shared keys have their counts summed."""

    __slots__ = ("_i", "_j", "_o", "_out_keys", "_out_vals", "merger", "new", "old", "quota")

    def __init__(
        self,
        old: tuple[IntArray, IntArray],
        new: tuple[IntArray, IntArray],
        quota: int,
        merger: Merger,
    ) -> None:
        self.old = old
        self.new = new
        self.quota = max(1, quota)
        self.merger = merger
        total = len(old[0]) + len(new[0])
        self._out_keys = np.empty(total, dtype=np.int64)
        self._out_vals = np.empty((total, old[1].shape[1]), dtype=np.int64)
        self._i = self._j = self._o = 0

    @property
    def done(self) -> bool:
        return self._i >= len(self.old[0]) and self._j >= len(self.new[0])

    def advance(self) -> bool:
        """Merge the next slice; True once the whole merge is done."""
        if self.done:
            return True
        keys, vals = self.old
        nk, nv = self.new
        i2 = min(len(keys), self._i + self.quota)
        # the new keys below the first old key left out belong to this slice
        j2 = len(nk) if i2 >= len(keys) else int(nk.searchsorted(keys[i2]))
        i, j = self._i, self._j
        mk, mv = self.merger(keys[i:i2], vals[i:i2], nk[j:j2], nv[j:j2])
        o2 = self._o + len(mk)
        self._out_keys[self._o : o2] = mk
        self._out_vals[self._o : o2] = mv
        self._i, self._j, self._o = i2, j2, o2
        return self.done

    def finish(self) -> tuple[IntArray, IntArray]:
        """The merged table (the remaining slices merged now)."""
        while not self.advance():
            pass
        return self._out_keys[: self._o], self._out_vals[: self._o]

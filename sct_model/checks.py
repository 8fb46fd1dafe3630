"""The checks of a strategy's settings, written once: a number in its range, a history length.

A strategy's settings travel in its name (``qlearning:alpha=0.1,...``), so a run event names
them and a replay rebuilds the strategy; a bad one is refused with what is allowed.
"""

from __future__ import annotations

__all__ = ["history_length", "setting"]


def setting(name: str, value: float, lo: float, hi: float, *, low_open: bool = False) -> float:
    """``value`` as a float, if it is a number in [lo, hi] (``low_open``: (lo, hi])."""
    ok = (lo < value if low_open else lo <= value) and value <= hi
    if isinstance(value, bool) or not ok:
        bound = "(" if low_open else "["
        raise ValueError(f"{name} {value!r}; allowed: a number in {bound}{lo:g}, {hi:g}]")
    return float(value)


def history_length(h: float) -> int:
    """``h`` as an int, if it is a whole number >= 1."""
    if isinstance(h, bool) or h != int(h) or h < 1:
        raise ValueError(f"h {h!r}; allowed: a history length >= 1")
    return int(h)

"""Argparse types for numbers: every number a flag takes is checked where it is parsed.

:func:`number_in` makes the type of a real number in a range (finite: ``nan`` and ``inf``
are refused by name), :func:`integer_in` of an integer in one.  argparse names the flag in
the message (``sct serve: error: argument --max-agents: -1 is out of range; allowed: an
integer >= 1``), and the exit status is 2.  Standard library only: the types are made when
the parsers are, also for ``--help`` and shell completion.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

__all__ = ["finite", "integer_in", "number_in"]


def _span(lo: float, hi: float, symbol: str, lo_open: bool) -> str:
    unit = f" {symbol}" if symbol else ""
    if math.isinf(hi):
        return f"{'more than' if lo_open else 'at least'} {lo:g}{unit}"
    if math.isinf(lo):
        return f"at most {hi:g}{unit}"
    return f"more than {lo:g}, up to {hi:g}{unit}" if lo_open else f"{lo:g} to {hi:g}{unit}"


def number_in(
    unit: str,
    lo: float = -math.inf,
    hi: float = math.inf,
    *,
    symbol: str = "",
    lo_open: bool = False,
) -> Callable[[str], float]:
    """An argparse type: a finite number of ``unit`` from ``lo`` to ``hi`` (``lo_open``:
    more than ``lo``); ``symbol`` is the unit as the message writes it after a value."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number of {unit}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r}; allowed: a finite number of {unit}")
        if value < lo or value > hi or (lo_open and value == lo):
            span = _span(lo, hi, symbol, lo_open)
            raise argparse.ArgumentTypeError(f"{text} is out of range; allowed: {span}")
        return value

    parse.__name__ = unit  # argparse's own message for a failed type names it
    return parse


def integer_in(what: str, lo: int = 0, hi: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer (``what``: of what, for the message) from ``lo`` to
    ``hi`` (None: no upper bound)."""

    def parse(text: str) -> int:
        try:
            value = int(text.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer ({what})") from None
        if value < lo or (hi is not None and value > hi):
            span = f"an integer >= {lo}" if hi is None else f"an integer from {lo} to {hi}"
            raise argparse.ArgumentTypeError(f"{text} is out of range; allowed: {span}")
        return value

    parse.__name__ = what
    return parse


def finite(unit: str) -> Callable[[str], float]:
    """An argparse type: any finite number (of ``unit``)."""
    return number_in(unit)


def add_duration_argument(parser: argparse.ArgumentParser) -> None:
    """``--duration S``: a live command stops after S seconds (a positive number)."""
    parser.add_argument(
        "--duration",
        type=number_in("seconds", 0.0, symbol="s", lo_open=True),
        default=None,
        metavar="S",
        help="stop after S seconds",
    )

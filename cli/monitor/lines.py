"""Lines of text built to a width, and how parts of a panel fold into a height.

The pieces the dashboard (:mod:`sensorimotor.cli.monitor.render`) is made of: every line here is a
:class:`rich.text.Text` of at most the width it is built for (cut with an ellipsis, never
wrapped), tables drop or narrow their columns to fit, and :func:`fit` folds the parts of a
panel into the rows there are, the least needed first.  No state, no I/O.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from rich.console import Group
from rich.panel import Panel
from rich.text import Text

SPARK = " ▁▂▃▄▅▆▇█"
EIGHTHS = " ▏▎▍▌▋▊▉█"
BAR_WIDTH = 16


def sparkline(values: Sequence[float], top: float | None = None) -> str:
    """One character per value, 0 as a blank, ``top`` (default: the largest) as a full block."""
    if not values:
        return ""
    high = top if top is not None else max(values)
    if high <= 0:
        return " " * len(values)
    out = []
    for v in values:
        if v <= 0:
            out.append(SPARK[0])
        else:
            out.append(SPARK[max(1, min(8, round(8 * v / high)))])
    return "".join(out)


def binned(flags: Sequence[bool], bins: int) -> list[float]:
    """The share of True in each of ``bins`` equal stretches of ``flags`` (oldest first)."""
    if not flags or bins <= 0:
        return []
    size = max(1, -(-len(flags) // bins))
    return [sum(flags[i : i + size]) / size for i in range(0, len(flags), size)]


def bar(p: float, width: int = BAR_WIDTH) -> str:
    """A horizontal bar of ``p`` in [0, 1], ``width`` characters, eighths of a cell."""
    cells = max(0.0, min(1.0, p)) * width
    full = int(cells)
    part = round((cells - full) * 8)
    if part == 8:
        full, part = full + 1, 0
    text = "█" * full + (EIGHTHS[part] if part and full < width else "")
    return text.ljust(width, "·")


def clip(text: Text | str, width: int) -> Text:
    """``text`` as one line of at most ``width`` cells (cut with an ellipsis)."""
    line = Text(text) if isinstance(text, str) else text.copy()
    line.no_wrap = True
    line.overflow = "ellipsis"
    if line.cell_len > width:
        line.truncate(max(0, width), overflow="ellipsis")
    return line


def pack(pieces: Iterable[Text | str], width: int, indent: int = 0, sep: str = " · ") -> list[Text]:
    """``pieces`` joined by ``sep`` on as many lines as they need; a piece is never split
    (one longer than a line is cut).  Lines after the first are indented by ``indent``."""
    lines: list[Text] = []
    current = Text()
    for raw in pieces:
        piece = Text(raw) if isinstance(raw, str) else raw
        if not piece.plain:
            continue
        if not current.plain:
            current = Text(" " * indent if lines else "") + piece
        elif current.cell_len + len(sep) + piece.cell_len <= width:
            current = current + Text(sep, "dim") + piece
        else:
            lines.append(clip(current, width))
            current = Text(" " * indent) + piece
    if current.plain:
        lines.append(clip(current, width))
    return lines


def labelled(label: str, body: Text | str, width: int, label_width: int = 10) -> list[Text]:
    """``label`` in a dim column, then ``body``: one line, cut to ``width``."""
    head = Text(label.ljust(label_width)[:label_width] + " ", "dim")
    return [clip(head + (Text(body) if isinstance(body, str) else body), width)]


def labelled_pack(
    label: str, pieces: Iterable[Text | str], width: int, label_width: int = 10
) -> list[Text]:
    """``label``, then ``pieces`` reflowed onto the lines they need, under one another."""
    inner = max(1, width - label_width - 1)
    out = []
    for k, line in enumerate(pack(pieces, inner)):
        head = label.ljust(label_width)[:label_width] if k == 0 else " " * label_width
        out.append(clip(Text(head + " ", "dim") + line, width))
    return out


def text_table(
    headers: Sequence[str],
    rows: Sequence[Sequence[Text | str]],
    width: int,
    *,
    right: Iterable[int] = (),
    plan: Sequence[tuple[str, int]] = (),
    min_width: int = 5,
) -> list[Text]:
    """A table as lines of at most ``width`` cells: a dim header, then the rows.  While it is
    too wide, the steps of ``plan`` are taken in order: ``("shrink", i)`` narrows column i (its
    cells cut with an ellipsis) down to ``min_width``, ``("drop", i)`` leaves it out."""
    n = len(headers)
    cells = [[Text(c) if isinstance(c, str) else c for c in row] for row in rows]
    widths = [max([len(headers[i])] + [row[i].cell_len for row in cells]) for i in range(n)]
    shown = list(range(n))
    aligned = set(right)

    def total(gap: int) -> int:
        return sum(widths[i] for i in shown) + gap * (len(shown) - 1)

    for what, i in plan:
        over = total(1) - width
        if over <= 0:
            break
        if what == "shrink":
            widths[i] = max(min(min_width, widths[i]), widths[i] - over)
        elif i in shown and len(shown) > 1:
            shown.remove(i)
    gap = 2 if total(2) <= width else 1

    def cell(text: Text, i: int) -> Text:
        t = clip(text, widths[i])
        pad = " " * (widths[i] - t.cell_len)
        return Text(pad) + t if i in aligned else t + Text(pad)

    out = [
        clip(Text(" " * gap, "dim").join(cell(Text(headers[i], "dim"), i) for i in shown), width)
    ]
    for row in cells:
        out.append(clip(Text(" " * gap).join(cell(row[i], i) for i in shown), width))
    return out


# -- fitting parts into a height --------------------------------------------------------------
@dataclass
class Part:
    """Lines of a panel that show or fold away together; a lower ``rank`` is kept longer.
    A part with ``keep`` > 0 may lose lines from its end down to ``keep`` before it goes."""

    rank: int
    lines: list[Text]
    keep: int = 0
    top: int | None = None
    """Where lines are taken away when it shrinks: after its first ``top`` lines (the
    oldest rows of a table under its header); None: from its end."""


def fit(parts: Sequence[Part], rows: int | None) -> list[Text]:
    """The lines of ``parts``, in order, in at most ``rows`` lines (None: all).  The parts of
    the highest rank go first: those that may shrink shrink, then the others fold away, then
    the shrunk ones too; then the next rank."""
    kept = [Part(p.rank, list(p.lines), p.keep, p.top) for p in parts if p.lines]
    if rows is None:
        return [line for p in kept for line in p.lines]
    rows = max(0, rows)

    def over() -> int:
        return sum(len(p.lines) for p in kept) - rows

    for rank in sorted({p.rank for p in kept}, reverse=True):
        for p in (p for p in kept if p.rank == rank and p.keep):
            cut = min(over(), len(p.lines) - p.keep)
            if cut > 0:
                start = len(p.lines) - cut if p.top is None else p.top
                del p.lines[start : start + cut]
        for p in [p for p in kept if p.rank == rank and not p.keep]:
            if over() > 0:
                kept.remove(p)
        for p in [p for p in kept if p.rank == rank]:
            if over() > 0:
                kept.remove(p)
        if over() <= 0:
            break
    return [line for p in kept for line in p.lines][:rows]


def first_rest(lines: list[Text], rank: int, rest_rank: int) -> list[Part]:
    """The first of ``lines`` as a part of ``rank``, the others of ``rest_rank``."""
    return [Part(rank, lines[:1]), Part(rest_rank, lines[1:])]


def box(title: Text, lines: list[Text], width: int, style: str) -> Panel:
    """A bordered panel of exactly ``width`` columns and ``len(lines) + 2`` rows."""
    return Panel(
        Group(*lines) if lines else Text(""),
        title=clip(title, max(1, width - 6)),
        title_align="left",
        border_style=style,
        width=width,
        padding=(0, 1),
    )

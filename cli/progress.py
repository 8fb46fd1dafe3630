"""Rich progress bars: one over a count (the steps of an experiment, the seqs of an export) and
one for the stages of a replay (reading, folding), or nothing."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


def count_bar(name: str, unit: str, *, transient: bool = False) -> Any:
    """A rich progress bar on stderr over a count of ``unit`` (steps, seqs): its name, the
    bar, done of total, the time elapsed and the time left; not started yet."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn(f"[bold]{name}[/]"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn(unit),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=transient,
    )


class ReplayBar:
    """A :class:`sensorimotor.store.replay.ReplayProgress` that draws one rich task per
    stage."""

    def __init__(self, progress: Any) -> None:
        self._progress = progress
        self._task: Any = None

    def start(self, what: str, total: int) -> None:
        if self._task is not None:
            self._progress.remove_task(self._task)
        self._task = self._progress.add_task(what, total=max(total, 1))

    def advance(self, n: int) -> None:
        if self._task is not None:
            self._progress.advance(self._task, n)


@contextmanager
def replay_bar(show: bool | None = None) -> Iterator[ReplayBar | None]:
    """A bar while the block runs (``show`` None: only when stdout is a terminal); None
    where none is shown.  The bar goes when the block ends."""
    if not (sys.stdout.isatty() if show is None else show):
        yield None
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
    )

    with Progress(
        TextColumn("{task.description:>8}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        transient=True,
    ) as progress:
        yield ReplayBar(progress)

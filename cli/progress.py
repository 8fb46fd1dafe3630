"""A rich progress bar for the stages of a replay (reading, folding), or nothing."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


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

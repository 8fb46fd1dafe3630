"""Ctrl-C in a command that runs a world: stop at the next step, keep what was done, say so.

:class:`CtrlC` turns SIGINT into a stop flag while a world runs (the loop ends its step, the
run is ended, the motors stop), and a second Ctrl-C into :class:`KeyboardInterrupt` (stop
waiting).  :func:`stopped` prints the one line that says what was kept and gives the exit
status 130 (128 + SIGINT), as ``sct demo`` and ``sct experiment`` do.
"""

from __future__ import annotations

import signal
import sys
import threading
from types import FrameType, TracebackType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sensorimotor.services.bridge import BridgeReport

__all__ = ["INTERRUPTED", "CtrlC", "ran", "stopped"]

INTERRUPTED = 130
"""The exit status after Ctrl-C (128 + SIGINT), as shells report it."""


class CtrlC:
    """While entered (in the main thread): SIGINT sets :attr:`stop`; a second one raises
    KeyboardInterrupt.  ``also`` is called on the first (only flags: never I/O there)."""

    def __init__(self, also: Any = None) -> None:
        self.stop = threading.Event()
        self._also = also
        self._previous: Any = None
        self._installed = False

    def _handler(self, _signum: int, _frame: FrameType | None) -> None:
        if self.stop.is_set():
            raise KeyboardInterrupt
        self.stop.set()
        if self._also is not None:
            self._also()

    def __enter__(self) -> CtrlC:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
            self._installed = True
        return self

    def __exit__(
        self,
        _type: type[BaseException] | None,
        _exc: BaseException | None,
        _tb: TracebackType | None,
    ) -> None:
        if self._installed:
            signal.signal(signal.SIGINT, self._previous)
            self._installed = False

    @property
    def pressed(self) -> bool:
        return self.stop.is_set()


def stopped(command: str, kept: str) -> int:
    """Say on stderr that ``command`` was stopped by Ctrl-C and what was ``kept``; 130."""
    print(f"sct {command}: stopped by Ctrl-C; {kept}", file=sys.stderr, flush=True)
    return INTERRUPTED


def ran(report: BridgeReport) -> str:
    """What a run on the bus stopped by Ctrl-C kept: its steps, in the service's log."""
    end = "ended there" if report.ended else "its end not confirmed by the service"
    return (
        f"run {report.run} has {report.steps} steps in the service's log ({end}; "
        f"{report.rewards} rewards, {report.penalties} penalties)"
    )

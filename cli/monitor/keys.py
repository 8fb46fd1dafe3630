"""Single key presses from the terminal, for the monitor, the replay and the observer.

:class:`KeyReader` puts stdin in cbreak mode (keys arrive one at a time, unechoed; Ctrl-C
still interrupts) only when stdin is a terminal, and restores it on exit.  When stdin is not a
terminal (a pipe, a test, Windows) :meth:`KeyReader.read` just waits its timeout and returns
None, and the programs fall back to their non-interactive behaviour.
"""

from __future__ import annotations

import os
import select
import sys
import time
from typing import IO, Any

try:
    import termios
    import tty
except ImportError:  # pragma: no cover - not on POSIX
    termios = None  # type: ignore[assignment]
    tty = None  # type: ignore[assignment]


SEQUENCES = {
    b"\x1b[A": "up",
    b"\x1b[B": "down",
    b"\x1b[C": "right",
    b"\x1b[D": "left",
    b"\x1b[H": "home",
    b"\x1b[F": "end",
    b"\x1bOA": "up",
    b"\x1bOB": "down",
    b"\x1bOC": "right",
    b"\x1bOD": "left",
    b"\x1b[1~": "home",
    b"\x1b[4~": "end",
}
"""Escape sequences of the keys that have names: :meth:`KeyReader.read` returns the name."""


class KeyReader:
    """Keys from ``stream`` (default stdin) in cbreak mode while in the ``with`` block."""

    def __init__(self, stream: IO[str] | None = None) -> None:
        self.stream = stream if stream is not None else sys.stdin
        self._saved: list[Any] | None = None
        try:
            self.fd: int | None = self.stream.fileno()
        except (AttributeError, OSError, ValueError):
            self.fd = None
        self.tty = bool(termios is not None and self.fd is not None and os.isatty(self.fd))

    def __enter__(self) -> KeyReader:
        if self.tty and self.fd is not None:
            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd, termios.TCSANOW)  # keys typed before now are kept
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Restore the terminal; safe to call twice."""
        if self._saved is not None and self.fd is not None:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            self._saved = None

    def read(self, timeout: float) -> str | None:
        """The next key pressed within ``timeout`` seconds, or None: a character, or the
        name of an arrow key ("up", "down", "left", "right", "home", "end")."""
        if not self.tty or self.fd is None:
            time.sleep(max(0.0, timeout))
            return None
        ready, _, _ = select.select([self.fd], [], [], max(0.0, timeout))
        if not ready:
            return None
        data = os.read(self.fd, 1)
        if data == b"\x1b":  # an escape sequence (an arrow key) comes in one piece
            while select.select([self.fd], [], [], 0.02)[0] and len(data) < 8:
                data += os.read(self.fd, 1)
                if len(data) >= 3 and (data[-1:].isalpha() or data[-1:] == b"~"):
                    break
            return SEQUENCES.get(data, "escape")
        return data.decode(errors="ignore") or None

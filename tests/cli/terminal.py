"""Run ``sct`` in a pseudo-terminal, as a person would at a shell, and press keys."""

from __future__ import annotations

import contextlib
import fcntl
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

ANSI = re.compile(r"\x1b(\[[0-9;?]*[ -/]*[@-~]|[()][0-9A-Za-z]|[=>78])")


@dataclass
class Terminal:
    """A child process on a pseudo-terminal of ``cols`` x ``rows``; what it wrote so far."""

    proc: subprocess.Popen[bytes]
    fd: int
    output: bytes = b""

    @property
    def pid(self) -> int:
        return self.proc.pid

    def read(self, timeout: float) -> bool:
        """Read what is there within ``timeout`` s; False at the end of the output."""
        ready, _, _ = select.select([self.fd], [], [], timeout)
        if not ready:
            return True
        try:
            data = os.read(self.fd, 65536)
        except OSError:  # EIO: the child closed the terminal
            return False
        self.output += data
        return bool(data)

    def wait_for(self, text: str, timeout: float) -> bool:
        """Whether ``text`` shows (colours and cursor moves aside) within ``timeout`` s."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if text in self.text:
                return True
            if not self.read(0.1):
                break
        return text in self.text

    def press(self, keys: bytes) -> None:
        os.write(self.fd, keys)

    def finish(self, timeout: float) -> int | None:
        """The exit status, reading the output to its end; None if it did not end in time."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            code = self.proc.poll()
            if code is not None:
                while self.read(0.05):
                    pass
                os.close(self.fd)
                return code
            self.read(0.1)
        self.proc.kill()
        self.proc.wait()
        os.close(self.fd)
        return None

    @property
    def text(self) -> str:
        """The output as text, without the terminal's escape sequences."""
        return ANSI.sub("", self.output.decode(errors="replace"))


@contextlib.contextmanager
def terminal(
    args: Sequence[str], cwd: str, cols: int = 80, rows: int = 24, env: dict[str, str] | None = None
) -> Iterator[Terminal]:
    """``python -m sensorimotor.cli.main ARGS`` on a new pseudo-terminal (its controlling
    terminal: Ctrl-C there interrupts it as at a shell)."""
    argv = [sys.executable, "-m", "sensorimotor.cli.main", *args]
    environment = {**os.environ, "TERM": "xterm-256color", **(env or {})}
    environment.pop("COLUMNS", None)
    environment.pop("LINES", None)
    # Not pty.fork(): forking a process with threads (zenoh's, pytest-timeout's) and running
    # Python in the child may deadlock it.  subprocess forks and execs in C, and setsid -c
    # makes the terminal the child's controlling terminal, so Ctrl-C reaches it as at a shell.
    fd, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
    try:
        proc = subprocess.Popen(
            ["setsid", "-c", *argv],
            stdin=slave,
            stdout=slave,
            stderr=slave,
            cwd=cwd,
            env=environment,
            close_fds=True,
        )
    finally:
        os.close(slave)
    term = Terminal(proc, fd)
    try:
        yield term
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()

"""Loopback ports for tests, free of collisions between parallel tests (pytest-xdist
workers) and between test runs of other checkouts on the same machine.

A port is taken from below the kernel's ephemeral range (so no outgoing connection of any
program is given it in the meantime) and claimed by a lock file held until the process ends
(so no other test process using this module takes it); it is handed out only if it can be
bound at that moment.
"""

from __future__ import annotations

import fcntl
import os
import random
import socket
import tempfile
from pathlib import Path
from typing import IO

FIRST, LAST = 20_000, 32_000
"""The range tried: below Linux's default ephemeral range (32768-60999)."""

_LOCKS = Path(tempfile.gettempdir()) / "sct-test-ports"
_held: list[IO[bytes]] = []
_rng = random.Random(os.getpid())


def _claim(port: int) -> bool:
    _LOCKS.mkdir(exist_ok=True)
    handle = (_LOCKS / f"{port}.lock").open("ab")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        return False
    _held.append(handle)  # kept open (and so locked) until this process ends
    return True


def _bindable(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_port() -> int:
    """A TCP port on 127.0.0.1 that no other test process was given and that is free now."""
    for _ in range(1000):
        port = _rng.randint(FIRST, LAST)
        if _bindable(port) and _claim(port):
            return port
    raise RuntimeError(f"no free loopback port in {FIRST}-{LAST} after 1000 tries")


def free_endpoint() -> str:
    """A zenoh endpoint on a port from :func:`free_port`."""
    return f"tcp/127.0.0.1:{free_port()}"

"""systemd's notify protocol, spoken by ``sct serve``: readiness, watchdog, stopping, status.

A unit with ``Type=notify`` gives the service ``$NOTIFY_SOCKET``, a Unix datagram socket (a
path, or an abstract-namespace name where it starts with ``@``); each notification is one
datagram of ``KEY=VALUE`` lines (sd_notify(3)).  :func:`notify` sends one; nothing happens
without ``$NOTIFY_SOCKET`` (a service started by hand).  With ``WatchdogSec=`` systemd sets
``$WATCHDOG_USEC`` and restarts a service that sends no ``WATCHDOG=1`` for that long:
:class:`Watchdog` sends it every half interval from a thread of its own, and only while the
check it is given (the service is alive) holds, so a hung or failed service is restarted.
"""

from __future__ import annotations

import contextlib
import os
import socket
import threading
from collections.abc import Callable, Mapping
from types import TracebackType

__all__ = ["Watchdog", "notify", "watchdog_interval"]


def _address(env: Mapping[str, str]) -> str | None:
    where = env.get("NOTIFY_SOCKET")
    if not where or where[0] not in "/@":
        return None  # unset, or a kind of socket (vsock) this does not speak
    return "\0" + where[1:] if where[0] == "@" else where


def notify(message: str, env: Mapping[str, str] | None = None) -> bool:
    """Send ``message`` (e.g. ``"READY=1\\nSTATUS=up"``) to ``$NOTIFY_SOCKET``; whether it
    was sent (False without the variable, or when the socket is gone)."""
    address = _address(os.environ if env is None else env)
    if address is None:
        return False
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
        try:
            sock.sendto(message.encode(), address)
        except OSError:
            return False
    return True


def watchdog_interval(env: Mapping[str, str] | None = None) -> float | None:
    """Seconds between two ``WATCHDOG=1``: half of ``$WATCHDOG_USEC``; None without it (or
    when ``$WATCHDOG_PID`` names another process)."""
    env = os.environ if env is None else env
    usec = env.get("WATCHDOG_USEC")
    pid = env.get("WATCHDOG_PID")
    if pid and pid != str(os.getpid()):
        return None
    try:
        value = int(usec) if usec else 0
    except ValueError:
        return None
    return value / 2e6 if value > 0 else None


class Watchdog:
    """A thread that sends ``WATCHDOG=1`` every ``interval`` seconds while ``alive()`` holds
    (module docstring); stops at :meth:`close` (or the end of its ``with``)."""

    def __init__(
        self,
        alive: Callable[[], bool],
        interval: float | None = None,
        env: Mapping[str, str] | None = None,
    ) -> None:
        self.alive = alive
        self.env = env
        self.interval = watchdog_interval(env) if interval is None else interval
        self.sent = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> Watchdog:
        if self.interval is not None:
            self._thread = threading.Thread(target=self._run, name="sct-watchdog", daemon=True)
            self._thread.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Stop the thread; safe to call twice."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join()

    def _run(self) -> None:
        assert self.interval is not None
        while not self._stop.is_set():
            healthy = False
            with contextlib.suppress(Exception):  # a check that fails is a service that is not
                healthy = bool(self.alive())
            if healthy and notify("WATCHDOG=1", self.env):
                self.sent += 1
            self._stop.wait(self.interval)

"""A TCP proxy in front of the PostgreSQL server that counts the client's round trips.

It forwards bytes both ways unchanged and reads the frontend's messages as they pass.  The
client waits for the server after a Sync (``S``, the end of an extended-protocol exchange or
of a pipeline) or a simple Query (``Q``), so their number is the number of round trips.  (A
Flush, ``H``, that psycopg sends while it waits for a Sync's answers is no trip of its own.)
"""

from __future__ import annotations

import selectors
import socket
import struct
import threading
from collections import Counter
from types import TracebackType

_UNTYPED = (80877103, 80877104)
"""SSLRequest and GSSENCRequest: untyped messages that precede the startup message."""
_WAITS = frozenset(b"SQ")


class Frontend:
    """Reads the client's byte stream as PostgreSQL frontend messages, counting their types."""

    def __init__(self) -> None:
        self.kinds: Counter[str] = Counter()
        self._buffer = b""
        self._started = False

    def feed(self, data: bytes) -> None:
        self._buffer += data
        while True:
            if not self._started:  # untyped: int32 length, int32 code
                if len(self._buffer) < 8:
                    return
                length, code = struct.unpack("!ii", self._buffer[:8])
                if len(self._buffer) < length:
                    return
                self._buffer = self._buffer[length:]
                self._started = code not in _UNTYPED
                continue
            if len(self._buffer) < 5:
                return
            (length,) = struct.unpack("!i", self._buffer[1:5])
            if len(self._buffer) < 1 + length:
                return
            self.kinds[chr(self._buffer[0])] += 1
            self._buffer = self._buffer[1 + length :]

    @property
    def waits(self) -> int:
        return sum(n for kind, n in self.kinds.items() if ord(kind) in _WAITS)


class CountingProxy:
    """Listens on a loopback port and forwards each connection to ``upstream``; ``waits()``
    is the round trips of every client so far."""

    def __init__(self, upstream: tuple[str, int]) -> None:
        self.upstream = upstream
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = int(self._listener.getsockname()[1])
        self._fronts: list[Frontend] = []
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="pg-proxy", daemon=True)

    def __enter__(self) -> CountingProxy:
        self._thread.start()
        return self

    def __exit__(
        self, _t: type[BaseException] | None, _e: BaseException | None, _tb: TracebackType | None
    ) -> None:
        self._closing.set()
        self._thread.join()
        self._listener.close()

    def waits(self) -> int:
        with self._lock:
            return sum(f.waits for f in self._fronts)

    def kinds(self) -> Counter[str]:
        with self._lock:
            return sum((f.kinds for f in self._fronts), Counter())

    def _serve(self) -> None:
        with selectors.DefaultSelector() as sel:
            sel.register(self._listener, selectors.EVENT_READ, None)
            pairs: dict[socket.socket, tuple[socket.socket, Frontend | None]] = {}
            while not self._closing.is_set():
                for key, _ in sel.select(0.05):
                    sock = key.fileobj
                    assert isinstance(sock, socket.socket)
                    if sock is self._listener:
                        client, _ = self._listener.accept()
                        server = socket.create_connection(self.upstream)
                        front = Frontend()
                        with self._lock:
                            self._fronts.append(front)
                        pairs[client] = (server, front)
                        pairs[server] = (client, None)
                        sel.register(client, selectors.EVENT_READ, None)
                        sel.register(server, selectors.EVENT_READ, None)
                        continue
                    if sock not in pairs:
                        continue  # closed with its other end in this round
                    other, counting = pairs[sock]
                    data = sock.recv(1 << 16)
                    if not data:
                        for end in (sock, other):
                            sel.unregister(end)
                            pairs.pop(end)
                            end.close()
                        continue
                    if counting is not None:
                        with self._lock:
                            counting.feed(data)
                    other.sendall(data)
            for end in pairs:
                end.close()

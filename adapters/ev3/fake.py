"""A fake EV3 brick on 127.0.0.1, for tests and demos without a robot.

:class:`FakeBrick` speaks the brick's WiFi side exactly as ``ev3-dc`` expects it (see
``shared/notes/ev3.md``): it sends the UDP beacon ``Serial-Number: ...\\r\\nPort: NNNN\\r\\n Name:
...\\r\\nProtocol: EV3\\r\\n`` to 127.0.0.1:3015 while no client is connected, takes the client's
UDP nudge on its own port, accepts a TCP connection there, checks the unlock message ``GET
/target?sn=<serial with colons>VMTP1.0\\nProtocol: EV3`` and answers ``Accept:EV340\\r\\n\\r\\n``;
then it executes direct commands (:mod:`sensorimotor.adapters.ev3.vm`) against a
:class:`~sensorimotor.adapters.ev3.physics.FakePusherBrick` and answers ``[len][counter][0x02 |
0x04] [global memory]``. The TCP transport of the robot file reaches it without the beacon.

Everything binds 127.0.0.1 only; the TCP port has four digits, because ``ev3-dc`` reads exactly
four from the beacon. The brick's clock runs ``time_scale`` times faster than the wall clock
(physics is advanced lazily, before each frame and each look at the state). One client at a
time, like the brick; :meth:`FakeBrick.drop` cuts it off (and with ``refuse=True`` turns every
later one away) for connection-loss tests. Use it in a ``with``: the threads and sockets are
closed on exit.
"""

from __future__ import annotations

import contextlib
import random
import secrets
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from sensorimotor.adapters.ev3 import bytecodes as bc
from sensorimotor.adapters.ev3.config import RobotConfig
from sensorimotor.adapters.ev3.physics import FakePusherBrick
from sensorimotor.adapters.ev3.trace import ReplayChannel, Trace, TraceMismatch
from sensorimotor.adapters.ev3.transport import BrickCommandError, BrickConnectionError
from sensorimotor.adapters.ev3.vm import BrickInfo, VMError, execute

__all__ = ["BEACON_PORT", "FakeBrick", "ReplayBrick"]

BEACON_PORT = 3015
"""Where ``ev3-dc`` listens for the brick's UDP beacon."""
_LOOPBACK = "127.0.0.1"
_POLL_S = 0.05


def _colon(serial: str) -> str:
    return ":".join(serial[i : i + 2] for i in range(0, len(serial), 2)).upper()


def _bind_pair(port: int | None) -> tuple[socket.socket, socket.socket, int]:
    """A TCP listener and a UDP socket on the same four-digit loopback port."""
    candidates = [port] if port is not None else random.sample(range(1024, 10000), 60)
    last: OSError | None = None
    for p in candidates:
        tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            tcp.bind((_LOOPBACK, p))
            udp.bind((_LOOPBACK, p))
        except OSError as exc:
            tcp.close()
            udp.close()
            last = exc
            continue
        tcp.listen(1)
        tcp.settimeout(_POLL_S)
        udp.settimeout(0.0)
        return tcp, udp, p
    raise OSError(f"no free four-digit port on {_LOOPBACK} for the fake brick: {last}")


class FakeBrick:
    """A threaded fake brick (see the module docstring).

    ``config`` is the robot file it pretends to be wired as (ports, wheel and arm geometry);
    ``time_scale``, ``seed`` and ``classes`` default to its ``[fake]`` table. ``wiring``
    overrides device types per port (``{"B": 30}``: the ultrasonic sensor plugged into B).
    ``on_place(label)`` is called when the simulated experimenter puts an object down.
    ``latency_s`` delays every reply (to try a slow link). ``beacon=False`` sends no beacon.
    """

    def __init__(
        self,
        config: RobotConfig | None = None,
        *,
        serial: str | None = None,
        name: str = "FakeEV3",
        port: int | None = None,
        beacon: bool = True,
        beacon_interval_s: float = 0.05,
        time_scale: float | None = None,
        seed: int | None = None,
        classes: Sequence[str] | None = None,
        wiring: dict[str, int | None] | None = None,
        on_place: Callable[[str], None] | None = None,
        latency_s: float = 0.0,
        place: bool = True,
    ) -> None:
        self.config = config if config is not None else RobotConfig()
        fake = self.config.fake
        self.serial = (serial or "0016" + secrets.token_hex(4)).upper()
        if len(self.serial) != 12 or not self.serial.isalnum():
            raise ValueError(f"serial {self.serial!r} must be 12 letters or digits")
        self.host = _colon(self.serial)
        self.time_scale = time_scale if time_scale is not None else fake.time_scale
        if self.time_scale <= 0:
            raise ValueError(f"time_scale must be > 0, got {self.time_scale}")
        self.body = FakePusherBrick(
            self.config,
            classes=classes,
            seed=seed if seed is not None else fake.seed,
            wiring=wiring,
            on_place=on_place,
            place=place,
        )
        self.info = BrickInfo(name=name, serial=self.serial)
        self.beacon = beacon
        self.beacon_interval_s = beacon_interval_s
        self.latency_s = latency_s
        self._want_port = port
        self.port = 0
        self.connections = 0
        """TCP connections accepted and unlocked."""
        self.rejected = 0
        self.nudges = 0
        """UDP nudges received (the client's answer to the beacon)."""
        self.beacons = 0
        self.frames = 0
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._refusing = threading.Event()
        self._client: socket.socket | None = None
        self._client_lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self._tcp: socket.socket | None = None
        self._udp: socket.socket | None = None
        self._t0 = 0.0
        self._wall = 0.0

    # -- lifecycle ----------------------------------------------------------------------
    def start(self) -> FakeBrick:
        if self._threads:
            return self
        self._tcp, self._udp, self.port = _bind_pair(self._want_port)
        self._t0 = time.monotonic()
        self._stop.clear()
        for target, label in ((self._serve, "serve"), (self._beacon_loop, "beacon")):
            thread = threading.Thread(target=target, name=f"fake-ev3-{label}", daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def close(self) -> None:
        """Stop the threads and close every socket; safe to call twice."""
        self._stop.set()
        self._cut_client()
        for thread in self._threads:
            thread.join(timeout=5.0)
        self._threads.clear()
        for sock in (self._tcp, self._udp):
            if sock is not None:
                sock.close()
        self._tcp = self._udp = None

    def __enter__(self) -> FakeBrick:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- for tests and demos ------------------------------------------------------------
    @property
    def address(self) -> str:
        return f"{_LOOPBACK}:{self.port}"

    def robot_config(self, transport: str = "tcp") -> RobotConfig:
        """The robot file pointed at this fake: ``tcp`` (direct) or ``wifi`` (beacon)."""
        if transport == "tcp":
            return self.config.with_brick(transport="tcp", host=self.host, address=self.address)
        if transport == "wifi":
            return self.config.with_brick(transport="wifi", host=self.host, address=None)
        raise ValueError(f"the fake brick speaks tcp or wifi, not {transport!r}")

    @contextmanager
    def state(self) -> Iterator[FakePusherBrick]:
        """The brick's body, advanced to now and locked while the block runs."""
        with self._lock:
            self._sync()
            yield self.body

    def drop(self, *, refuse: bool = False) -> None:
        """Cut the connected client off; with ``refuse``, turn every later one away too."""
        if refuse:
            self._refusing.set()
        self._cut_client()

    def allow(self) -> None:
        """Accept connections again after ``drop(refuse=True)``."""
        self._refusing.clear()

    @property
    def connected(self) -> bool:
        return self._client is not None

    # -- internals ----------------------------------------------------------------------
    def _sync(self) -> None:
        target = (time.monotonic() - self._t0) * self.time_scale
        if target > self.body.time:
            self.body.advance(target - self.body.time)

    def _cut_client(self) -> None:
        with self._client_lock:
            client = self._client
            if client is not None:
                with contextlib.suppress(OSError):
                    client.shutdown(socket.SHUT_RDWR)

    def _beacon_loop(self) -> None:
        assert self._udp is not None
        udp = self._udp
        message = (
            f"Serial-Number: {self.serial}\r\nPort: {self.port}\r\n"
            f"Name: {self.info.name}\r\nProtocol: EV3\r\n"
        ).encode()
        next_beacon = 0.0
        while not self._stop.is_set():
            with contextlib.suppress(BlockingIOError, OSError):
                while True:
                    udp.recvfrom(64)
                    self.nudges += 1
            now = time.monotonic()
            idle = self._client is None and not self._refusing.is_set()
            if self.beacon and idle and now >= next_beacon:
                with contextlib.suppress(OSError):
                    udp.sendto(message, (_LOOPBACK, BEACON_PORT))
                    self.beacons += 1
                next_beacon = now + self.beacon_interval_s
            self._stop.wait(min(_POLL_S, self.beacon_interval_s))

    def _serve(self) -> None:
        assert self._tcp is not None
        while not self._stop.is_set():
            try:
                conn, _ = self._tcp.accept()
            except (TimeoutError, BlockingIOError):
                continue
            except OSError:
                return
            with conn:
                if self._refusing.is_set():
                    self.rejected += 1
                    continue
                conn.settimeout(_POLL_S)
                with self._client_lock:
                    self._client = conn
                try:
                    if self._unlock(conn):
                        self.connections += 1
                        self._frames(conn)
                    else:
                        self.rejected += 1
                except OSError:
                    pass
                finally:
                    with self._client_lock:
                        self._client = None

    def _recv(self, conn: socket.socket, n: int) -> bytes | None:
        """Exactly ``n`` bytes, or None when the client or the fake went away."""
        data = b""
        while len(data) < n:
            if self._stop.is_set():
                return None
            try:
                chunk = conn.recv(n - len(data))
            except TimeoutError:
                continue
            if not chunk:
                return None
            data += chunk
        return data

    def _unlock(self, conn: socket.socket) -> bool:
        buffer = b""
        deadline = time.monotonic() + 5.0
        while b"Protocol: EV3" not in buffer:
            if self._stop.is_set() or time.monotonic() > deadline or len(buffer) > 1024:
                return False
            try:
                chunk = conn.recv(1024)
            except TimeoutError:
                continue
            if not chunk:
                return False
            buffer += chunk
        text = buffer.decode("utf-8", "replace")
        if not text.startswith("GET /target?sn=") or "VMTP1.0" not in text:
            return False
        serial = text[len("GET /target?sn=") : text.index("VMTP1.0")]
        if serial.upper() != self.host:
            return False
        conn.sendall(b"Accept:EV340\r\n\r\n")
        return True

    def _frames(self, conn: socket.socket) -> None:
        while not self._stop.is_set():
            head = self._recv(conn, 2)
            if head is None:
                return
            (length,) = struct.unpack("<H", head)
            body = self._recv(conn, length)
            if body is None or len(body) < 3:
                return
            self.frames += 1
            counter, kind = body[:2], body[2]
            if kind in (bc.SYSTEM_COMMAND_REPLY, bc.SYSTEM_COMMAND_NO_REPLY):
                if kind == bc.SYSTEM_COMMAND_REPLY:
                    cmd = body[3] if len(body) > 3 else 0
                    conn.sendall(
                        struct.pack("<H", 5) + counter + bytes((bc.SYSTEM_REPLY_ERROR, cmd, 0x0A))
                    )
                continue
            reply = self._execute(body)
            if self.latency_s:
                time.sleep(self.latency_s)
            if kind == bc.DIRECT_COMMAND_REPLY:
                conn.sendall(struct.pack("<H", len(reply) + 2) + counter + reply)

    def _wait(self, done: Callable[[], bool], limit_s: float) -> None:
        """opOutput_Ready: hold the reply (the lock is let go meanwhile) until ``done()``."""
        until = self.body.time + limit_s
        while not done() and self.body.time < until and not self._stop.is_set():
            self._lock.release()
            try:
                time.sleep(0.002)
            finally:
                self._lock.acquire()
            self._sync()

    def _execute(self, body: bytes) -> bytes:
        """Run one direct command; return the reply after the counter (type + memory)."""
        if len(body) < 5:
            return bytes((bc.DIRECT_REPLY_ERROR,))
        (header,) = struct.unpack("<H", body[3:5])
        global_mem, local_mem = header & 0x3FF, header >> 10
        with self._lock:
            self._sync()
            try:
                memory = execute(
                    body[5:],
                    global_mem,
                    self.body,
                    self.info,
                    local_mem=local_mem,
                    wait=self._wait,
                )
                status = bc.DIRECT_REPLY
            except VMError as exc:
                self.info.errors.append(str(exc))
                memory = bytes(global_mem)
                status = bc.DIRECT_REPLY_ERROR
        return bytes((status,)) + memory


class ReplayBrick(FakeBrick):
    """A fake brick that answers from a trace (:mod:`sensorimotor.adapters.ev3.trace`), not its
    physics.

    It speaks the same WiFi handshake and TCP as :class:`FakeBrick`, so ``ev3-dc``'s own client
    or the adapter can talk to it; each frame must be the next recorded one (else the brick's
    error reply, and :attr:`BrickInfo.errors` says how it differs); a recorded error is
    answered as an error, a recorded loss of the connection by cutting the client off.
    """

    def __init__(self, trace: Trace, **kwargs: Any) -> None:
        super().__init__(trace.robot, place=False, **kwargs)
        self.replay = ReplayChannel(trace)

    def _execute(self, body: bytes) -> bytes:
        (header,) = struct.unpack("<H", body[3:5])
        global_mem = header & 0x3FF
        with self._lock:
            try:
                memory = self.replay.send(body[5:], global_mem)
            except TraceMismatch as exc:
                self.info.errors.append(str(exc))
                return bytes((bc.DIRECT_REPLY_ERROR,)) + bytes(global_mem)
            except BrickCommandError:
                return bytes((bc.DIRECT_REPLY_ERROR,)) + bytes(global_mem)
            except BrickConnectionError:
                self.replay.reopen()
                self._cut_client()
                return bytes((bc.DIRECT_REPLY_ERROR,)) + bytes(global_mem)
        return bytes((bc.DIRECT_REPLY,)) + memory

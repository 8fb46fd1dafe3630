"""The link to the brick: a small set of direct-command frames over USB, Bluetooth, WiFi or TCP.

The only module of the project that imports ``ev3_dc`` (GPL; the optional extra
``sensorimotor[ev3]``).
Every operation the EV3 adapter needs is one direct command built here from ``ev3_dc``'s
``LCX``/``GVX`` parameter encoders, so the protocol surface the adapter depends on is explicit:

=================  ==========================================================================
frame              operations
=================  ==========================================================================
port types         opInput_Device GET_TYPEMODE on sensor ports 0..3 and motor ports 16..19
move               opOutput_Step_Speed (or _Step_Power) + opOutput_Start, one per motor port
stop               opOutput_Stop (all ports, or some), brake or coast
sample             opInput_Device READY_SI: the ultrasonic (cm) and every motor's tacho
                   (degrees), then opOutput_Test per motor (busy): one round trip per tick
battery            opUI_Read GET_VBATT + GET_LBATT
=================  ==========================================================================

Replies put 32-bit values first and bytes last in the global memory, as the firmware wants.
A step move of 0 degrees is never sent (the firmware may read zero steps as "no limit"), so
every move the adapter starts ends by itself, braked, even if the PC goes away.

Channels: ``usb``, ``bluetooth`` and ``wifi`` go through ``ev3_dc.EV3``'s public API only
(its constructor, ``send_direct_cmd``, ``host`` and the context exit; its WiFi connect waits
for the brick's UDP beacon on port 3015). Replies are waited for at most ``[brick]
timeout_s``: over WiFi and Bluetooth through the socket's own timeout
(:func:`socket_timeout`), over USB from a worker thread (ev3-dc reads USB without a
timeout). ``tcp`` opens the TCP connection itself to a known ``HOST:PORT`` (the same unlock
message and frames as WiFi, without the beacon: for a brick whose address is known, and for
the fake brick in tests).
"""

from __future__ import annotations

import contextlib
import math
import queue
import socket
import struct
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from sensorimotor.adapters.ev3.config import MOTOR_PORTS, SENSOR_PORTS, RobotConfig, split_address

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator

__all__ = [
    "EV3_LARGE_MOTOR",
    "EV3_MEDIUM_MOTOR",
    "EV3_ULTRASONIC",
    "BrickCommandError",
    "BrickConnectionError",
    "BrickError",
    "BrickTransport",
    "Channel",
    "MissingExtraError",
    "Sample",
    "TcpChannel",
    "WiringError",
    "load_ev3dc",
    "motor_mask",
    "motor_no",
    "open_channel",
    "sensor_no",
    "socket_timeout",
]

EV3_LARGE_MOTOR = 7
EV3_MEDIUM_MOTOR = 8
EV3_ULTRASONIC = 30
NO_DEVICE = 126
"""GET_TYPEMODE's type for an empty port (the firmware uses 125..127 for none/error)."""
MOTOR_TYPES = (EV3_LARGE_MOTOR, EV3_MEDIUM_MOTOR)
INSTALL_HINT = "install the ev3 extra: pip install 'sensorimotor[ev3]'"


class BrickError(RuntimeError):
    """Something went wrong between the PC and the brick."""


class BrickConnectionError(BrickError):
    """No connection could be made, or it was lost (no reply, closed, reset)."""


class BrickCommandError(BrickError):
    """The brick answered a direct command with an error."""


class WiringError(BrickError, ValueError):
    """A port holds something else than the robot file says."""


class MissingExtraError(ImportError):
    """``ev3_dc`` is not installed."""


def load_ev3dc() -> Any:
    """The ``ev3_dc`` module, or :class:`MissingExtraError` saying how to install it."""
    try:
        import ev3_dc
    except ImportError as exc:
        raise MissingExtraError(f"the EV3 transport needs ev3-dc ({exc}); {INSTALL_HINT}") from None
    return ev3_dc


def motor_mask(port: str) -> int:
    """Output bit of a motor port: A=1, B=2, C=4, D=8 (the NOS parameter)."""
    return 1 << MOTOR_PORTS.index(port)


def motor_no(port: str) -> int:
    """Input number of a motor port, as a sensor (tacho): A=16 .. D=19."""
    return 16 + MOTOR_PORTS.index(port)


def sensor_no(port: str) -> int:
    """Input number of a sensor port: 1=0 .. 4=3."""
    return SENSOR_PORTS.index(port)


@dataclass(frozen=True)
class Sample:
    """One combined read: the distance ahead and every motor's tacho and busy flag."""

    distance_cm: float
    """``math.inf``: no echo."""
    tachos: dict[str, float]
    """Degrees, by motor port letter."""
    busy: dict[str, bool]
    at: float
    """``time.monotonic()`` when the reply came."""


class Channel(Protocol):
    """Sends one direct command and returns the reply's global memory."""

    description: str

    def send(self, ops: bytes, global_mem: int = 0) -> bytes: ...

    def close(self) -> None: ...


# -- channels -----------------------------------------------------------------------------
LIBUSB_MISSING = "USB needs the libusb library, and pyusb found none ('No backend available')"
LIBUSB_INSTALL = (
    "install libusb (Debian/Ubuntu: sudo apt-get install libusb-1.0-0; Fedora: sudo dnf "
    "install libusbx; macOS: brew install libusb), then add the udev rule of docs/ev3.md"
)
LIBUSB_HINT = f"{LIBUSB_MISSING}: {LIBUSB_INSTALL}"


@contextlib.contextmanager
def socket_timeout(seconds: float) -> Iterator[None]:
    """Sockets made inside the block time out after ``seconds`` (Python's documented
    :func:`socket.setdefaulttimeout`, put back afterwards).

    ``ev3-dc`` makes its WiFi and Bluetooth socket inside ``EV3(...)`` and waits for replies
    on it without a timeout, and it exposes no socket or timeout setting; making the ``EV3``
    inside this block gives that socket one, so a silent brick raises ``TimeoutError`` (an
    ``OSError``) instead of hanging. ev3-dc's UDP beacon socket sets its own 10 s timeout.
    """
    before = socket.getdefaulttimeout()
    socket.setdefaulttimeout(seconds)
    try:
        yield
    finally:
        socket.setdefaulttimeout(before)


class _Deadline:
    """Runs calls on one daemon thread and waits at most ``timeout_s`` for each.

    For USB, where ev3-dc reads replies with pyusb's "no timeout": a call that does not return
    in time raises ``TimeoutError``; the thread stays blocked in the read, the connection is
    closed and never used again (a reconnect makes a new one).
    """

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self._jobs: queue.SimpleQueue[tuple[Callable[[], Any], queue.SimpleQueue[Any]] | None]
        self._jobs = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._work, name="ev3-usb", daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while (job := self._jobs.get()) is not None:
            call, answer = job
            try:
                answer.put((True, call()))
            except BaseException as exc:  # handed to the caller
                answer.put((False, exc))

    def call(self, fn: Callable[[], Any]) -> Any:
        answer: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._jobs.put((fn, answer))
        try:
            ok, value = answer.get(timeout=self.timeout_s)
        except queue.Empty:
            raise TimeoutError(f"no reply within {self.timeout_s} s") from None
        if not ok:
            raise value
        return value

    def close(self) -> None:
        self._jobs.put(None)


class _Ev3dcChannel:
    """USB, Bluetooth or WiFi through ``ev3_dc.EV3``'s public API; every frame asks for a
    reply (``sync_mode=SYNC``) within ``timeout_s`` (see :func:`socket_timeout`)."""

    def __init__(self, protocol: str, host: str | None, timeout_s: float) -> None:
        ev3_dc = load_ev3dc()
        from ev3_dc.exceptions import DirCmdError, NoEV3

        self._dir_error = DirCmdError
        self._sync = ev3_dc.SYNC
        self._deadline = _Deadline(timeout_s) if protocol == ev3_dc.USB else None
        self.description = f"{protocol} brick {host or '(first found)'}"
        try:
            with socket_timeout(timeout_s):
                self._ev3 = ev3_dc.EV3(protocol=protocol, host=host)
        except NoEV3 as exc:
            self._stop_deadline()
            raise BrickConnectionError(f"no EV3 brick found over {protocol}: {exc}") from None
        except (OSError, AssertionError, RuntimeError, ValueError, AttributeError) as exc:
            self._stop_deadline()
            if type(exc).__name__ == "NoBackendError" or "No backend available" in str(exc):
                raise BrickConnectionError(LIBUSB_HINT) from None
            message = f"could not connect to the {self.description}: {exc}"
            raise BrickConnectionError(message) from None
        self.description = f"{protocol} brick {self._ev3.host}"
        self._closed = False

    def _stop_deadline(self) -> None:
        if self._deadline is not None:
            self._deadline.close()

    def send(self, ops: bytes, global_mem: int = 0) -> bytes:
        if self._closed:
            raise BrickConnectionError(f"the connection to the {self.description} is closed")

        def exchange() -> bytes:
            reply = self._ev3.send_direct_cmd(ops, global_mem=global_mem, sync_mode=self._sync)
            return bytes(reply)

        try:
            return exchange() if self._deadline is None else self._deadline.call(exchange)
        except self._dir_error as exc:
            raise BrickCommandError(f"the {self.description} refused a command: {exc}") from None
        except (OSError, struct.error, ValueError, IndexError) as exc:
            # ev3-dc keeps its lock after a failed read: this connection cannot be used again
            self.close()
            raise BrickConnectionError(
                f"lost the connection to the {self.description}: {exc or type(exc).__name__}"
            ) from None

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop_deadline()
        with contextlib.suppress(Exception):
            self._ev3.__exit__(None, None, None)


class TcpChannel:
    """Direct commands over a TCP connection to a known address (WiFi without the beacon).

    The brick is nudged with one UDP byte to the same port, as ``ev3-dc`` does after the
    beacon, then unlocked with ``GET /target?sn=SERIAL VMTP1.0`` and its ``Accept:EV340``.
    """

    def __init__(self, address: str, serial: str, timeout_s: float) -> None:
        host, port = split_address(address)
        self.description = f"TCP brick {serial} at {address}"
        self._lock = threading.Lock()
        self._counter = 41
        self._closed = False
        with contextlib.suppress(OSError), socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
            u.sendto(b" ", (host, port))
        try:
            self._sock = socket.create_connection((host, port), timeout=timeout_s)
        except OSError as exc:
            message = f"could not connect to the {self.description}: {exc}"
            raise BrickConnectionError(message) from None
        try:
            unlock = f"GET /target?sn={serial}VMTP1.0\nProtocol: EV3"
            self._sock.sendall(unlock.encode())
            answer = self._recv_exact(16)
        except (OSError, BrickConnectionError) as exc:
            self.close()
            raise BrickConnectionError(
                f"the {self.description} did not unlock ({exc}); is [brick] host its serial?"
            ) from None
        if not answer.startswith(b"Accept:EV340"):
            self.close()
            raise BrickConnectionError(
                f"the {self.description} refused the connection (answered {answer!r}); "
                "is [brick] host its serial number?"
            )

    def _recv_exact(self, n: int) -> bytes:
        data = b""
        while len(data) < n:
            chunk = self._sock.recv(n - len(data))
            if not chunk:
                raise BrickConnectionError("the brick closed the connection")
            data += chunk
        return data

    def send(self, ops: bytes, global_mem: int = 0) -> bytes:
        with self._lock:
            if self._closed:
                raise BrickConnectionError(f"the connection to the {self.description} is closed")
            self._counter = self._counter % 65535 + 1
            frame = struct.pack("<HHBH", len(ops) + 5, self._counter, 0x00, global_mem) + ops
            try:
                self._sock.sendall(frame)
                while True:
                    (length,) = struct.unpack("<H", self._recv_exact(2))
                    body = self._recv_exact(length)
                    if struct.unpack("<H", body[:2])[0] == self._counter:
                        break  # a stray reply to an older frame is dropped
            except (OSError, BrickConnectionError, struct.error) as exc:
                self._close_locked()
                raise BrickConnectionError(
                    f"lost the connection to the {self.description}: {exc or type(exc).__name__}"
                ) from None
        if body[2] != 0x02:
            raise BrickCommandError(
                f"the {self.description} refused a command (reply type 0x{body[2]:02X})"
            )
        return body[3:]

    def _close_locked(self) -> None:
        if not self._closed:
            self._closed = True
            with contextlib.suppress(OSError):
                self._sock.close()

    def close(self) -> None:
        with self._lock:
            self._close_locked()


def open_channel(config: RobotConfig) -> Channel:
    """Open the channel the robot file's ``[brick]`` table names."""
    brick = config.brick
    if brick.transport == "tcp":
        assert brick.address is not None and brick.host is not None
        load_ev3dc()  # the frames are built with ev3-dc's encoders
        return TcpChannel(brick.address, brick.host, brick.timeout_s)
    ev3_dc = load_ev3dc()
    protocol = {"usb": ev3_dc.USB, "bluetooth": ev3_dc.BLUETOOTH, "wifi": ev3_dc.WIFI}
    return _Ev3dcChannel(protocol[brick.transport], brick.host, brick.timeout_s)


# -- the adapter's frames -------------------------------------------------------------------
class BrickTransport:
    """The adapter's frames over one channel; reconnects on request.

    ``channel_factory`` opens a channel (default: :func:`open_channel` of the robot file).
    """

    def __init__(
        self,
        config: RobotConfig,
        *,
        channel_factory: Callable[[RobotConfig], Channel] | None = None,
    ) -> None:
        self.config = config
        self._factory = channel_factory or open_channel
        self._channel: Channel | None = None
        self._ev3dc = load_ev3dc()
        ports = config.ports
        self.motors: tuple[str, ...] = ports.motors
        self.types: dict[str, int | None] = {}
        self._sample_ops: bytes | None = None
        self._description = f"{config.brick.transport} brick {config.brick.host or ''}".strip()
        self.frames = 0
        """Direct commands sent (all kinds)."""

    # -- connection -------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._channel is not None

    @property
    def description(self) -> str:
        """Which brick, over what (the last one connected, once there was one)."""
        return self._description

    def connect(self) -> None:
        """Open the channel and check the wiring against the robot file."""
        if self._channel is None:
            self._channel = self._factory(self.config)
            self._description = self._channel.description
        try:
            self.types = self.port_types()
            self.check_wiring()
        except BaseException:
            self.close()
            raise
        self._sample_ops = self._build_sample()

    def reconnect(self) -> None:
        """Close whatever is left of the channel and connect again."""
        self.close()
        self.connect()

    def close(self) -> None:
        channel, self._channel = self._channel, None
        if channel is not None:
            channel.close()

    def _send(self, ops: bytes, global_mem: int = 0) -> bytes:
        if self._channel is None:
            raise BrickConnectionError("not connected to the brick")
        self.frames += 1
        try:
            return self._channel.send(ops, global_mem)
        except BrickConnectionError:
            self.close()
            raise

    # -- frames -----------------------------------------------------------------------
    def port_types(self) -> dict[str, int | None]:
        """Device type on every port ("1".."4", "A".."D"); None where nothing is plugged in."""
        dc = self._ev3dc
        names = [*SENSOR_PORTS, *MOTOR_PORTS]
        numbers = [*range(4), *range(16, 20)]
        ops = b"".join(
            dc.opInput_Device + dc.GET_TYPEMODE + dc.LCX(0) + dc.LCX(no) + dc.GVX(2 * i)
            + dc.GVX(2 * i + 1)
            for i, no in enumerate(numbers)
        )  # fmt: skip
        reply = self._send(ops, 16)
        return {
            name: (None if reply[2 * i] >= 125 else int(reply[2 * i]))
            for i, name in enumerate(names)
        }

    def check_wiring(self) -> None:
        """Raise :class:`WiringError` naming the first port that holds the wrong device."""
        ports = self.config.ports
        roles = [*((p, "drive") for p in ports.drive)]
        roles += [(ports.left_arm, "left_arm"), (ports.right_arm, "right_arm")]
        for port, role in roles:
            found = self.types.get(port)
            if found not in MOTOR_TYPES:
                raise WiringError(
                    f"no motor on port {port} ({role}): the brick reports "
                    + ("nothing there" if found is None else f"type {found} there")
                    + " (a motor is type 7 or 8)"
                )
        found = self.types.get(ports.ultrasonic)
        if found != EV3_ULTRASONIC:
            raise WiringError(
                f"no EV3 ultrasonic sensor on port {ports.ultrasonic}: the brick reports "
                + ("nothing there" if found is None else f"type {found} there")
                + f" (the ultrasonic sensor is type {EV3_ULTRASONIC})"
            )

    def move(self, moves: dict[str, int], *, speed: int, power: bool, brake: bool) -> None:
        """Start relative step moves (degrees by motor port) at ``speed`` percent, together."""
        dc = self._ev3dc
        op = dc.opOutput_Step_Power if power else dc.opOutput_Step_Speed
        parts = []
        for port, degrees in moves.items():
            if degrees == 0:
                continue  # never a zero-step move (see the module docstring)
            mask = dc.LCX(motor_mask(port))
            signed = speed if degrees > 0 else -speed
            parts.append(
                op + dc.LCX(0) + mask + dc.LCX(signed) + dc.LCX(0) + dc.LCX(abs(degrees))
                + dc.LCX(0) + dc.LCX(1 if brake else 0)
                + dc.opOutput_Start + dc.LCX(0) + mask
            )  # fmt: skip
        if parts:
            self._send(b"".join(parts))

    def stop(self, ports: tuple[str, ...] | None = None, *, brake: bool = True) -> None:
        """Stop some motors, or all four ports."""
        dc = self._ev3dc
        mask = 15 if ports is None else sum(motor_mask(p) for p in set(ports))
        if mask:
            self._send(dc.opOutput_Stop + dc.LCX(0) + dc.LCX(mask) + dc.LCX(1 if brake else 0))

    def _build_sample(self) -> bytes:
        dc = self._ev3dc
        us = self.config.ports.ultrasonic
        ops = dc.opInput_Device + dc.READY_SI + dc.LCX(0) + dc.LCX(sensor_no(us))
        ops += dc.LCX(EV3_ULTRASONIC) + dc.LCX(0) + dc.LCX(1) + dc.GVX(0)
        n = len(self.motors)
        for i, port in enumerate(self.motors):
            kind = self.types.get(port) or 0
            ops += dc.opInput_Device + dc.READY_SI + dc.LCX(0) + dc.LCX(motor_no(port))
            ops += dc.LCX(kind) + dc.LCX(0) + dc.LCX(1) + dc.GVX(4 + 4 * i)
        for i, port in enumerate(self.motors):
            ops += dc.opOutput_Test + dc.LCX(0) + dc.LCX(motor_mask(port))
            ops += dc.GVX(4 + 4 * n + i)
        return bytes(ops)

    def sample(self) -> Sample:
        """One combined read (one round trip)."""
        if self._sample_ops is None:
            raise BrickConnectionError("not connected to the brick")
        n = len(self.motors)
        reply = self._send(self._sample_ops, 4 + 5 * n)
        values = struct.unpack(f"<{1 + n}f{n}B", reply[: 4 + 5 * n])
        distance = round(float(values[0]), 3)
        if not math.isfinite(distance) or distance >= self.config.sensor.no_echo_cm:
            distance = math.inf
        return Sample(
            distance_cm=max(0.0, distance),
            tachos={p: float(values[1 + i]) for i, p in enumerate(self.motors)},
            busy={p: bool(values[1 + n + i]) for i, p in enumerate(self.motors)},
            at=time.monotonic(),
        )

    def battery(self) -> tuple[float, int]:
        """(volts, percent)."""
        dc = self._ev3dc
        ops = dc.opUI_Read + dc.GET_VBATT + dc.GVX(0) + dc.opUI_Read + dc.GET_LBATT + dc.GVX(4)
        volts, percent = struct.unpack("<fB", self._send(ops, 5)[:5])
        return float(volts), int(percent)

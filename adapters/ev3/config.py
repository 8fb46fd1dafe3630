"""The robot file: which port drives what, the geometry, speeds and thresholds (TOML).

One file describes one LEGO pusher (Maye & Engel, ICRA 2011, section III-B, Fig. 1): how the PC
reaches the brick, which motor is the drive, which the left and the right arm, where the
ultrasonic sensor is plugged in, how far a little and a hard move go, how far an arm turns from
up to down, the sample rate of the distance profile, footnote 1's classifier thresholds, the
tolerance of the blocked-arm check and whether the III-B-3 rewards are given by the PC or by a
person. ``adapters/ev3/robot.example.toml`` documents every key; a key left out keeps the
default of the dataclasses below (the example and these defaults agree, a test checks it).

Errors are :class:`RobotConfigError` (a ``ValueError``) whose message names the file, the table
and the key, e.g. ``robot.toml: [ports] left_arm port 'E' is not one of A, B, C, D``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = [
    "MOTOR_PORTS",
    "SENSOR_PORTS",
    "TRANSPORTS",
    "ArmsConfig",
    "BrickConfig",
    "ClassifierConfig",
    "DriveConfig",
    "FakeConfig",
    "ObserverConfig",
    "PortsConfig",
    "RobotConfig",
    "RobotConfigError",
    "SensorConfig",
    "load_robot",
    "robot_file_text",
    "robot_from_dict",
    "robot_to_dict",
    "split_address",
]

MOTOR_PORTS: tuple[str, ...] = ("A", "B", "C", "D")
"""The brick's output (motor) ports."""
SENSOR_PORTS: tuple[str, ...] = ("1", "2", "3", "4")
"""The brick's input (sensor) ports."""
TRANSPORTS: tuple[str, ...] = ("usb", "bluetooth", "wifi", "tcp")
"""How the PC reaches the brick: the three of ``ev3-dc``, and plain TCP to a known address."""
MOVE_MODES: tuple[str, ...] = ("speed", "power")
"""``speed``: regulated step moves (opOutput_Step_Speed); ``power``: unregulated
(opOutput_Step_Power), which pushes no harder when an arm meets resistance."""
REWARD_SOURCES: tuple[str, ...] = ("rules", "person")


class RobotConfigError(ValueError):
    """A robot file that cannot be used; the message names the file, table and key."""


@dataclass(frozen=True)
class BrickConfig:
    """``[brick]``: how the PC reaches the brick."""

    transport: str = "usb"
    host: str | None = None
    """The brick's serial number (its Bluetooth MAC, ``00:16:53:42:2B:99``): required for
    Bluetooth and TCP; with USB or WiFi it picks one brick when several answer."""
    address: str | None = None
    """TCP only: ``HOST:PORT`` of a brick (or fake brick) whose address is known."""
    timeout_s: float = 5.0
    """How long to wait for a reply before the connection counts as lost."""
    reconnect_tries: int = 3
    reconnect_delay_s: float = 1.0


@dataclass(frozen=True)
class PortsConfig:
    """``[ports]``: what is plugged in where."""

    drive: tuple[str, ...] = ("B", "C")
    """One or two large motors that move the robot along its line."""
    left_arm: str = "A"
    right_arm: str = "D"
    ultrasonic: str = "1"

    @property
    def motors(self) -> tuple[str, ...]:
        """Every motor port in use: drive, left arm, right arm."""
        return (*self.drive, self.left_arm, self.right_arm)


@dataclass(frozen=True)
class DriveConfig:
    """``[drive]``: the locomotion actions (little/hard left/right)."""

    wheel_diameter_cm: float = 5.6
    gear_ratio: float = 1.0
    """Motor degrees per wheel degree (gears between motor and wheel)."""
    polarity: tuple[int, ...] = (1, 1)
    """Per drive motor: +1 if positive motor degrees move the robot to its right, else -1."""
    little_cm: float = 2.0
    hard_cm: float = 5.0
    speed: int = 30
    """Percent of full speed (or power, with ``mode = "power"``), 1..100."""
    mode: str = "speed"
    brake: bool = True
    timeout_s: float = 3.0
    """A move still busy after this long is stopped (and the step reports ``timed_out``)."""

    @property
    def cm_per_degree(self) -> float:
        return math.pi * self.wheel_diameter_cm / 360.0 / self.gear_ratio

    def degrees(self, cm: float) -> int:
        """Motor degrees for a move of ``cm`` (at least 1)."""
        return max(1, round(cm / self.cm_per_degree))


@dataclass(frozen=True)
class ArmsConfig:
    """``[arms]``: the arm actions and the blocked-arm check (the paper's penalty)."""

    down_deg: int = 90
    """Motor degrees from up to down."""
    left_polarity: int = 1
    """+1 if positive degrees lower the left arm, else -1."""
    right_polarity: int = -1
    speed: int = 20
    mode: str = "power"
    brake: bool = True
    tolerance_deg: float = 10.0
    """A lowered arm that ends farther than this from its commanded angle is blocked."""
    stall_ticks: int = 4
    """An arm whose tacho moves less than ``stall_deg`` for this many samples in a row while
    the motor is busy is blocked (it rests on the object)."""
    stall_deg: float = 1.0
    timeout_s: float = 3.0


@dataclass(frozen=True)
class SensorConfig:
    """``[sensor]``: the ultrasonic distance profile recorded during each movement."""

    sample_hz: float = 25.0
    """Samples per second; each sample is one combined read (distance, tachos, busy flags)."""
    min_samples: int = 5
    """At least this many samples per action (a move that ends sooner is sampled standing)."""
    still_samples: int = 5
    """Samples of the profile of ``reset`` and of an impossible action (standing still)."""
    no_echo_cm: float = 255.0
    """Readings at or above this are "no echo" (the EV3 sensor reports 255 cm then)."""


@dataclass(frozen=True)
class ClassifierConfig:
    """``[classifier]``: footnote 1's thresholds (see :mod:`sensorimotor.adapters.profile`)."""

    variance_threshold: float = 0.2
    """cm²: a profile whose variance is larger is an uneven surface."""
    edge: int = 1
    """Shortest run of no-echo samples at the start (end) that counts as getting (losing) sight."""


@dataclass(frozen=True)
class ObserverConfig:
    """``[observer]``: who gives the rewards of III-B-3."""

    rewards: str = "rules"
    """``rules``: the PC gives them from the arm state and the action (the paper's simulated
    observer, :class:`sensorimotor.adapters.pusher_task.PusherObserver`); ``person``: a person does,
    over the bus. The blocked-arm penalty is the robot's own (proprioceptive) and always on."""
    object: str | None = None
    """The object the experimenter put in front (e.g. ``can``); the rules need it."""


@dataclass(frozen=True)
class FakeConfig:
    """``[fake]``: used only by ``--fake`` (the fake brick backed by the pusher's physics)."""

    time_scale: float = 1.0
    """Brick seconds per wall-clock second (> 1 runs the fake faster than a robot)."""
    classes: tuple[str, ...] = ("can", "box")
    seed: int = 0


@dataclass(frozen=True)
class RobotConfig:
    """One robot file (see the module docstring)."""

    brick: BrickConfig = field(default_factory=BrickConfig)
    ports: PortsConfig = field(default_factory=PortsConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)
    arms: ArmsConfig = field(default_factory=ArmsConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    classifier: ClassifierConfig = field(default_factory=ClassifierConfig)
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    fake: FakeConfig = field(default_factory=FakeConfig)
    source: str = "robot file"
    """Where it was read from (for messages)."""

    def with_brick(self, **changes: Any) -> RobotConfig:
        """A copy with other ``[brick]`` settings (e.g. pointing at a fake brick)."""
        return replace(self, brick=replace(self.brick, **changes))


_TABLES: dict[str, type] = {
    "brick": BrickConfig,
    "ports": PortsConfig,
    "drive": DriveConfig,
    "arms": ArmsConfig,
    "sensor": SensorConfig,
    "classifier": ClassifierConfig,
    "observer": ObserverConfig,
    "fake": FakeConfig,
}


class _Reader:
    """Reads one table, with messages naming the file, table and key."""

    def __init__(self, source: str, table: str, data: dict[str, Any], known: set[str]) -> None:
        self.where = f"{source}: [{table}]"
        self.data = data
        unknown = sorted(set(data) - known)
        if unknown:
            raise RobotConfigError(
                f"{self.where} unknown key {unknown[0]!r}; known: {', '.join(sorted(known))}"
            )

    def fail(self, key: str, message: str) -> RobotConfigError:
        return RobotConfigError(f"{self.where} {key} {message}")

    def number(self, key: str, default: float, *, positive: bool = True) -> float:
        value = self.data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
            raise self.fail(key, f"must be a number, got {value!r}")
        if positive and not value > 0:
            raise self.fail(key, f"must be > 0, got {value!r}")
        if not positive and value < 0:
            raise self.fail(key, f"must be >= 0, got {value!r}")
        return float(value)

    def integer(self, key: str, default: int, low: int, high: int | None = None) -> int:
        value = self.data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be an integer, got {value!r}")
        if value < low or (high is not None and value > high):
            allowed = f">= {low}" if high is None else f"in {low}..{high}"
            raise self.fail(key, f"must be {allowed}, got {value}")
        return value

    def flag(self, key: str, default: bool) -> bool:
        value = self.data.get(key, default)
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {value!r}")
        return value

    def text(self, key: str, default: str | None, choices: tuple[str, ...] = ()) -> str | None:
        value = self.data.get(key, default)
        if value is None:
            return None
        if not isinstance(value, str) or not value:
            raise self.fail(key, f"must be a non-empty string, got {value!r}")
        if choices and value.lower() not in choices:
            raise self.fail(key, f"{value!r} is not one of {', '.join(choices)}")
        return value.lower() if choices else value

    def polarity(self, key: str, default: int) -> int:
        value = self.data.get(key, default)
        if isinstance(value, bool) or value not in (1, -1):
            raise self.fail(key, f"must be 1 or -1, got {value!r}")
        return int(value)

    def port(self, key: str, value: object, allowed: tuple[str, ...]) -> str:
        name = str(value).upper() if isinstance(value, str | int) else None
        if isinstance(value, bool) or name not in allowed:
            raise self.fail(key, f"port {value!r} is not one of {', '.join(allowed)}")
        assert name is not None
        return name


def _brick(r: _Reader) -> BrickConfig:
    d = BrickConfig()
    transport = r.text("transport", d.transport, TRANSPORTS)
    assert transport is not None
    host = r.text("host", d.host)
    address = r.text("address", d.address)
    if transport == "bluetooth" and host is None:
        raise r.fail("host", "is required with transport = 'bluetooth' (the brick's MAC)")
    if transport == "tcp":
        if address is None:
            raise r.fail("address", "is required with transport = 'tcp' (HOST:PORT)")
        if host is None:
            raise r.fail("host", "is required with transport = 'tcp' (the brick's serial)")
        _split_address(address, r)
    elif address is not None:
        raise r.fail("address", f"is only used with transport = 'tcp', not {transport!r}")
    return BrickConfig(
        transport=transport,
        host=host.upper() if host else None,
        address=address,
        timeout_s=r.number("timeout_s", d.timeout_s),
        reconnect_tries=r.integer("reconnect_tries", d.reconnect_tries, 0),
        reconnect_delay_s=r.number("reconnect_delay_s", d.reconnect_delay_s, positive=False),
    )


def _split_address(address: str, r: _Reader | None = None) -> tuple[str, int]:
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        message = f"{address!r} is not HOST:PORT (e.g. 192.168.1.7:5555)"
        raise r.fail("address", message) if r else RobotConfigError(message)
    return host, int(port)


def _ports(r: _Reader) -> PortsConfig:
    d = PortsConfig()
    drive_value = r.data.get("drive", list(d.drive))
    if isinstance(drive_value, str):
        drive_value = [drive_value]
    if not isinstance(drive_value, list) or not 1 <= len(drive_value) <= 2:
        raise r.fail("drive", f"must name one or two motor ports, got {drive_value!r}")
    drive = tuple(r.port("drive", p, MOTOR_PORTS) for p in drive_value)
    ports = PortsConfig(
        drive=drive,
        left_arm=r.port("left_arm", r.data.get("left_arm", d.left_arm), MOTOR_PORTS),
        right_arm=r.port("right_arm", r.data.get("right_arm", d.right_arm), MOTOR_PORTS),
        ultrasonic=r.port("ultrasonic", r.data.get("ultrasonic", d.ultrasonic), SENSOR_PORTS),
    )
    roles = [*(("drive", p) for p in drive), ("left_arm", ports.left_arm)]
    roles.append(("right_arm", ports.right_arm))
    seen: dict[str, str] = {}
    for role, port in roles:
        if port in seen:
            raise r.fail(role, f"port {port} is already used by {seen[port]}")
        seen[port] = role
    return ports


def _move_common(r: _Reader, speed: int, mode: str) -> tuple[int, str]:
    chosen = r.text("mode", mode, MOVE_MODES)
    assert chosen is not None
    return r.integer("speed", speed, 1, 100), chosen


def _drive(r: _Reader, n_drive: int) -> DriveConfig:
    d = DriveConfig()
    polarity_value = r.data.get("polarity", list(d.polarity[:n_drive]))
    if isinstance(polarity_value, int) and not isinstance(polarity_value, bool):
        polarity_value = [polarity_value]
    if not isinstance(polarity_value, list) or len(polarity_value) != n_drive:
        raise r.fail("polarity", f"must hold one 1 or -1 per drive motor ({n_drive})")
    polarity = []
    for value in polarity_value:
        if isinstance(value, bool) or value not in (1, -1):
            raise r.fail("polarity", f"values must be 1 or -1, got {value!r}")
        polarity.append(int(value))
    little = r.number("little_cm", d.little_cm)
    hard = r.number("hard_cm", d.hard_cm)
    if little > hard:
        raise r.fail("little_cm", f"({little}) must not be larger than hard_cm ({hard})")
    speed, mode = _move_common(r, d.speed, d.mode)
    return DriveConfig(
        wheel_diameter_cm=r.number("wheel_diameter_cm", d.wheel_diameter_cm),
        gear_ratio=r.number("gear_ratio", d.gear_ratio),
        polarity=tuple(polarity),
        little_cm=little,
        hard_cm=hard,
        speed=speed,
        mode=mode,
        brake=r.flag("brake", d.brake),
        timeout_s=r.number("timeout_s", d.timeout_s),
    )


def _arms(r: _Reader) -> ArmsConfig:
    d = ArmsConfig()
    speed, mode = _move_common(r, d.speed, d.mode)
    arms = ArmsConfig(
        down_deg=r.integer("down_deg", d.down_deg, 1, 3600),
        left_polarity=r.polarity("left_polarity", d.left_polarity),
        right_polarity=r.polarity("right_polarity", d.right_polarity),
        speed=speed,
        mode=mode,
        brake=r.flag("brake", d.brake),
        tolerance_deg=r.number("tolerance_deg", d.tolerance_deg),
        stall_ticks=r.integer("stall_ticks", d.stall_ticks, 1),
        stall_deg=r.number("stall_deg", d.stall_deg, positive=False),
        timeout_s=r.number("timeout_s", d.timeout_s),
    )
    if arms.tolerance_deg >= arms.down_deg:
        raise r.fail(
            "tolerance_deg",
            f"({arms.tolerance_deg}) must be smaller than down_deg ({arms.down_deg})",
        )
    return arms


def _sensor(r: _Reader) -> SensorConfig:
    d = SensorConfig()
    return SensorConfig(
        sample_hz=r.number("sample_hz", d.sample_hz),
        min_samples=r.integer("min_samples", d.min_samples, 1),
        still_samples=r.integer("still_samples", d.still_samples, 1),
        no_echo_cm=r.number("no_echo_cm", d.no_echo_cm),
    )


def _classifier(r: _Reader) -> ClassifierConfig:
    d = ClassifierConfig()
    return ClassifierConfig(
        variance_threshold=r.number("variance_threshold", d.variance_threshold, positive=False),
        edge=r.integer("edge", d.edge, 1),
    )


def _observer(r: _Reader) -> ObserverConfig:
    d = ObserverConfig()
    rewards = r.text("rewards", d.rewards, REWARD_SOURCES)
    assert rewards is not None
    return ObserverConfig(rewards=rewards, object=r.text("object", d.object))


def _fake(r: _Reader) -> FakeConfig:
    d = FakeConfig()
    classes = r.data.get("classes", list(d.classes))
    if (
        not isinstance(classes, list)
        or not classes
        or not all(isinstance(c, str) and c for c in classes)
    ):
        raise r.fail("classes", f"must be a non-empty list of object labels, got {classes!r}")
    seed = r.data.get("seed", d.seed)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise r.fail("seed", f"must be an integer, got {seed!r}")
    return FakeConfig(
        time_scale=r.number("time_scale", d.time_scale), classes=tuple(classes), seed=seed
    )


def robot_from_dict(data: dict[str, Any], source: str = "robot file") -> RobotConfig:
    """Build a :class:`RobotConfig` from parsed TOML (tables as dicts); missing keys default."""
    unknown = sorted(set(data) - set(_TABLES))
    if unknown:
        raise RobotConfigError(
            f"{source}: unknown table [{unknown[0]}]; known: {', '.join(f'[{t}]' for t in _TABLES)}"
        )
    tables: dict[str, dict[str, Any]] = {}
    for name in _TABLES:
        value = data.get(name, {})
        if not isinstance(value, dict):
            raise RobotConfigError(f"{source}: [{name}] must be a table, got {value!r}")
        tables[name] = value

    def reader(name: str) -> _Reader:
        known = {f.name for f in fields(_TABLES[name])}
        return _Reader(source, name, tables[name], known)

    ports = _ports(reader("ports"))
    return RobotConfig(
        brick=_brick(reader("brick")),
        ports=ports,
        drive=_drive(reader("drive"), len(ports.drive)),
        arms=_arms(reader("arms")),
        sensor=_sensor(reader("sensor")),
        classifier=_classifier(reader("classifier")),
        observer=_observer(reader("observer")),
        fake=_fake(reader("fake")),
        source=source,
    )


def robot_to_dict(config: RobotConfig) -> dict[str, dict[str, Any]]:
    """The tables of a robot file for ``config`` (what :func:`robot_from_dict` reads back);
    keys whose value is None are left out, as TOML has no null."""
    tables: dict[str, dict[str, Any]] = {}
    for name in _TABLES:
        table = getattr(config, name)
        tables[name] = {
            f.name: list(value) if isinstance(value, tuple) else value
            for f in fields(table)
            if (value := getattr(table, f.name)) is not None
        }
    return tables


def load_robot(path: str | Path) -> RobotConfig:
    """Read a robot file (TOML); errors name the file, table and key."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise RobotConfigError(f"robot file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise RobotConfigError(f"robot file {str(path)!r} is not valid TOML: {exc}") from None
    return robot_from_dict(data, source=path.name)


def split_address(address: str) -> tuple[str, int]:
    """``HOST:PORT`` as (host, port)."""
    return _split_address(address)


EXAMPLE = "robot.example.toml"
"""The commented robot file shipped with the package (every key, with its default)."""

_BRICK_TABLES: dict[str, str] = {
    "usb": """[brick]
# How the PC reaches the brick: "usb" here; "bluetooth", "wifi" or "tcp" are the others.
# USB needs the libusb library (Debian/Ubuntu: sudo apt-get install libusb-1.0-0) and, on
# Linux, the udev rule of docs/ev3.md that lets you open the brick (vendor 0694, product 0005).
transport = "usb"
# The brick's serial number = its Bluetooth MAC, as on the brick's "Brick Info" screen; with
# usb it only picks one brick when several are plugged in.
{host}
""",
    "bluetooth": """[brick]
# How the PC reaches the brick: "bluetooth" here; "usb", "wifi" or "tcp" are the others.
# Switch Bluetooth on on the brick, make it visible, and pair it from the PC first
# (bluetoothctl: scan on, pair MAC; confirm the passkey on the brick). Python needs
# socket.AF_BLUETOOTH (Debian's and Ubuntu's python3 have it).
transport = "bluetooth"
# Required: the brick's MAC, as on the brick's "Brick Info" screen.
{host}
""",
    "wifi": """[brick]
# How the PC reaches the brick: "wifi" here; "usb", "bluetooth" or "tcp" are the others.
# The brick needs a WiFi dongle on the PC's network (brick menu: WiFi); it announces itself
# with a UDP beacon on port 3015, which a firewall must let in.
transport = "wifi"
# The brick's serial number = its Bluetooth MAC; picks one brick when several answer.
{host}
""",
    "tcp": """[brick]
# How the PC reaches the brick: "tcp" here (the WiFi protocol to a known address, without
# the UDP beacon); "usb", "bluetooth" or "wifi" are the others.
transport = "tcp"
# Required: the brick's serial number = its Bluetooth MAC, as on its "Brick Info" screen.
{host}
# Required: HOST:PORT of the brick (its UDP beacon names the port, usually 5555).
{address}
""",
}


def robot_file_text(transport: str, *, host: str | None = None, address: str | None = None) -> str:
    """A commented robot file for ``transport`` (the shipped example with its ``[brick]``
    table written for that transport); ``host``/``address`` fill in those keys, else they
    stay commented out (a required one then names itself when the file is loaded)."""
    if transport not in _BRICK_TABLES:
        raise RobotConfigError(f"transport {transport!r} is not one of {', '.join(TRANSPORTS)}")
    resource = resources.files("sensorimotor.adapters.ev3").joinpath(EXAMPLE)
    example = resource.read_text(encoding="utf-8")
    start = example.index("[brick]\n")
    end = example.index("timeout_s", start)
    table = _BRICK_TABLES[transport].format(
        host=f'host = "{host}"' if host else '# host = "00:16:53:42:2B:99"',
        address=f'address = "{address}"' if address else '# address = "192.168.1.7:5555"',
    )
    head = (
        f"# Written by `sct ev3 init --transport {transport}`; check it with\n"
        "# `sct ev3 check --robot THIS_FILE` (docs/ev3.md: the hardware checklist).\n"
    )
    return head + example[:start] + table + example[end:]

"""``sct ev3 check``: is the robot wired as its robot file says?

Connects, lists what the brick reports on every port (a wrong or empty port is named), reads
the battery and a few ultrasonic distances, and moves each motor a little there and back,
saying how far its tacho went. Nothing is learned and nothing goes on the bus.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from sensorimotor.adapters.ev3.config import MOTOR_PORTS, SENSOR_PORTS, RobotConfig
from sensorimotor.adapters.ev3.transport import BrickError, BrickTransport, WiringError

__all__ = ["CheckReport", "check_robot"]

_TYPE_NAMES = {7: "large motor", 8: "medium motor", 30: "EV3 ultrasonic sensor"}


@dataclass
class CheckReport:
    """The lines printed, and whether everything was as the robot file says."""

    lines: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def _roles(config: RobotConfig) -> dict[str, str]:
    p = config.ports
    roles = {port: f"drive {i + 1}" for i, port in enumerate(p.drive)}
    roles[p.left_arm] = "left arm"
    roles[p.right_arm] = "right arm"
    roles[p.ultrasonic] = "ultrasonic"
    return roles


def check_robot(
    config: RobotConfig,
    *,
    transport: BrickTransport | None = None,
    degrees: int = 30,
    say: Callable[[str], None] = lambda _line: None,
) -> CheckReport:
    """Run the wiring check; each line goes to ``say`` as it is found, and into the report."""
    report = CheckReport()

    def line(text: str, problem: bool = False) -> None:
        report.lines.append(text)
        say(text)
        if problem:
            report.problems.append(text)

    link = transport if transport is not None else BrickTransport(config)
    try:
        try:
            link.connect()
        except WiringError as exc:
            line(f"wiring: {exc}", problem=True)
        line(f"connected: {link.description}")
        roles = _roles(config)
        types = link.types or link.port_types()
        for port in (*SENSOR_PORTS, *MOTOR_PORTS):
            kind = types.get(port)
            found = "nothing" if kind is None else _TYPE_NAMES.get(kind, f"type {kind}")
            line(f"port {port}: {found}" + (f"  ({roles[port]})" if port in roles else ""))
        if report.problems:
            return report
        volts, percent = link.battery()
        line(f"battery: {volts:.2f} V, {percent} %", problem=volts < 6.5)
        readings = []
        for _ in range(5):
            readings.append(link.sample().distance_cm)
            time.sleep(1.0 / config.sensor.sample_hz)
        shown = ", ".join("no echo" if math.isinf(d) else f"{d:.1f}" for d in readings)
        line(f"ultrasonic (port {config.ports.ultrasonic}): {shown} cm")
        for port in config.ports.motors:
            _wiggle(link, config, port, roles[port], degrees, line)
    except BrickError as exc:
        line(f"brick: {exc}", problem=True)
    finally:
        with contextlib.suppress(BrickError):
            if link.connected:
                link.stop()
        link.close()
    return report


def _wiggle(
    link: BrickTransport,
    config: RobotConfig,
    port: str,
    role: str,
    degrees: int,
    line: Callable[[str, bool], None],
) -> None:
    """Turn one motor ``degrees`` forward and back; report how far its tacho went."""
    speed = config.arms.speed if "arm" in role else config.drive.speed
    before = link.sample().tachos[port]
    moved = []
    for sign in (1, -1):
        link.move({port: sign * degrees}, speed=speed, power=False, brake=True)
        deadline = time.monotonic() + max(config.drive.timeout_s, config.arms.timeout_s)
        time.sleep(0.05)
        while (sample := link.sample()).busy[port] and time.monotonic() < deadline:
            time.sleep(1.0 / config.sensor.sample_hz)
        link.stop((port,))
        moved.append(sample.tachos[port])
    forward = moved[0] - before
    ok = abs(forward - degrees) <= config.arms.tolerance_deg
    text = (
        f"motor {port} ({role}): turned {round(forward):+d} of +{degrees} degrees and back to "
        f"{round(moved[1] - before):+d}"
    )
    if not ok:
        text += " - not as commanded: check the cable, and that nothing holds the motor"
    line(text, not ok)

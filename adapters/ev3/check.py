"""``sct ev3 check``: a first contact with the robot, step by step, saying what to fix.

The steps (the hardware checklist of docs/ev3.md, in the same order):

1. **connect** over the robot file's transport;
2. **ports**: what the brick reports on every port, next to the role the robot file gives it;
3. **battery**: volts and percent (below 6.5 V motors get weak);
4. **ultrasonic**: five distances (no echo at all is only a warning: put an object 15-20 cm in
   front of the sensor to see it read);
5. **motors**: each motor turned a little (the drive forward, an arm towards down) and back,
   its tacho read back each time;
6. **arms**: each arm lowered and raised as a learning run does it (the stall watch of
   :class:`~sensorimotor.adapters.ev3.robot.EV3PusherWorld`): it must reach down, or, for the arm
   named by ``blocked``, stop short on what is under it and be raised again (the paper's penalty).

Every line is printed once as it is found; a problem is marked and followed by one ``fix:``
line. Nothing is learned and nothing goes on the bus.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from sensorimotor.adapters.ev3.config import MOTOR_PORTS, SENSOR_PORTS, RobotConfig
from sensorimotor.adapters.ev3.robot import EV3PusherWorld
from sensorimotor.adapters.ev3.transport import (
    LIBUSB_HINT,
    LIBUSB_INSTALL,
    LIBUSB_MISSING,
    BrickConnectionError,
    BrickError,
    BrickTransport,
    WiringError,
)
from sensorimotor.adapters.pusher_task import ARM_STATES

__all__ = ["PROBLEM", "CheckReport", "check_robot"]

PROBLEM = "✗"
"""Marks a line that says what is wrong; the next line says what to do."""
_TYPE_NAMES = {7: "large motor", 8: "medium motor", 30: "EV3 ultrasonic sensor"}
_CONNECT_FIX = {
    "usb": "plug the brick in with its USB cable and switch it on; on Linux give your user "
    "access (the udev rule of docs/ev3.md, USB)",
    "bluetooth": "switch Bluetooth on on the brick and make it visible, pair it from the PC, "
    "and check that [brick] host is the MAC on the brick's Brick Info screen",
    "wifi": "connect the brick's WiFi dongle to the PC's network (brick menu: WiFi); a "
    "firewall must let UDP 3015 in, and no other program may listen there",
    "tcp": "check [brick] address (HOST:PORT) and that [brick] host is the brick's serial",
}


@dataclass
class CheckReport:
    """The lines printed, and the problems with what to do about each."""

    lines: list[str] = field(default_factory=list)
    problems: list[tuple[str, str]] = field(default_factory=list)
    """(what is wrong, what to do)."""
    warnings: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems


class _Say:
    def __init__(self, report: CheckReport, say: Callable[[str], None]) -> None:
        self.report = report
        self.say = say

    def line(self, text: str) -> None:
        self.report.lines.append(text)
        self.say(text)

    def problem(self, text: str, fix: str) -> None:
        self.line(f"{PROBLEM} {text}")
        self.line(f"  fix: {fix}")
        self.report.problems.append((text, fix))

    def warning(self, text: str) -> None:
        self.line(f"! {text}")
        self.report.warnings += 1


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
    blocked: str | None = None,
    put_under: Callable[[str], None] | None = None,
    say: Callable[[str], None] = lambda _line: None,
) -> CheckReport:
    """Walk through the steps of the module docstring; each line goes to ``say`` once.

    ``blocked``: "left" or "right", the arm that has something under it (the check expects
    its blocked stop); ``put_under(side)`` is called just before that arm is lowered (the
    fake brick puts an object there; on a robot a person does it beforehand).
    """
    report = CheckReport()
    out = _Say(report, say)
    link = transport if transport is not None else BrickTransport(config)
    roles = _roles(config)
    try:
        try:
            link.connect()
        except WiringError as exc:
            out.line(f"connected: {link.description}")
            _ports(out, link.types, roles)
            out.problem(
                f"wiring: {exc}",
                "plug each device in as the table above says, or change [ports] in the "
                "robot file to where they are",
            )
            return report
        except BrickConnectionError as exc:
            if str(exc) == LIBUSB_HINT:
                out.problem(f"connect: {LIBUSB_MISSING}", LIBUSB_INSTALL)
            else:
                out.problem(f"connect: {exc}", _CONNECT_FIX[config.brick.transport])
            return report
        out.line(f"connected: {link.description}")
        _ports(out, link.types, roles)
        _battery(out, link)
        _ultrasonic(out, link, config)
        for port in config.ports.motors:
            _turn(out, link, config, port, roles[port], degrees)
        if not report.problems:
            _arms(out, link, config, blocked, put_under)
    except BrickError as exc:
        out.problem(f"brick: {exc}", _CONNECT_FIX[config.brick.transport])
    finally:
        with contextlib.suppress(BrickError):
            if link.connected:
                link.stop()
        link.close()
    return report


def _ports(out: _Say, types: dict[str, int | None], roles: dict[str, str]) -> None:
    for port in (*SENSOR_PORTS, *MOTOR_PORTS):
        kind = types.get(port)
        found = "nothing" if kind is None else _TYPE_NAMES.get(kind, f"type {kind}")
        out.line(f"port {port}: {found}" + (f"  ({roles[port]})" if port in roles else ""))


def _battery(out: _Say, link: BrickTransport) -> None:
    volts, percent = link.battery()
    text = f"battery: {volts:.2f} V, {percent} %"
    if volts < 6.5:
        out.problem(text, "charge the battery (or put in fresh cells): weak motors stall early")
    else:
        out.line(text)


def _ultrasonic(out: _Say, link: BrickTransport, config: RobotConfig) -> None:
    readings = []
    for _ in range(5):
        readings.append(link.sample().distance_cm)
        time.sleep(1.0 / config.sensor.sample_hz)
    shown = ", ".join("no echo" if math.isinf(d) else f"{d:.1f}" for d in readings)
    out.line(f"ultrasonic (port {config.ports.ultrasonic}): {shown} cm")
    if all(math.isinf(d) for d in readings):
        out.warning(
            "the ultrasonic saw nothing: put an object 15-20 cm in front of it to see it read"
        )


def _wait_done(link: BrickTransport, config: RobotConfig, port: str) -> float:
    deadline = time.monotonic() + max(config.drive.timeout_s, config.arms.timeout_s)
    time.sleep(min(0.05, 1.0 / config.sensor.sample_hz))
    while (sample := link.sample()).busy[port] and time.monotonic() < deadline:
        time.sleep(1.0 / config.sensor.sample_hz)
    link.stop((port,))
    return sample.tachos[port]


def _turn(
    out: _Say,
    link: BrickTransport,
    config: RobotConfig,
    port: str,
    role: str,
    degrees: int,
) -> None:
    """Turn one motor ``degrees`` (an arm towards down) and back; read its tacho each time."""
    arm = "arm" in role
    sign = 1
    if role == "left arm":
        sign = config.arms.left_polarity
    elif role == "right arm":
        sign = config.arms.right_polarity
    speed = config.arms.speed if arm else config.drive.speed
    before = link.sample().tachos[port]
    link.move({port: sign * degrees}, speed=speed, power=False, brake=True)
    there = _wait_done(link, config, port) - before
    link.move({port: -sign * degrees}, speed=speed, power=False, brake=True)
    back = _wait_done(link, config, port) - before
    text = (
        f"motor {port} ({role}): turned {round(there):+d} of {sign * degrees:+d} degrees "
        f"and back to {round(back):+d}"
    )
    tolerance = config.arms.tolerance_deg
    if abs(there - sign * degrees) <= tolerance and abs(back) <= tolerance:
        out.line(text)
    elif abs(there) < 1:
        out.problem(text, f"the tacho did not move: check the cable of port {port}")
    else:
        out.problem(
            text,
            f"motor {port} stops short: nothing may hold it (for an arm: raise it to its top "
            "before the check)",
        )


def _arms(
    out: _Say,
    link: BrickTransport,
    config: RobotConfig,
    blocked: str | None,
    put_under: Callable[[str], None] | None,
) -> None:
    """Lower and raise each arm through the world, as a learning run does."""
    world = EV3PusherWorld(config, transport=link)
    world.reset()
    for side, lower, lift in (("left", 5, 4), ("right", 7, 6)):
        if side == blocked and put_under is not None:
            put_under(side)
        _, feedback, info = world.step(lower)
        port = config.ports.left_arm if side == "left" else config.ports.right_arm
        up = world.arm_up_tacho(side)
        reached = abs(info["tachos"][port] - up) if info["tachos"] else 0.0
        if info["blocked"]:
            text = (
                f"{side} arm: blocked (stopped short, feedback {feedback}), raised again; "
                f"now {ARM_STATES[world.arm_state]}"
            )
            if side == blocked:
                out.line(text + " - as expected")
            else:
                out.problem(
                    text,
                    "take away what is under the arm; if nothing is, down_deg is too large "
                    "for the build (the arm hits the table) or tolerance_deg too small: "
                    "lower [arms] down_deg or raise tolerance_deg",
                )
            continue
        text = f"{side} arm: down ({reached:.0f} of {config.arms.down_deg} degrees)"
        world.step(lift)
        text += f" and up again; now {ARM_STATES[world.arm_state]}"
        if side == blocked:
            out.problem(
                text + " - but something was under it",
                'the arm pushed through: use [arms] mode = "power" with a lower speed, so '
                "that a blocked arm stalls",
            )
        else:
            out.line(text)

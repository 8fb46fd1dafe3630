"""The fake brick's body: motors and an ultrasonic sensor backed by the pusher's physics.

:class:`FakePusherBrick` owns a pymunk space built from the simulated pusher's parts
(:mod:`sensorimotor.adapters.sim`: its geometry, objects, sonar and gear slip) and maps motors onto
it:

* drive motor degrees -> the robot's x along its line (``[drive]`` wheel geometry and
  polarity of the robot file), with the sim's gear slip on each move;
* arm motor degrees -> the arm's angle from up (``[arms]`` polarity); past ``contact_fraction *
  down_deg`` the arm is down on the table and pushes objects, as a lowered arm does in
  :mod:`sensorimotor.adapters.sim.pusher`. An arm lowered onto an object stops short there: its
  tacho stops changing while the motor stays busy (it keeps pushing) until it is stopped;
* the ultrasonic reads the sim's sonar (cm, 255 = no echo, 0.1 cm steps).

Time is the brick's: ``advance(seconds)`` runs the motors and the space in fixed steps. The
simulated experimenter puts an object in front of the robot at the start, and a new one when an
object was pushed ``push_distance_cm`` sideways or the robot left it ``lost_cm`` behind.
Motor semantics follow the firmware's output opcodes (:class:`Program`): a step move runs its
three phases (ramp up, hold, ramp down) over degrees, a time move over milliseconds, at a
percent of the motor's top speed in the direction of the speed's sign, then stops and is no
longer busy; opOutput_Speed/_Power and Start run without limit until opOutput_Stop. Speed
(regulated) and power (unregulated) moves turn alike without load; braking and coasting both
stop dead.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pymunk

from sensorimotor.adapters.ev3.config import MOTOR_PORTS, SENSOR_PORTS, RobotConfig
from sensorimotor.adapters.sim.layout import PusherGeometry
from sensorimotor.adapters.sim.objects import (
    OBJECT_CATALOGUE,
    OBJECT_CATEGORY,
    TableObject,
    make_object,
    random_pose,
)
from sensorimotor.adapters.sim.pusher import ARM_CATEGORY
from sensorimotor.adapters.sim.slip import SlipConfig, slipped_distance
from sensorimotor.adapters.sim.sonar import Sonar, SonarConfig

__all__ = ["MAX_DEG_S", "RAMP_FLOOR", "FakeMotor", "FakePusherBrick", "Program"]

LARGE, MEDIUM, ULTRASONIC, NONE = 7, 8, 30, 126
MAX_DEG_S: dict[int, float] = {LARGE: 1050.0, MEDIUM: 1560.0}
"""Top speed (degrees per second) of the large and the medium motor, at 100 %."""
NO_ECHO_CM = 255.0
_RAISED = pymunk.ShapeFilter(categories=ARM_CATEGORY, mask=0)
_LOWERED = pymunk.ShapeFilter(categories=ARM_CATEGORY, mask=OBJECT_CATEGORY)
_PLACEMENT_TRIES = 20


RAMP_FLOOR = 0.1
"""The slowest a ramp runs, as a fraction of the move's speed (a ramp from standstill that
started at 0 would never start)."""


@dataclass
class Program:
    """The move an output runs: a profiled step or time move, or one without limit.

    ``kind``: "deg" (opOutput_Step_*: ``steps`` in degrees), "ms" (opOutput_Time_*: in
    milliseconds) or "run" (opOutput_Speed/_Power and Start, or three zero steps). ``target``:
    percent of the motor's top speed, signed (the direction); ``done``: degrees turned or ms
    run so far. The speed rises linearly over ``steps[0]``, holds over ``steps[1]`` and falls
    over ``steps[2]``, never below :data:`RAMP_FLOOR` of ``target``.
    """

    kind: str
    target: float
    steps: tuple[float, ...]
    regulated: bool
    brake: bool
    done: float = 0.0

    @property
    def total(self) -> float:
        return float(sum(self.steps))

    @property
    def left(self) -> float:
        return self.total - self.done if self.kind != "run" else math.inf

    def fraction(self) -> float:
        if self.kind == "run":
            return 1.0
        up, hold, down = self.steps
        if up > 0 and self.done < up:
            return max(self.done / up, RAMP_FLOOR)
        if down > 0 and self.done > up + hold:
            return max((self.total - self.done) / down, RAMP_FLOOR)
        return 1.0

    def velocity(self, top_deg_s: float) -> float:
        """Degrees per brick second now (signed)."""
        return top_deg_s * max(-100.0, min(100.0, self.target)) / 100.0 * self.fraction()

    def nominal_degrees(self, kind: int) -> float:
        """How far the move turns the motor without load (for the drive's gear slip)."""
        if self.kind == "deg":
            return self.total
        top = MAX_DEG_S[kind] * abs(self.target) / 100.0
        if self.kind == "ms":
            up, hold, down = self.steps
            return top * (hold + (up + down) / 2.0) / 1000.0
        return top  # no limit: slip as for a second's run


@dataclass
class FakeMotor:
    """One motor: its angle, the move under way, and counters for tests.

    ``angle`` is how far the shaft has turned since the brick started; the tacho read as a
    sensor (``tacho``) counts from the last opOutput_Clr_Count, the output's own count
    (opOutput_Read) from the last opOutput_Reset.
    """

    port: str
    kind: int
    angle: float = 0.0
    sensor_zero: float = 0.0
    count_zero: float = 0.0
    velocity: float = 0.0
    """Degrees per brick second in the last physics step (signed)."""
    program: Program | None = None
    target: int = 0
    """Percent of the last opOutput_Speed/_Power (for the next opOutput_Start)."""
    regulated: bool = True
    polarity: int = 1
    stalled: bool = False
    """True while the motor pushes against something and does not turn."""
    moves: int = 0
    stops: int = 0
    history: list[tuple[float, str, float]] = field(default_factory=list)
    """(brick time, "move" | "stop" | "done", value) for tests."""

    @property
    def tacho(self) -> float:
        """Degrees, as read by opInput_Device on input 16..19 (READY_SI mode 0)."""
        return self.angle - self.sensor_zero

    @property
    def busy(self) -> bool:
        return self.program is not None


class FakePusherBrick:
    """Motors, sensor and table of the fake brick (see the module docstring).

    ``wiring`` overrides the device type per port (``{"B": 30, "2": None}``; None = empty).
    ``on_place(label)`` is called whenever the simulated experimenter puts an object down.
    """

    def __init__(
        self,
        config: RobotConfig,
        *,
        classes: Sequence[str] | None = None,
        seed: int = 0,
        geometry: PusherGeometry | None = None,
        sonar: SonarConfig | None = None,
        slip: SlipConfig | None = None,
        wiring: dict[str, int | None] | None = None,
        contact_fraction: float = 0.6,
        lost_cm: float = 30.0,
        place: bool = True,
        on_place: Callable[[str], None] | None = None,
    ) -> None:
        self.config = config
        self.classes = tuple(classes if classes is not None else config.fake.classes)
        for label in self.classes:
            if label not in OBJECT_CATALOGUE:
                raise ValueError(
                    f"unknown object class {label!r}; known: {sorted(OBJECT_CATALOGUE)}"
                )
        self.geometry = geometry or PusherGeometry()
        self.slip = slip or SlipConfig()
        self._sonar = Sonar(sonar or SonarConfig(resolution_cm=0.1))
        self.rng = np.random.default_rng(seed)
        self.contact_deg = contact_fraction * config.arms.down_deg
        self.lost_cm = lost_cm
        self.on_place = on_place
        self.time = 0.0
        ports = config.ports
        types: dict[str, int | None] = dict.fromkeys((*SENSOR_PORTS, *MOTOR_PORTS), None)
        types.update(dict.fromkeys(ports.drive, LARGE))
        types[ports.left_arm] = MEDIUM
        types[ports.right_arm] = MEDIUM
        types[ports.ultrasonic] = ULTRASONIC
        types.update(wiring or {})
        self.types = types
        self.motors = {
            p: FakeMotor(p, types[p] or 0) for p in MOTOR_PORTS if types[p] in (LARGE, MEDIUM)
        }
        self._arm_side = {ports.left_arm: "left", ports.right_arm: "right"}
        self._arm_polarity = {
            ports.left_arm: config.arms.left_polarity,
            ports.right_arm: config.arms.right_polarity,
        }
        self._drive_polarity = dict(zip(ports.drive, config.drive.polarity, strict=True))
        self._slip_ratio = 1.0
        self._direction = 0
        self.placed: list[str] = []
        self.pushed: list[tuple[str, str]] = []
        self.stalls = 0
        """How often an arm stopped short on an object."""
        self._space = pymunk.Space()
        self._robot = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self._robot.position = (0.0, 0.0)
        y0, y1 = self.geometry.arm_reach_cm
        self._arms: dict[str, pymunk.Segment] = {}
        for side, sign in (("left", -1.0), ("right", 1.0)):
            x = sign * self.geometry.arm_offset_cm
            arm = pymunk.Segment(self._robot, (x, y0), (x, y1), self.geometry.arm_radius_cm)
            arm.friction = 0.3
            arm.filter = _RAISED
            self._arms[side] = arm
        self._space.add(self._robot, *self._arms.values())
        self._object: TableObject | None = None
        if place:
            self.place_object()

    # -- state ------------------------------------------------------------------------
    @property
    def robot_x(self) -> float:
        return float(self._robot.position.x)

    @property
    def object_label(self) -> str | None:
        return self._object.label if self._object is not None else None

    @property
    def object_pose(self) -> tuple[float, float, float] | None:
        return self._object.pose() if self._object is not None else None

    def arm_angle(self, side: str) -> float:
        """Degrees from up of the ``left`` or ``right`` arm."""
        port = next(p for p, s in self._arm_side.items() if s == side)
        return self._arm_polarity[port] * self.motors[port].tacho

    def arm_down(self, side: str) -> bool:
        return self._arms[side].filter.mask != 0

    def running(self) -> set[str]:
        """Ports whose motor is busy (turning or pushing)."""
        return {p for p, m in self.motors.items() if m.busy}

    # -- the experimenter -------------------------------------------------------------
    def place_object(
        self, label: str | None = None, *, dx: float | None = None, angle: float = 0.0
    ) -> str:
        """Put an object in front of the robot: a random class and pose, or ``label`` at
        ``dx`` cm right of the sensor axis (and ``angle`` radians) when ``dx`` is given."""
        if label is None:
            label = self.classes[int(self.rng.integers(len(self.classes)))]
        spec = OBJECT_CATALOGUE[label]
        self.clear_object()
        geo = self.geometry
        centre = (self.robot_x, geo.object_y_cm)
        obj = None
        if dx is not None:
            obj = make_object(
                self._space, spec, (centre[0] + dx, centre[1]), angle, geo.friction_decel_cm_s2
            )
        else:
            for _ in range(_PLACEMENT_TRIES):
                position, turn = random_pose(self.rng, spec, centre, geo.placement_jitter_cm)
                obj = make_object(self._space, spec, position, turn, geo.friction_decel_cm_s2)
                if not self._space.shape_query(obj.shape):
                    break
                obj.remove_from(self._space)
                obj = None
            if obj is None:
                obj = make_object(self._space, spec, centre, 0.0, geo.friction_decel_cm_s2)
        self._object = obj
        self.placed.append(label)
        if self.on_place is not None:
            self.on_place(label)
        return label

    def clear_object(self) -> None:
        if self._object is not None:
            self._object.remove_from(self._space)
            self._object = None

    def _experimenter(self) -> None:
        obj = self._object
        if obj is None:
            return
        x = float(obj.body.position.x)
        shift = x - obj.placed_x
        if abs(shift) >= self.geometry.push_distance_cm:
            self.pushed.append((obj.label, "right" if shift > 0 else "left"))
            self.place_object()
        elif abs(x - self.robot_x) > self.lost_cm:
            self.place_object()

    # -- sensors ----------------------------------------------------------------------
    def device_type(self, no: int) -> int:
        """GET_TYPEMODE's type of input ``no`` (0..3 sensors, 16..19 motors)."""
        name = self._port_name(no)
        kind = self.types.get(name) if name is not None else None
        return NONE if kind is None else kind

    def device_mode(self, no: int) -> int:
        """GET_TYPEMODE's mode: every device is in its mode 0 (cm, degrees) until read in
        another one; the fake does not keep a mode per port."""
        return 0

    @staticmethod
    def _port_name(no: int) -> str | None:
        if 0 <= no < 4:
            return SENSOR_PORTS[no]
        if 16 <= no < 20:
            return MOTOR_PORTS[no - 16]
        return None

    def _distance_cm(self) -> float:
        d = self._sonar.read(self._space, (self.robot_x, 0.0), self.rng)
        return NO_ECHO_CM if not math.isfinite(d) else min(round(d, 1), NO_ECHO_CM)

    def read(self, no: int) -> float:
        """The SI value of input ``no`` in mode 0: cm for the ultrasonic, degrees for a motor."""
        return self.sense(no, 0, "si")

    def sense(self, no: int, mode: int, form: str) -> float:
        """Input ``no`` in ``mode`` as ``form`` "si", "raw" or "pct"; KeyError if impossible.

        Ultrasonic: mode 0 cm (SI in 0.1 cm, 255 = no echo; raw: whole cm, which is what
        ``ev3-dc``'s ``Ultrasonic.distance`` reads), mode 1 inches (0.1 in, 100 = no echo).
        Motors: mode 0 degrees, 1 rotations, 2 speed (percent).
        """
        kind = self.device_type(no)
        name = self._port_name(no)
        if kind == ULTRASONIC:
            if mode not in (0, 1):
                raise KeyError(f"input {no}: the ultrasonic is read in mode 0 (cm) or 1 (inch)")
            cm = self._distance_cm()
            value = cm if mode == 0 else (100.0 if cm >= NO_ECHO_CM else round(cm / 2.54, 1))
            full = NO_ECHO_CM if mode == 0 else 100.0
        elif kind in (LARGE, MEDIUM) and name is not None:
            motor = self.motors[name]
            if mode == 0:
                value, full = motor.tacho, 360.0
            elif mode == 1:
                value, full = motor.tacho / 360.0, 1.0
            elif mode == 2:
                value, full = round(100.0 * motor.velocity / MAX_DEG_S[motor.kind]), 100.0
            else:
                raise KeyError(f"input {no}: a motor is read in mode 0, 1 or 2, not {mode}")
        else:
            raise KeyError(f"nothing to read on input {no}")
        if form == "raw":
            return float(round(value))
        if form == "pct":
            return float(max(0, min(100, round(100.0 * value / full))))
        return value

    # -- motor commands ---------------------------------------------------------------
    def _ports(self, mask: int) -> list[FakeMotor]:
        return [
            m for i, p in enumerate(MOTOR_PORTS) if mask & (1 << i) and (m := self.motors.get(p))
        ]

    def motor(self, no: int) -> FakeMotor | None:
        """The motor on output ``no`` (0..3 = A..D), or None."""
        return self.motors.get(MOTOR_PORTS[no]) if 0 <= no < 4 else None

    def profiled_move(
        self,
        mask: int,
        target: int,
        steps: tuple[int, int, int],
        *,
        unit: str,
        regulated: bool,
        brake: bool,
    ) -> None:
        """opOutput_Step_/Time_ Speed/Power: ramp up over ``steps[0]``, hold over
        ``steps[1]``, ramp down over ``steps[2]`` (degrees for ``unit="deg"``, ms for
        ``"ms"``) at ``target`` percent; three zeros run without limit."""
        for motor in self._ports(mask):
            motor.moves += 1
            total = float(sum(steps))
            motor.history.append((self.time, "move", math.copysign(total, target)))
            if target == 0:
                motor.program = None
                continue
            kind = unit if total > 0 else "run"
            motor.program = Program(
                kind, motor.polarity * target, tuple(map(float, steps)), regulated, brake
            )
            motor.stalled = False
            if motor.port in self._drive_polarity:
                self._new_drive_move(motor, motor.program.nominal_degrees(motor.kind))

    def step_move(self, mask: int, speed: int, steps: int) -> None:
        """A step move without ramps: ``steps`` degrees at ``speed`` percent (0 = no limit)."""
        self.profiled_move(mask, speed, (0, steps, 0), unit="deg", regulated=True, brake=True)

    def set_target(self, mask: int, percent: int, *, regulated: bool) -> None:
        """opOutput_Speed/_Power: the speed or power of the next opOutput_Start; a motor
        running without limit changes at once."""
        for motor in self._ports(mask):
            motor.target, motor.regulated = percent, regulated
            program = motor.program
            if program is not None and program.kind == "run":
                program.target, program.regulated = motor.polarity * percent, regulated
                if percent == 0:
                    motor.program = None

    def start(self, mask: int) -> None:
        """opOutput_Start: a motor with a profiled move runs it already; one without runs
        without limit at the last opOutput_Speed/_Power."""
        for motor in self._ports(mask):
            if motor.program is not None or motor.target == 0:
                continue
            motor.moves += 1
            motor.history.append((self.time, "move", math.inf))
            motor.program = Program(
                "run", motor.polarity * motor.target, (0.0, 0.0, 0.0), motor.regulated, True
            )
            if motor.port in self._drive_polarity:
                self._new_drive_move(motor, motor.program.nominal_degrees(motor.kind))

    def set_polarity(self, mask: int, polarity: int) -> None:
        """opOutput_Polarity: 1 forward, -1 backward, 0 toggle (for the next moves)."""
        for motor in self._ports(mask):
            motor.polarity = -motor.polarity if polarity == 0 else polarity

    def _new_drive_move(self, motor: FakeMotor, nominal_degrees: float) -> None:
        program = motor.program
        assert program is not None
        direction = 1 if program.target * self._drive_polarity[motor.port] > 0 else -1
        nominal = nominal_degrees * self.config.drive.cm_per_degree
        reversed_ = self._direction not in (0, direction)
        self._direction = direction
        if nominal > 0 and math.isfinite(nominal):
            self._slip_ratio = slipped_distance(nominal, reversed_, self.slip, self.rng) / nominal

    def stop(self, mask: int, *, brake: bool = True) -> None:
        """opOutput_Stop (braking or coasting: the fake stops dead either way)."""
        for motor in self._ports(mask):
            motor.stops += 1
            motor.history.append((self.time, "stop", motor.tacho))
            motor.program = None
            motor.stalled = False
            motor.velocity = 0.0

    def busy(self, mask: int) -> bool:
        """opOutput_Test: a motor of ``mask`` runs (a profiled move, or without limit)."""
        return any(m.busy for m in self._ports(mask))

    def clear_count(self, mask: int) -> None:
        """opOutput_Clr_Count: the tacho read as a sensor (input 16..19) starts at 0."""
        for motor in self._ports(mask):
            motor.sensor_zero = motor.angle

    def reset_count(self, mask: int) -> None:
        """opOutput_Reset: the output's own tacho count (opOutput_Read) starts at 0."""
        for motor in self._ports(mask):
            motor.count_zero = motor.angle

    def output_read(self, no: int) -> tuple[int, int]:
        """opOutput_Read: (speed in percent, the output's tacho count)."""
        motor = self.motor(no)
        if motor is None:
            return 0, 0
        speed = round(100.0 * motor.velocity / MAX_DEG_S[motor.kind])
        return max(-100, min(100, speed)), round(motor.angle - motor.count_zero)

    # -- time -------------------------------------------------------------------------
    def _moving(self) -> bool:
        if any(m.busy for m in self.motors.values()):
            return True
        obj = self._object
        return obj is not None and (
            obj.body.velocity.length > 1e-3 or abs(obj.body.angular_velocity) > 1e-3
        )

    def advance(self, seconds: float) -> None:
        """Run the brick for ``seconds`` of its time, in the sim's fixed physics steps."""
        dt = self.geometry.dt_s
        end = self.time + seconds
        while self.time + dt <= end:
            if not self._moving():
                self.time = end
                return
            self._tick(dt)
            self.time += dt

    def _tick(self, dt: float) -> None:
        drive_sum = 0.0
        for motor in self.motors.values():
            program = motor.program
            if program is None:
                motor.velocity = 0.0
                continue
            delta = program.velocity(MAX_DEG_S[motor.kind]) * dt
            if program.kind == "deg":
                delta = math.copysign(min(abs(delta), program.left), delta)
            if motor.port in self._arm_side:
                delta = self._arm_motion(motor, delta)
            motor.angle += delta
            motor.velocity = delta / dt
            program.done += abs(delta) if program.kind == "deg" else 1000.0 * dt
            if program.kind != "run" and program.left <= 1e-9:
                motor.program = None
                motor.velocity = 0.0
                motor.history.append((self.time, "done", motor.tacho))
            if motor.port in self._drive_polarity:
                drive_sum += self._drive_polarity[motor.port] * delta
        dx = drive_sum / len(self._drive_polarity) * self.config.drive.cm_per_degree
        dx *= self._slip_ratio
        x = self.robot_x
        self._robot.velocity = (dx / dt, 0.0)
        self._space.step(dt)
        self._robot.velocity = (0.0, 0.0)
        self._robot.position = (x + dx, 0.0)
        self._space.reindex_shapes_for_body(self._robot)
        self._experimenter()

    def _arm_motion(self, motor: FakeMotor, delta: float) -> float:
        """How far an arm motor turns this tick: short of the contact angle when the arm
        would come down onto an object."""
        side = self._arm_side[motor.port]
        arm = self._arms[side]
        pol = self._arm_polarity[motor.port]
        before = pol * motor.angle
        after = before + pol * delta
        if after < self.contact_deg:
            arm.filter = _RAISED
            motor.stalled = False
            return delta
        if arm.filter.mask != 0:  # already down
            return delta
        arm.filter = _LOWERED
        if self._space.shape_query(arm):
            arm.filter = _RAISED
            if not motor.stalled:
                self.stalls += 1
            motor.stalled = True
            stop_at = max(before, self.contact_deg - 0.5)
            return pol * (stop_at - before)
        motor.stalled = False
        return delta

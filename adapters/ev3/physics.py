"""The fake brick's body: motors and an ultrasonic sensor backed by the pusher's physics.

:class:`FakePusherBrick` owns a pymunk space built from the simulated pusher's parts
(:mod:`adapters.sim`: its geometry, objects, sonar and gear slip) and maps motors onto it:

* drive motor degrees -> the robot's x along its line (``[drive]`` wheel geometry and
  polarity of the robot file), with the sim's gear slip on each move;
* arm motor degrees -> the arm's angle from up (``[arms]`` polarity); past
  ``contact_fraction * down_deg`` the arm is down on the table and pushes objects, as a lowered
  arm does in :mod:`adapters.sim.pusher`. An arm lowered onto an object stops short there: its
  tacho stops changing while the motor stays busy (it keeps pushing) until it is stopped;
* the ultrasonic reads the sim's sonar (cm, 255 = no echo, 0.1 cm steps).

Time is the brick's: ``advance(seconds)`` runs the motors and the space in fixed steps. The
simulated experimenter puts an object in front of the robot at the start, and a new one when an
object was pushed ``push_distance_cm`` sideways or the robot left it ``lost_cm`` behind.
Motor semantics follow the firmware's step moves: a step move runs ``|steps|`` degrees at the
given speed (percent of the motor's top speed; no ramps) in the direction of the speed's sign,
then brakes and is no longer busy.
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

__all__ = ["MAX_DEG_S", "FakeMotor", "FakePusherBrick"]

LARGE, MEDIUM, ULTRASONIC, NONE = 7, 8, 30, 126
MAX_DEG_S: dict[int, float] = {LARGE: 1050.0, MEDIUM: 1560.0}
"""Top speed (degrees per second) of the large and the medium motor, at 100 %."""
NO_ECHO_CM = 255.0
_RAISED = pymunk.ShapeFilter(categories=ARM_CATEGORY, mask=0)
_LOWERED = pymunk.ShapeFilter(categories=ARM_CATEGORY, mask=OBJECT_CATEGORY)
_PLACEMENT_TRIES = 20


@dataclass
class FakeMotor:
    """One motor's state: tacho (degrees), the step move under way, counters for tests."""

    port: str
    kind: int
    tacho: float = 0.0
    velocity: float = 0.0
    """Degrees per brick second of the move under way (signed)."""
    remaining: float = 0.0
    busy: bool = False
    stalled: bool = False
    """True while the motor pushes against something and does not turn."""
    moves: int = 0
    stops: int = 0
    history: list[tuple[float, str, float]] = field(default_factory=list)
    """(brick time, "move" | "stop" | "done", value) for tests."""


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

    @staticmethod
    def _port_name(no: int) -> str | None:
        if 0 <= no < 4:
            return SENSOR_PORTS[no]
        if 16 <= no < 20:
            return MOTOR_PORTS[no - 16]
        return None

    def read(self, no: int) -> float:
        """The SI value of input ``no`` in mode 0: cm for the ultrasonic, degrees for a motor."""
        kind = self.device_type(no)
        if kind == ULTRASONIC:
            d = self._sonar.read(self._space, (self.robot_x, 0.0), self.rng)
            return NO_ECHO_CM if not math.isfinite(d) else min(round(d, 1), NO_ECHO_CM)
        name = self._port_name(no)
        if kind in (LARGE, MEDIUM) and name is not None:
            return self.motors[name].tacho
        raise KeyError(f"nothing to read on input {no}")

    # -- motor commands ---------------------------------------------------------------
    def _ports(self, mask: int) -> list[FakeMotor]:
        return [
            m for i, p in enumerate(MOTOR_PORTS) if mask & (1 << i) and (m := self.motors.get(p))
        ]

    def step_move(self, mask: int, speed: int, steps: int) -> None:
        """opOutput_Step_Speed/_Step_Power: run ``steps`` degrees at ``speed`` percent."""
        for motor in self._ports(mask):
            motor.moves += 1
            motor.history.append((self.time, "move", math.copysign(steps, speed)))
            if speed == 0:
                continue
            if steps <= 0:  # the firmware's "no limit": the adapter must never send it
                motor.remaining = math.inf
            else:
                motor.remaining = float(steps)
            motor.velocity = MAX_DEG_S[motor.kind] * max(-100, min(100, speed)) / 100.0
            motor.busy = True
            motor.stalled = False
            if motor.port in self._drive_polarity:
                self._new_drive_move(motor, steps)

    def _new_drive_move(self, motor: FakeMotor, steps: int) -> None:
        direction = 1 if motor.velocity * self._drive_polarity[motor.port] > 0 else -1
        nominal = steps * self.config.drive.cm_per_degree
        reversed_ = self._direction not in (0, direction)
        self._direction = direction
        if nominal > 0 and math.isfinite(nominal):
            self._slip_ratio = slipped_distance(nominal, reversed_, self.slip, self.rng) / nominal

    def stop(self, mask: int) -> None:
        for motor in self._ports(mask):
            motor.stops += 1
            motor.history.append((self.time, "stop", motor.tacho))
            motor.busy = motor.stalled = False
            motor.velocity = motor.remaining = 0.0

    def busy(self, mask: int) -> bool:
        return any(m.busy for m in self._ports(mask))

    def clear_count(self, mask: int) -> None:
        for motor in self._ports(mask):
            motor.tacho = 0.0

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
            if not motor.busy:
                continue
            delta = motor.velocity * dt
            if abs(delta) >= motor.remaining:
                delta = math.copysign(motor.remaining, delta)
            if motor.port in self._arm_side:
                delta = self._arm_motion(motor, delta)
            motor.tacho += delta
            if math.isfinite(motor.remaining):
                motor.remaining -= abs(delta) if not motor.stalled else 0.0
                if motor.remaining <= 1e-9 and not motor.stalled:
                    motor.busy = False
                    motor.velocity = motor.remaining = 0.0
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
        before = pol * motor.tacho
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

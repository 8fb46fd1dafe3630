"""The LEGO pusher robot in simulation (Maye & Engel, ICRA 2011, section III-B, Fig. 1).

A top-down 2-D pymunk space in centimetres: the robot runs along the x axis (a line in front of
the table), facing +y; its right is +x. It has two arms that can be raised or lowered beside the
object, and an ultrasound sensor on its axis looking ahead (:mod:`sensorimotor.adapters.sim.sonar`).

* 8 actions, in the paper's order: little/hard left, little/hard right (locomotion), left arm
  up/down, right arm up/down. 4 arm states: both up, left down, right down, both down. Raising
  an arm that is up or lowering one that is down is impossible: ``info["action_mask"]`` marks
  it, and ``step`` treats it as a no-op (the robot stands still, no feedback). The task
  (actions, arm states, mask, the observer's rules) is :mod:`sensorimotor.adapters.pusher_task`.
* During every action the sensor samples a distance profile (``SonarConfig.n_samples`` ray casts
  against the object's real outline, spread over the action's physics steps; the robot stands still
  during arm actions), classified by :func:`sensorimotor.adapters.profile.classify_profile` into the
  5 values of footnote 1.
* Gear slip (:mod:`sensorimotor.adapters.sim.slip`): the distance moved varies, more after a change
  of direction.
* The object is a dynamic body with table friction (:mod:`sensorimotor.adapters.sim.objects`). A
  lowered arm is a kinematic segment on the robot's body and pushes the object by contact. Lowering
  an arm onto the object is blocked (the arm stays up) and penalized. An object pushed
  ``push_distance_cm`` away from where it was put down is taken away and the simulated experimenter
  puts a new one, of a random class, in front of the robot.
* The simulated observer (:mod:`sensorimotor.adapters.pusher_task`) gives the feedback (III-B-3): it
  rewards lowering the correct arm and moving the correct way with it lowered while the object
  is in sight (the robot is "exploring" it), from the robot's state and action alone, as the
  paper's control program did. The observer's module docstring says why a reward for measured
  pushes only (the earlier rule) left the agent sorting at chance.
* Experimenter option ``raise_arms``: with it, both arms are lifted whenever a new object is put
  down, so every object starts in the same arm state; without it (the default) the arms stay as they
  were and the new object is put down between or beside them. Both sorted well with the
  observer's default rule when measured (with an earlier seeding, not rerun); the default keeps
  the paper's silence on what the experimenter did with the arms.

The physics time step is fixed (``PusherGeometry.dt_s``); a move of nominal length d runs for
``d / speed_cm_s`` seconds whatever the slip, and the slip lowers the speed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pymunk

from sensorimotor.adapters.profile import PROFILE_LABELS, ProfileClass, classify_profile
from sensorimotor.adapters.pusher_task import (
    ARM_STATES,
    PUSHER_ACTIONS,
    PusherObserver,
    action_mask,
    arm_state,
)
from sensorimotor.adapters.sim.layout import PusherGeometry
from sensorimotor.adapters.sim.objects import (
    OBJECT_CATALOGUE,
    OBJECT_CATEGORY,
    ObjectSpec,
    TableObject,
    make_object,
    random_pose,
)
from sensorimotor.adapters.sim.slip import SlipConfig, slipped_distance
from sensorimotor.adapters.sim.sonar import Sonar, SonarConfig
from sensorimotor.adapters.world import Info, check_action

__all__ = ["ARM_STATES", "PUSHER_ACTIONS", "PusherGeometry", "PusherWorld"]

ARM_CATEGORY = 0b10
_RAISED = pymunk.ShapeFilter(categories=ARM_CATEGORY, mask=0)
_LOWERED = pymunk.ShapeFilter(categories=ARM_CATEGORY, mask=OBJECT_CATEGORY)
_PLACEMENT_TRIES = 20


def _schedule(steps: int, n_samples: int) -> tuple[int, ...]:
    """How many sonar samples to take before each of ``steps + 1`` physics instants."""
    counts = [0] * (steps + 1)
    for i in np.rint(np.linspace(0, steps, n_samples)).astype(int):
        counts[int(i)] += 1
    return tuple(counts)


class PusherWorld:
    """The pusher of section III-B: 8 actions, 5 profile classes, objects pushed by contact.

    Parameters: ``classes`` (object classes the experimenter draws from, labels of
    :data:`sensorimotor.adapters.sim.objects.OBJECT_CATALOGUE`; default the paper's can and box),
    ``observer`` (:class:`PusherObserver`, the reward rules), ``slip`` (:class:`SlipConfig`),
    ``sonar`` (:class:`SonarConfig`), ``geometry`` (:class:`PusherGeometry`), ``objects``
    (:class:`~sensorimotor.adapters.sim.objects.ObjectSpec` by label, replacing the catalogue's
    entry of that label or adding one: a can of another radius, a box put down square),
    ``variance_threshold`` (cm², footnote 1's 0.2), ``lost_steps`` (steps with nothing in sight
    before the experimenter puts a new object in front) and ``raise_arms`` (the experimenter raises
    both arms whenever they put a new object down; off by default).

    ``reset`` options: ``"object"`` (a label to start with, or None for an empty table; by
    default a random class) and ``"robot_x"`` (cm, default 0).

    ``info`` keys (after ``reset`` and every ``step``):

    * ``object``: label of the object the observation came from (on the table during the step),
      or None; ``object_pose``: (x, y, angle) of the object on the table *now*, or None.
    * ``action_mask``: the actions possible next; ``raw``: the profile (cm, ``inf`` = no echo).
    * ``arm_state`` (0..3) and ``arm_state_label`` (:data:`ARM_STATES`); ``robot_x`` (cm).
    * ``executed``: False if the action was impossible and ignored; ``blocked``: a lowering
      was stopped by the object; ``moved``: signed distance moved (cm); ``slip``: nominal minus
      slipped distance (cm); ``reversed``: the move changed direction.
    * ``pushed``: (label, "left" | "right") on the step an object is taken away, else None;
      ``placed``: label of an object the experimenter put down during the step (or reset),
      else None (objects put down with :meth:`place_object` are not reported here: the caller
      knows); ``push_counts``: ``{label: {"left": n, "right": n}}`` since ``reset``.
    """

    name = "pusher"
    n_actions = 8
    n_sensors = 5
    action_labels = PUSHER_ACTIONS
    sensor_labels = PROFILE_LABELS

    def __init__(
        self,
        *,
        classes: Sequence[str] = ("can", "box"),
        observer: PusherObserver | None = None,
        slip: SlipConfig | None = None,
        sonar: SonarConfig | None = None,
        geometry: PusherGeometry | None = None,
        variance_threshold: float = 0.2,
        lost_steps: int | None = 8,
        raise_arms: bool = False,
        objects: Mapping[str, ObjectSpec] | None = None,
    ) -> None:
        if lost_steps is not None and lost_steps < 1:
            raise ValueError(f"lost_steps must be >= 1 or None, got {lost_steps}")
        self.lost_steps = lost_steps
        """The experimenter puts a new object in front of the robot after this many steps in a
        row with nothing in sight (the robot wandered off); None: never."""
        self.raise_arms = raise_arms
        """The experimenter raises both arms whenever they put a new object down (after one
        was pushed away or lost from sight), so every object starts with the arms up."""
        self._unseen = 0
        self._catalogue = {**OBJECT_CATALOGUE, **dict(objects or {})}
        if not classes:
            raise ValueError("classes must name at least one object class")
        for label in classes:
            self._spec(label)
        self.classes = tuple(classes)
        self.observer = observer if observer is not None else PusherObserver()
        self.slip = slip if slip is not None else SlipConfig()
        self.geometry = geometry if geometry is not None else PusherGeometry()
        self.sonar = sonar if sonar is not None else SonarConfig()
        self._sonar = Sonar(self.sonar)
        self.variance_threshold = variance_threshold
        geo, n = self.geometry, self.sonar.n_samples
        self._steps = {
            a: geo.move_steps(geo.little_cm if a in (0, 2) else geo.hard_cm) for a in range(4)
        }
        self._schedules = {k: _schedule(k, n) for k in {*self._steps.values(), geo.arm_steps}}
        self._rng: np.random.Generator | None = None
        self._space = pymunk.Space()
        self._robot = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self._arms: dict[str, pymunk.Segment] = {}
        self._down = {"left": False, "right": False}
        self._object: TableObject | None = None
        self._direction = 0
        self._counts: dict[str, dict[str, int]] = {}
        self._open = False

    @property
    def catalogue(self) -> Mapping[str, ObjectSpec]:
        """The object classes this world knows, by label (the catalogue with ``objects``)."""
        return self._catalogue

    def _spec(self, label: str) -> ObjectSpec:
        try:
            return self._catalogue[label]
        except KeyError:
            raise ValueError(
                f"unknown object class {label!r}; known: {sorted(self._catalogue)}"
            ) from None

    # -- building -------------------------------------------------------------------------
    def _build(self, robot_x: float) -> None:
        geo = self.geometry
        self._space = pymunk.Space()
        self._robot = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self._robot.position = (robot_x, 0.0)
        y0, y1 = geo.arm_reach_cm
        self._arms = {}
        for side, sign in (("left", -1.0), ("right", 1.0)):
            x = sign * geo.arm_offset_cm
            arm = pymunk.Segment(self._robot, (x, y0), (x, y1), geo.arm_radius_cm)
            arm.friction = 0.3
            arm.filter = _RAISED
            self._arms[side] = arm
        self._space.add(self._robot, *self._arms.values())
        self._down = {"left": False, "right": False}
        self._object = None
        self._direction = 0
        self._counts = {label: {"left": 0, "right": 0} for label in self.classes}

    # -- the experimenter -----------------------------------------------------------------
    def place_object(self, label: str | None = None) -> str:
        """Put an object in front of the robot (a random class of ``classes`` by default).

        Any object already there is taken away first. The object is put down at a random offset and
        angle, clear of lowered arms (after 20 tries that all touch an arm, square in the middle,
        which the default geometry always leaves clear). Any label of
        :data:`~sensorimotor.adapters.sim.objects.OBJECT_CATALOGUE` may be shown, not only
        ``classes``. Returns the label placed.
        """
        rng = self._require_open()
        if label is None:
            label = self.classes[int(rng.integers(len(self.classes)))]
        spec = self._spec(label)
        self.clear_object()
        geo = self.geometry
        centre = (float(self._robot.position.x), geo.object_y_cm)
        obj = None
        for _ in range(_PLACEMENT_TRIES):
            position, angle = random_pose(rng, spec, centre, geo.placement_jitter_cm)
            obj = make_object(self._space, spec, position, angle, geo.friction_decel_cm_s2)
            if not self._space.shape_query(obj.shape):
                break
            obj.remove_from(self._space)
            obj = None
        if obj is None:  # the arms leave no room for a random pose: put it square in the middle
            obj = make_object(self._space, spec, centre, 0.0, geo.friction_decel_cm_s2)
        self._object = obj
        self._counts.setdefault(label, {"left": 0, "right": 0})
        return label

    def clear_object(self) -> None:
        """Take the object away, leaving the table empty."""
        self._require_open()
        if self._object is not None:
            self._object.remove_from(self._space)
            self._object = None

    @property
    def push_counts(self) -> dict[str, dict[str, int]]:
        """Objects pushed away since ``reset``: ``{label: {"left": n, "right": n}}``."""
        return {label: dict(sides) for label, sides in self._counts.items()}

    # -- contract -------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[int, Info]:
        """Start an episode: arms up, an object in front, a static profile as s(0)."""
        options = dict(options or {})
        unknown = set(options) - {"object", "robot_x"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}")
        self._rng = np.random.default_rng(seed)
        self._open = True
        self._build(float(options.get("robot_x", 0.0)))
        self._unseen = 0
        placed = None
        if "object" not in options or options["object"] is not None:
            placed = self.place_object(options.get("object"))
        profile = self._run(self.geometry.arm_steps)
        obs = classify_profile(profile, self.variance_threshold)
        label = self._object.label if self._object is not None else None
        return obs, self._info(label, profile, placed=placed)

    def step(self, action: int) -> tuple[int, int, Info]:
        """Execute ``action``: move (with slip) or move an arm, sampling a profile meanwhile."""
        self._require_open()
        action = check_action(action, self.n_actions)
        label = self._object.label if self._object is not None else None
        executed = self.action_mask()[action]
        blocked = False
        moved = slip = 0.0
        reversed_ = False
        x_before = float(self._object.body.position.x) if self._object is not None else 0.0
        if not executed:
            profile = self._run(self.geometry.arm_steps)
        elif action < 4:
            profile, moved, slip, reversed_ = self._move(action)
        else:
            profile, blocked = self._move_arm(action)
        obs = classify_profile(profile, self.variance_threshold)
        shift = float(self._object.body.position.x) - x_before if self._object is not None else 0.0
        feedback = self.observer.feedback(
            label,
            action,
            blocked=blocked,
            executed=executed,
            left_down=self._down["left"],
            right_down=self._down["right"],
            object_shift_cm=shift,
            in_sight=obs != int(ProfileClass.NOTHING_IN_SIGHT),
        )
        pushed, placed = self._take_pushed_object()
        self._unseen = self._unseen + 1 if obs == 0 else 0
        if placed is None and self.lost_steps is not None and self._unseen >= self.lost_steps:
            if self.raise_arms:
                self._raise_arms()
            placed = self.place_object()  # the experimenter brings an object back into view
            self._unseen = 0
        info = self._info(label, profile, placed=placed, pushed=pushed)
        info.update(executed=executed, blocked=blocked, moved=moved, slip=slip, reversed=reversed_)
        return obs, feedback, info

    def close(self) -> None:
        """Close the world; safe to call twice. ``reset`` opens it again."""
        self._open = False

    # -- state ----------------------------------------------------------------------------
    def action_mask(self) -> tuple[bool, ...]:
        """Which actions are possible now (arm actions depend on the arm state)."""
        return action_mask(self._down["left"], self._down["right"])

    @property
    def arm_state(self) -> int:
        """0 both up, 1 left down, 2 right down, 3 both down."""
        return arm_state(self._down["left"], self._down["right"])

    def _require_open(self) -> np.random.Generator:
        if not self._open or self._rng is None:
            raise RuntimeError("PusherWorld used before reset (or after close)")
        return self._rng

    def _info(
        self,
        label: str | None,
        profile: list[float],
        *,
        placed: str | None,
        pushed: tuple[str, str] | None = None,
    ) -> Info:
        obj = self._object
        return {
            "object": label,
            "action_mask": self.action_mask(),
            "raw": profile,
            "arm_state": self.arm_state,
            "arm_state_label": ARM_STATES[self.arm_state],
            "robot_x": float(self._robot.position.x),
            "object_pose": obj.pose() if obj is not None else None,
            "placed": placed,
            "pushed": pushed,
            "push_counts": self.push_counts,
            "executed": True,
            "blocked": False,
            "moved": 0.0,
            "slip": 0.0,
            "reversed": False,
        }

    # -- physics --------------------------------------------------------------------------
    def _run(self, steps: int) -> list[float]:
        """Advance ``steps`` physics steps, sampling the sonar on the schedule."""
        rng = self._require_open()
        space, robot, read = self._space, self._robot, self._sonar.read
        dt = self.geometry.dt_s
        profile: list[float] = []
        for i, count in enumerate(self._schedules[steps]):
            for _ in range(count):
                profile.append(read(space, (robot.position.x, 0.0), rng))
            if i < steps:
                space.step(dt)
        return profile

    def _move(self, action: int) -> tuple[list[float], float, float, bool]:
        rng = self._require_open()
        geo = self.geometry
        sign = -1 if action in (0, 1) else 1
        nominal = geo.little_cm if action in (0, 2) else geo.hard_cm
        reversed_ = self._direction != 0 and sign != self._direction
        self._direction = sign
        distance = slipped_distance(nominal, reversed_, self.slip, rng)
        x0 = float(self._robot.position.x)
        limit = geo.track_half_length_cm
        target = min(max(x0 + sign * distance, -limit), limit)
        steps = self._steps[action]
        self._robot.velocity = ((target - x0) / (steps * geo.dt_s), 0.0)
        profile = self._run(steps)
        self._robot.velocity = (0.0, 0.0)
        self._robot.position = (target, 0.0)
        self._space.reindex_shapes_for_body(self._robot)
        return profile, target - x0, nominal - distance, reversed_

    def _move_arm(self, action: int) -> tuple[list[float], bool]:
        side = "left" if action in (4, 5) else "right"
        arm = self._arms[side]
        blocked = False
        if action in (5, 7):
            arm.filter = _LOWERED
            if self._space.shape_query(arm):
                arm.filter = _RAISED  # the arm stops short on the object and stays up
                blocked = True
            else:
                self._down[side] = True
        else:
            arm.filter = _RAISED
            self._down[side] = False
        return self._run(self.geometry.arm_steps), blocked

    def _take_pushed_object(self) -> tuple[tuple[str, str] | None, str | None]:
        """Take an object pushed far enough away and put a new one; (pushed, placed)."""
        obj = self._object
        if obj is None:
            return None, None
        shift = float(obj.body.position.x) - obj.placed_x
        if abs(shift) < self.geometry.push_distance_cm:
            return None, None
        side = "right" if shift > 0 else "left"
        self._counts.setdefault(obj.label, {"left": 0, "right": 0})[side] += 1
        if self.raise_arms:
            self._raise_arms()
        return (obj.label, side), self.place_object()

    def _raise_arms(self) -> None:
        """The experimenter lifts both arms (before putting a new object down)."""
        for arm in self._arms.values():
            arm.filter = _RAISED
        self._down = {"left": False, "right": False}

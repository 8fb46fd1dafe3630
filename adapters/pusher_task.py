"""The pusher task (Maye & Engel, ICRA 2011, III-B), shared by the simulator and the EV3 robot.

What the task is, apart from any physics (no pymunk here): the 8 actions in the paper's order
(:data:`PUSHER_ACTIONS`: 4 locomotion, 4 arm actions), the 4 arm states (:data:`ARM_STATES`), the
action mask (:func:`action_mask`: raising an arm that is up or lowering one that is down is
impossible), which actions move the robot and how far (:func:`locomotion`), which move an arm
(:func:`arm_action`), and the observer's reward rules (:class:`PusherObserver`). Both
:class:`sensorimotor.adapters.sim.pusher.PusherWorld` and
:class:`sensorimotor.adapters.ev3.robot.EV3PusherWorld` use it, so the simulated and the real pusher
cannot drift apart.

The simulated observer (sections II-B and III-B-3).

"The robot received a reward for lowering the left arm or moving to the right with the left arm
lowered, if it was exploring a can, and vice versa for the box. It received a punishment when it
tried to lower an arm with an object underneath." And: "Since the reward conditions are simple
conjunctions of the robot's state and actions, which are both known to the control program, we
implemented the reward mechanism as a sub-function in the program that simulates the stereotyped
behavior of an observer."

The conditioning scheme is data: a :class:`PushRule` per object class says which arm to lower
and which way to move with it lowered; :class:`PusherObserver` applies the rules. A blocked
lowering is a penalty only, never also a reward (the arm did not go down).

What "exploring" an object means here: the object was in sight of the sensor during the action
(at least one echo in its distance profile). An object in sight lies across the sensor's axis,
so it is on the inner side of a lowered arm (it cannot pass through one): a move the right way
with the right arm down is on its way to pushing it. A robot that has left the object behind
earns nothing for moving on.

Moves are rewarded as the paper says, from the robot's state and action alone, not from how far
the object moved. The earlier rule, a move rewarded only if it shifted the object at least
``min_push_cm`` the right way (``moving_needs_push=True``, kept as a setting), sorted at about
chance when it was measured (it was not rerun since): after a push the wrong way, the first move
back only closes the gap between the object and the trailing arm, so for a can it is never
rewarded (the pusher's tests check it) and the schema (II-C) never learnt to turn round.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

__all__ = [
    "ARM_STATES",
    "DEFAULT_RULES",
    "N_ACTIONS",
    "PUSHER_ACTIONS",
    "PushRule",
    "PusherObserver",
    "Side",
    "action_mask",
    "arm_action",
    "arm_state",
    "locomotion",
]

Side = Literal["left", "right"]

PUSHER_ACTIONS: tuple[str, ...] = (
    "little left",
    "hard left",
    "little right",
    "hard right",
    "left arm up",
    "left arm down",
    "right arm up",
    "right arm down",
)
"""The 8 actions in the paper's order: 0-3 locomotion, 4-7 arm actions."""
N_ACTIONS = len(PUSHER_ACTIONS)
ARM_STATES: tuple[str, ...] = ("both up", "left down", "right down", "both down")
"""The 4 arm states, by :func:`arm_state`."""

_MOVES: dict[str, tuple[int, ...]] = {"left": (0, 1), "right": (2, 3)}
_LOWER: dict[str, int] = {"left": 5, "right": 7}
_ARMS: dict[int, tuple[Side, bool]] = {
    4: ("left", False),
    5: ("left", True),
    6: ("right", False),
    7: ("right", True),
}


def action_mask(left_down: bool, right_down: bool) -> tuple[bool, ...]:
    """Which of the 8 actions are possible in this arm state: every move; raising an arm
    only if it is down, lowering it only if it is up."""
    return (True, True, True, True, left_down, not left_down, right_down, not right_down)


def arm_state(left_down: bool, right_down: bool) -> int:
    """0 both up, 1 left down, 2 right down, 3 both down (an index of :data:`ARM_STATES`)."""
    return int(left_down) + 2 * int(right_down)


def locomotion(action: int) -> tuple[int, bool] | None:
    """For a locomotion action, (direction: -1 left or +1 right, hard); else None."""
    if not 0 <= action < 4:
        return None
    return (-1 if action in _MOVES["left"] else 1), action in (1, 3)


def arm_action(action: int) -> tuple[Side, bool] | None:
    """For an arm action, (which arm, True = lower it); else None."""
    return _ARMS.get(action)


@dataclass(frozen=True)
class PushRule:
    """Reward lowering ``arm``, and moving toward ``direction`` while ``arm`` is down."""

    arm: Side
    direction: Side
    lowering_reward: int = 1
    moving_reward: int = 1

    def __post_init__(self) -> None:
        if self.arm not in _LOWER or self.direction not in _MOVES:
            raise ValueError(f"arm and direction must be 'left' or 'right', got {self!r}")
        for value in (self.lowering_reward, self.moving_reward):
            if value not in (-1, 0, 1):
                raise ValueError(f"feedback values must be in {{-1, 0, 1}}, got {value}")


DEFAULT_RULES: Mapping[str, PushRule] = {
    "can": PushRule(arm="left", direction="right"),
    "box": PushRule(arm="right", direction="left"),
}
"""The paper's scheme: cans to the right (left arm), boxes to the left (right arm)."""


def _default_rules() -> dict[str, PushRule]:
    return dict(DEFAULT_RULES)


@dataclass(frozen=True)
class PusherObserver:
    """Feedback of the stereotyped observer; classes without a rule get no reward."""

    rules: Mapping[str, PushRule] = field(default_factory=_default_rules)
    blocked_penalty: int = -1
    needs_sight: bool = True
    """Reward only while the robot is exploring the object: it was in sight during the action.
    False: whenever the object is on the table."""
    moving_needs_push: bool = False
    """Reward a move only if it shifted the object ``min_push_cm`` the right way (the earlier
    rule; it leaves turning round unrewarded, see the module docstring). False (default): the
    paper's rule, a move the right way with the right arm down."""
    min_push_cm: float = 0.5
    """How far a move must shift the object the right way when ``moving_needs_push``."""

    def __post_init__(self) -> None:
        if self.blocked_penalty not in (-1, 0, 1):
            raise ValueError(f"blocked_penalty must be in {{-1, 0, 1}}, got {self.blocked_penalty}")

    def feedback(
        self,
        label: str | None,
        action: int,
        *,
        blocked: bool,
        executed: bool,
        left_down: bool,
        right_down: bool,
        object_shift_cm: float = 0.0,
        in_sight: bool = True,
    ) -> int:
        """Feedback for ``action`` on object ``label``, given the arm state after it.

        ``blocked``: a lowering was stopped by the object (penalty only). ``executed``: False
        for an impossible action that was ignored (no feedback). ``object_shift_cm``: how far
        the object moved along the track during the action (+ is right; used only with
        ``moving_needs_push``). ``in_sight``: the object was in sight during the action.
        """
        if blocked:
            return self.blocked_penalty
        if not executed or label is None:
            return 0
        rule = self.rules.get(label)
        if rule is None or (self.needs_sight and not in_sight):
            return 0
        if action == _LOWER[rule.arm]:
            return rule.lowering_reward
        arm_down = left_down if rule.arm == "left" else right_down
        if not arm_down or action not in _MOVES[rule.direction]:
            return 0
        if self.moving_needs_push:
            sign = 1.0 if rule.direction == "right" else -1.0
            if sign * object_shift_cm < self.min_push_cm:
                return 0
        return rule.moving_reward

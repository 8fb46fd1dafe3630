"""The pusher of section III-B: arms, pushing by contact, blocking, slip, observer, objects."""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np
import pytest

from sensorimotor.adapters.profile import ProfileClass
from sensorimotor.adapters.sim.objects import OBJECT_CATALOGUE
from sensorimotor.adapters.sim.observer import PusherObserver, PushRule
from sensorimotor.adapters.sim.pusher import ARM_STATES, PusherGeometry, PusherWorld
from sensorimotor.adapters.sim.slip import SlipConfig, slipped_distance

LITTLE_LEFT, HARD_LEFT, LITTLE_RIGHT, HARD_RIGHT = 0, 1, 2, 3
LEFT_UP, LEFT_DOWN, RIGHT_UP, RIGHT_DOWN = 4, 5, 6, 7
ALL_CLASSES = ("can", "box", "triangle", "small can", "large can")


def object_x(info: dict[str, Any]) -> float:
    assert info["object_pose"] is not None
    return float(info["object_pose"][0])


@pytest.mark.parametrize("label", ALL_CLASSES)
@pytest.mark.parametrize(
    ("arm", "move", "sign"), [(LEFT_DOWN, HARD_RIGHT, 1), (RIGHT_DOWN, HARD_LEFT, -1)]
)
def test_lowered_arm_pushes_the_object_the_way_the_robot_moves(
    label: str, arm: int, move: int, sign: int
) -> None:
    world = PusherWorld(classes=ALL_CLASSES)
    _, info = world.reset(seed=4, options={"object": label})
    x0 = object_x(info)
    _, _, info = world.step(arm)
    assert not info["blocked"]
    assert object_x(info) == pytest.approx(x0)  # lowering beside it does not touch it
    _, _, info = world.step(move)
    _, _, info = world.step(move)
    assert sign * (object_x(info) - x0) > 3.0
    # the arm moves on the robot: the object keeps touching it, it has not been teleported
    assert abs(object_x(info) - info["robot_x"]) < 7.0


def test_moving_with_arms_up_leaves_the_object_where_it_is() -> None:
    world = PusherWorld()
    _, info = world.reset(seed=1, options={"object": "box"})
    x0 = object_x(info)
    for action in (HARD_RIGHT, HARD_RIGHT, HARD_LEFT, HARD_LEFT, HARD_LEFT):
        _, _, info = world.step(action)
    assert object_x(info) == pytest.approx(x0)


def test_object_pushed_far_enough_is_replaced_and_counted() -> None:
    world = PusherWorld()
    world.reset(seed=2, options={"object": "can"})
    world.step(LEFT_DOWN)
    pushed = None
    for _ in range(10):
        _, _, info = world.step(HARD_RIGHT)
        if info["pushed"] is not None:
            pushed = info
            break
    assert pushed is not None
    assert pushed["pushed"] == ("can", "right")
    assert pushed["object"] == "can"  # the observation came from the pushed can
    assert pushed["placed"] in ("can", "box")
    assert pushed["push_counts"]["can"] == {"left": 0, "right": 1}
    # the new object stands in front of the robot again
    assert abs(object_x(pushed) - pushed["robot_x"]) < 2.0


def test_lowering_onto_the_object_is_blocked_and_penalized_only() -> None:
    # the can is rewarded for the left arm: a blocked left lowering must still be a penalty only
    world = PusherWorld()
    _, info = world.reset(seed=0, options={"object": "can"})
    radius, offset = OBJECT_CATALOGUE["can"].radius, world.geometry.arm_offset_cm
    for _ in range(10):  # move right until the (raised) left arm stands above the can
        if abs(info["robot_x"] - offset - object_x(info)) < radius - 0.5:
            break
        _, _, info = world.step(LITTLE_RIGHT)
    else:
        pytest.fail("the left arm never got above the can")
    pose = info["object_pose"]
    _, feedback, info = world.step(LEFT_DOWN)
    assert info["blocked"]
    assert feedback == -1
    assert info["arm_state"] == 0  # the arm stopped short and stays up
    assert info["action_mask"][LEFT_DOWN]
    assert info["object_pose"] == pytest.approx(pose, abs=1e-9)
    # with the can in front of the sensor, between the arms, the same lowering goes through
    # and is rewarded
    for _ in range(10):
        if abs(info["robot_x"] - object_x(info)) < 1.5:
            break
        _, _, info = world.step(LITTLE_LEFT)
    else:
        pytest.fail("the can never got in front of the sensor")
    _, feedback, info = world.step(LEFT_DOWN)
    assert (info["blocked"], feedback, info["arm_state"]) == (False, 1, 1)


def test_action_mask_follows_the_arm_state() -> None:
    world = PusherWorld()
    _, info = world.reset(seed=0, options={"object": None})
    assert info["arm_state_label"] == "both up"
    assert info["action_mask"] == (True,) * 4 + (False, True, False, True)
    _, _, info = world.step(LEFT_DOWN)
    assert (info["arm_state"], info["arm_state_label"]) == (1, ARM_STATES[1])
    _, _, info = world.step(RIGHT_DOWN)
    assert info["arm_state_label"] == "both down"
    assert info["action_mask"] == (True,) * 4 + (True, False, True, False)
    _, _, info = world.step(LEFT_UP)
    assert info["arm_state_label"] == "right down"


def test_impossible_action_is_a_no_op_without_feedback() -> None:
    world = PusherWorld()
    _, info = world.reset(seed=0, options={"object": "can"})
    x = info["robot_x"]
    _, feedback, info = world.step(LEFT_UP)  # the left arm is already up
    assert not info["executed"]
    assert (feedback, info["arm_state"], info["robot_x"]) == (0, 0, x)
    assert len(info["raw"]) == world.sonar.n_samples


def test_slip_is_larger_after_a_change_of_direction() -> None:
    config = SlipConfig()
    rng = np.random.default_rng(0)
    same = [5.0 - slipped_distance(5.0, False, config, rng) for _ in range(4000)]
    turned = [5.0 - slipped_distance(5.0, True, config, rng) for _ in range(4000)]
    assert np.mean(turned) > np.mean(same) + 0.5
    assert np.std(turned) > np.std(same)


def test_world_slips_more_after_reversing_over_many_seeds() -> None:
    after_same: list[float] = []
    after_turn: list[float] = []
    world = PusherWorld()
    for seed in range(40):
        world.reset(seed=seed, options={"object": None})
        world.step(HARD_RIGHT)
        actions = np.random.default_rng(seed).choice([LITTLE_LEFT, LITTLE_RIGHT], size=10)
        for action in actions:
            _, _, info = world.step(int(action))
            (after_turn if info["reversed"] else after_same).append(info["slip"])
            assert abs(info["moved"]) == pytest.approx(2.0 - info["slip"])
    assert len(after_turn) > 50 and len(after_same) > 50
    assert np.mean(after_turn) > np.mean(after_same) + 0.4


def test_observer_rewards_cans_right_and_boxes_left() -> None:
    world = PusherWorld()
    world.reset(seed=3, options={"object": "can"})
    assert world.step(LEFT_DOWN)[1] == 1
    assert world.step(HARD_RIGHT)[1] == 1
    assert world.step(LITTLE_LEFT)[1] == 0
    world.reset(seed=3, options={"object": "box"})
    assert world.step(LEFT_DOWN)[1] == 0
    assert world.step(LITTLE_RIGHT)[1] == 0
    assert world.step(RIGHT_DOWN)[1] == 1
    world.step(HARD_LEFT)  # after the change of direction the gears take up slack first
    _, feedback, info = world.step(HARD_LEFT)
    assert feedback == 1 and info["object_pose"][0] < -2.0
    world.reset(seed=3, options={"object": None})
    assert world.step(LEFT_DOWN)[1] == 0
    assert world.step(HARD_RIGHT)[1] == 0  # arm down, moving right, but nothing pushed


def test_moving_the_right_way_with_the_arm_down_is_rewarded_while_exploring() -> None:
    # the paper's rule: a conjunction of the robot's state and action, whatever the object did
    observer = PusherObserver()
    kwargs = {"blocked": False, "executed": True, "left_down": True, "right_down": False}
    assert observer.feedback("can", HARD_RIGHT, object_shift_cm=3.0, **kwargs) == 1
    assert observer.feedback("can", HARD_RIGHT, object_shift_cm=0.0, **kwargs) == 1
    assert observer.feedback("can", LITTLE_RIGHT, **kwargs) == 1
    assert observer.feedback("can", HARD_LEFT, object_shift_cm=-3.0, **kwargs) == 0
    assert observer.feedback("box", HARD_RIGHT, **kwargs) == 0  # wrong arm and way for a box
    # exploring: nothing for a can that is out of sight, for lowering or for moving
    assert observer.feedback("can", HARD_RIGHT, in_sight=False, **kwargs) == 0
    assert observer.feedback("can", LEFT_DOWN, in_sight=False, **kwargs) == 0
    anywhere = PusherObserver(needs_sight=False)
    assert anywhere.feedback("can", HARD_RIGHT, in_sight=False, **kwargs) == 1


def test_the_earlier_rule_rewards_only_moves_that_push() -> None:
    observer = PusherObserver(moving_needs_push=True)
    kwargs = {"blocked": False, "executed": True, "left_down": True, "right_down": False}
    assert observer.feedback("can", HARD_RIGHT, object_shift_cm=3.0, **kwargs) == 1
    assert observer.feedback("can", HARD_RIGHT, object_shift_cm=0.1, **kwargs) == 0
    assert observer.feedback("can", HARD_RIGHT, object_shift_cm=-3.0, **kwargs) == 0
    assert observer.feedback("can", HARD_LEFT, object_shift_cm=-3.0, **kwargs) == 0


def turning_round_rewarded(observer: PusherObserver, label: str, seeds: int = 20) -> float:
    """Share of first moves back, after pushing ``label`` the wrong way, that are rewarded."""
    wrong, back = (HARD_LEFT, HARD_RIGHT) if label == "can" else (HARD_RIGHT, HARD_LEFT)
    world = PusherWorld(observer=observer)
    rewarded = 0
    for seed in range(seeds):
        world.reset(seed=seed, options={"object": label})
        world.step(LEFT_DOWN)
        world.step(RIGHT_DOWN)
        world.step(wrong)
        world.step(wrong)
        rewarded += world.step(back)[1] == 1
    return rewarded / seeds


def test_turning_round_after_pushing_the_wrong_way_is_rewarded() -> None:
    # both arms down, object pushed the wrong way: the first move back only closes the gap to
    # the other arm. The paper's rule rewards it; the earlier push-only rule never did for a
    # can, which is what kept the agent pushing everything one way (observer docstring)
    assert turning_round_rewarded(PusherObserver(), "can") == 1.0
    assert turning_round_rewarded(PusherObserver(), "box") >= 0.9
    assert turning_round_rewarded(PusherObserver(moving_needs_push=True), "can") == 0.0


def test_reward_rules_are_settings() -> None:
    flipped = PusherObserver(rules={"can": PushRule(arm="right", direction="left")})
    world = PusherWorld(observer=flipped)
    world.reset(seed=3, options={"object": "can"})
    assert world.step(LEFT_DOWN)[1] == 0
    assert world.step(RIGHT_DOWN)[1] == 1
    assert world.step(HARD_LEFT)[1] == 1
    world.reset(seed=3, options={"object": "box"})
    assert world.step(RIGHT_DOWN)[1] == 0  # no rule for the box any more


def test_observer_never_rewards_a_blocked_lowering() -> None:
    observer = PusherObserver()
    kwargs = {"executed": True, "left_down": False, "right_down": False}
    assert observer.feedback("can", LEFT_DOWN, blocked=True, **kwargs) == -1
    assert observer.feedback("can", LEFT_DOWN, blocked=False, **kwargs) == 1
    with pytest.raises(ValueError):
        PushRule(arm="up", direction="left")  # type: ignore[arg-type]


def surface_counts(label: str, seeds: int = 12) -> Counter[int]:
    """Profile classes of moves made while the object is in front of the sensor."""
    world = PusherWorld(classes=(label,))
    counts: Counter[int] = Counter()
    for seed in range(seeds):
        _, info = world.reset(seed=seed, options={"object": label})
        rng = np.random.default_rng(seed)
        for _ in range(40):
            gap = object_x(info) - info["robot_x"]
            action = (LITTLE_RIGHT if gap > 0 else LITTLE_LEFT) if abs(gap) > 2 else rng.integers(4)
            obs, _, info = world.step(int(action))
            counts[obs] += 1
    return counts


def test_can_reads_mostly_uneven_and_box_mostly_even_but_not_always() -> None:
    can, box = surface_counts("can"), surface_counts("box")
    uneven, even = ProfileClass.UNEVEN_SURFACE, ProfileClass.EVEN_SURFACE
    assert can[uneven] > can[even] > 0
    assert box[even] > 3 * box[uneven] > 0


def test_classes_setting_and_place_object() -> None:
    world = PusherWorld(classes=("triangle", "small can", "large can"))
    seen = {world.reset(seed=s)[1]["object"] for s in range(30)}
    assert seen == {"triangle", "small can", "large can"}
    assert world.place_object("box") == "box"  # the experimenter may show any known object
    _, _, info = world.step(LITTLE_LEFT)
    assert info["object"] == "box"
    world.clear_object()
    _, _, info = world.step(LITTLE_RIGHT)
    assert info["object"] is None and info["object_pose"] is None
    assert info["raw"] == [float("inf")] * len(info["raw"])
    with pytest.raises(ValueError, match="unknown object class"):
        world.place_object("chair")
    with pytest.raises(ValueError, match="unknown object class"):
        PusherWorld(classes=("can", "chair"))


def test_place_object_before_reset_raises() -> None:
    with pytest.raises(RuntimeError, match="before reset"):
        PusherWorld().place_object("can")


def test_physics_step_is_fixed() -> None:
    geo = PusherGeometry()
    assert geo.move_steps(geo.little_cm) == 20
    assert geo.move_steps(geo.hard_cm) == 50
    with pytest.raises(ValueError):
        PusherGeometry(dt_s=0.0)


def test_experimenter_puts_objects_down_clear_of_lowered_arms() -> None:
    geometry = PusherGeometry(placement_jitter_cm=5.0)
    world = PusherWorld(geometry=geometry)
    world.reset(seed=0, options={"object": None})
    world.step(LEFT_DOWN)
    world.step(RIGHT_DOWN)
    clearance = OBJECT_CATALOGUE["can"].radius + geometry.arm_radius_cm
    xs = []
    for _ in range(60):
        world.place_object("can")
        _, _, info = world.step(LEFT_DOWN)  # impossible now: a no-op that reports the pose
        assert not info["executed"]
        x = object_x(info) - info["robot_x"]
        xs.append(x)
        assert abs(abs(x) - geometry.arm_offset_cm) > clearance - 1e-6
    assert max(xs) - min(xs) > 2.0  # the placements do vary


@pytest.mark.parametrize("raise_arms", [False, True])
def test_experimenter_may_raise_the_arms_for_a_new_object(raise_arms: bool) -> None:
    world = PusherWorld(raise_arms=raise_arms)
    world.reset(seed=2, options={"object": "can"})
    world.step(LEFT_DOWN)
    world.step(RIGHT_DOWN)
    for _ in range(10):
        _, _, info = world.step(HARD_RIGHT)
        if info["pushed"] is not None:
            break
    else:
        pytest.fail("the can was never pushed away")
    placed = info["placed"]
    assert placed is not None
    assert info["arm_state_label"] == ("both up" if raise_arms else "both down")
    _, feedback, info = world.step(LEFT_DOWN)  # possible again only if the arms were raised
    assert info["executed"] == raise_arms
    assert feedback == (1 if raise_arms and placed == "can" else 0)

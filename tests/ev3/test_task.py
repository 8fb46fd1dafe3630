"""The pusher task shared by the simulator and the EV3 robot (adapters/pusher_task.py)."""

from __future__ import annotations

from sensorimotor.adapters import pusher_task as task
from sensorimotor.adapters.ev3.robot import EV3PusherWorld
from sensorimotor.adapters.sim import observer
from sensorimotor.adapters.sim.pusher import PusherWorld


def test_actions_arm_states_and_the_mask() -> None:
    assert task.N_ACTIONS == 8 and len(task.ARM_STATES) == 4
    assert task.action_mask(False, False) == (True,) * 4 + (False, True, False, True)
    assert task.action_mask(True, True) == (True,) * 4 + (True, False, True, False)
    assert [task.arm_state(left, right) for right in (False, True) for left in (False, True)] == [
        0,
        1,
        2,
        3,
    ]
    assert [task.locomotion(a) for a in range(5)] == [
        (-1, False),
        (-1, True),
        (1, False),
        (1, True),
        None,
    ]
    assert [task.arm_action(a) for a in (3, 4, 5, 6, 7)] == [
        None,
        ("left", False),
        ("left", True),
        ("right", False),
        ("right", True),
    ]


def test_both_worlds_use_the_one_task() -> None:
    assert PusherWorld.action_labels is task.PUSHER_ACTIONS is EV3PusherWorld.action_labels
    assert observer.PusherObserver is task.PusherObserver  # the old import path still works
    world = PusherWorld()
    _, info = world.reset(seed=1)
    assert info["action_mask"] == task.action_mask(False, False)
    _, _, info = world.step(5)
    if not info["blocked"]:
        assert info["action_mask"] == task.action_mask(True, False) and info["arm_state"] == 1

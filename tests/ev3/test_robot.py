"""The EV3 world on a fake brick: the World contract's types, the penalty, stopping safely."""

from __future__ import annotations

import math
import threading
from dataclasses import replace

import numpy as np
import pytest

from sensorimotor.adapters.ev3.fake import FakeBrick
from sensorimotor.adapters.ev3.robot import EV3PusherWorld
from sensorimotor.adapters.world import REQUIRED_INFO_KEYS
from tests.waiting import wait_until

ARM_OFFSET_CM = 6.5
"""Where the sim's geometry puts each arm, right and left of the sensor axis."""


def test_observations_feedback_and_info_follow_the_world_contract(
    fake: FakeBrick, world: EV3PusherWorld
) -> None:
    obs, info = world.reset(seed=1)
    assert type(obs) is int and 0 <= obs < 5 and info["object"] == fake.body.placed[0]
    rng = np.random.default_rng(1)
    seen: set[int] = set()
    for t in range(60):
        mask = world.action_mask()
        action = int(rng.choice([a for a in range(8) if mask[a]]))
        obs, feedback, info = world.step(action)
        assert type(obs) is int and 0 <= obs < 5, t
        assert type(feedback) is int and feedback in (-1, 0, 1)
        assert set(REQUIRED_INFO_KEYS) <= set(info)
        assert isinstance(info["action_mask"], tuple) and len(info["action_mask"]) == 8
        assert all(isinstance(x, float) and x > 0 for x in info["raw"])
        assert info["samples"] == len(info["raw"]) >= 5
        assert not info["timed_out"] and info["executed"]
        seen.add(obs)
    assert len(seen) >= 3  # the profiles differ: in sight, out of sight, surfaces
    for bad in (-1, 8, 1.0, "0", None, True):
        with pytest.raises(ValueError):
            world.step(bad)  # type: ignore[arg-type]
    world.close()
    with pytest.raises(RuntimeError):
        world.step(0)
    world.close()


def test_a_lowered_arm_pushes_and_earns_the_rules_rewards(
    fake: FakeBrick, world: EV3PusherWorld
) -> None:
    world.reset(seed=0)
    with fake.state() as body:
        body.place_object("can", dx=0.0)  # square in the middle, between the arms
    _, feedback, info = world.step(5)  # left arm down: the can's arm
    assert (feedback, info["blocked"], info["arm_state"]) == (1, False, 1)
    assert info["object"] == info["placed"] == "can"
    with fake.state() as body:
        assert body.arm_down("left") and body.arm_angle("left") == pytest.approx(90, abs=1)
    _, feedback, info = world.step(3)  # hard right, pushing the can with the left arm
    assert feedback == 1 and info["action_mask"][4]
    _, feedback, info = world.step(1)  # hard left: the wrong way for a can
    assert feedback == 0
    _, feedback, info = world.step(4)  # left arm up
    assert (feedback, info["arm_state"]) == (0, 0)
    with fake.state() as body:
        assert not body.arm_down("left") and abs(body.arm_angle("left")) < 2


def test_an_arm_lowered_onto_the_object_is_a_penalty_and_goes_back_up(
    fake: FakeBrick, world: EV3PusherWorld
) -> None:
    world.reset(seed=0)
    with fake.state() as body:
        body.place_object("box", dx=ARM_OFFSET_CM)  # right under the right arm
    _, feedback, info = world.step(7)  # right arm down
    assert feedback == -1 and info["blocked"]
    assert info["arm_state"] == 0 and info["action_mask"][7]  # counted as up: may try again
    with fake.state() as body:
        assert body.stalls == 1  # the fake's arm stopped short on the box...
        assert abs(body.arm_angle("right")) < 2  # ...and was driven back up
        assert not body.running()
        right = body.motors["D"]
    assert right.stops >= 1  # the stalled motor was stopped, not left pushing
    assert max(v for _, kind, v in right.history if kind == "stop") < 60  # short of down


def test_with_a_person_giving_rewards_only_the_penalty_comes_from_the_robot(
    fake: FakeBrick,
) -> None:
    config = replace(fake.robot_config(), observer=replace(fake.config.observer, rewards="person"))
    with EV3PusherWorld(config) as world:
        world.reset(seed=0, options={"object": "can"})
        with fake.state() as body:
            body.place_object("can", dx=0.0)
        assert world.step(5)[1] == 0  # the rules would reward this
        with fake.state() as body:
            body.place_object("box", dx=-ARM_OFFSET_CM)
        assert world.step(4)[1] == 0
        _, feedback, info = world.step(5)
        assert feedback == -1 and info["blocked"]


def test_request_stop_stops_the_motors_at_once(fake: FakeBrick) -> None:
    """What Ctrl-C does: a flag; the sampling loop stops every motor at its next sample.

    The stop is requested once the brick reports the drive motor turning (a signal, not a
    timer), and the move is long (about 20 brick seconds), so a busy machine cannot let the move
    end first; "at once" is read off the motor: stopped well before the move's end."""
    config = fake.robot_config()
    slow = replace(config, drive=replace(config.drive, speed=1, timeout_s=30.0))

    def stop_when_turning() -> None:
        def turning() -> bool:
            with fake.state() as body:
                return "B" in body.running()

        wait_until(turning, what="the drive motor turning")
        world.request_stop()

    with EV3PusherWorld(slow) as world:
        world.reset(seed=0)
        stopper = threading.Thread(target=stop_when_turning, daemon=True)
        stopper.start()
        _, feedback, info = world.step(3)  # hard right at 1 %: a long move
        stopper.join()
        assert info["interrupted"] and feedback == 0
        with fake.state() as body:
            assert not body.running()
            drive = body.motors["B"]
            assert drive.history[-1][1] == "stop"
            assert 0 <= drive.tacho < 95  # stopped before the end of the move (102 degrees)


def test_close_stops_every_motor_and_reset_reconnects(
    fake: FakeBrick, world: EV3PusherWorld
) -> None:
    world.reset(seed=0)
    world.step(5)
    stops = {p: m.stops for p, m in fake.body.motors.items()}
    world.close()
    world.close()
    assert all(m.stops == stops[p] + 1 for p, m in fake.body.motors.items())  # once: all four
    assert not world.transport.connected
    obs, info = world.reset(seed=0)
    assert fake.connections == 2 and 0 <= obs < 5
    assert info["arm_state"] == 0  # the arms count as up where they stand at reset
    assert not math.isnan(info["raw"][0])

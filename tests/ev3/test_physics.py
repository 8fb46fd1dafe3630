"""The fake brick's body: motor degrees move the robot and the arms of the pusher's physics."""

from __future__ import annotations

import math

import pytest

from sensorimotor.adapters.ev3.physics import FakePusherBrick
from sensorimotor.adapters.sim.slip import SlipConfig
from tests.ev3.conftest import fast_robot


def test_drive_degrees_move_the_robot_with_gear_slip() -> None:
    config = fast_robot()
    body = FakePusherBrick(config, seed=0, place=False, slip=SlipConfig(loss=0.0, sd=0.0))
    degrees = config.drive.degrees(5.0)
    body.step_move(0b0110, 30, degrees)  # B and C, both polarity +1: to the right
    body.advance(2.0)
    assert body.robot_x == pytest.approx(degrees * config.drive.cm_per_degree, rel=1e-6)
    assert body.motors["B"].tacho == pytest.approx(degrees) and not body.running()
    slipping = FakePusherBrick(config, seed=0, place=False)
    slipping.step_move(0b0110, 30, degrees)
    slipping.advance(2.0)
    slipping.step_move(0b0110, -30, degrees)  # back: a reversal slips more
    slipping.advance(2.0)
    assert slipping.motors["B"].tacho == pytest.approx(0.0)
    assert slipping.robot_x != pytest.approx(0.0, abs=0.05)  # the tacho came back, the robot not


def test_an_arm_lowered_onto_an_object_stops_short_and_keeps_pushing() -> None:
    config = fast_robot()
    body = FakePusherBrick(config, seed=0, place=False)
    body.place_object("can", dx=6.5)  # under the right arm (port D, polarity -1)
    body.step_move(0b1000, -20, config.arms.down_deg)
    body.advance(1.0)
    angle = body.arm_angle("right")
    assert 0 < angle < config.arms.down_deg - config.arms.tolerance_deg
    assert body.running() == {"D"} and body.motors["D"].stalled and body.stalls == 1
    assert not body.arm_down("right")
    body.step_move(0b0001, 20, config.arms.down_deg)  # the left arm has room
    body.advance(1.0)
    assert body.arm_down("left") and body.arm_angle("left") == pytest.approx(90)


def test_the_ultrasonic_sees_the_object_and_reports_255_for_nothing() -> None:
    config = fast_robot()
    body = FakePusherBrick(config, seed=0, place=False)
    assert body.read(0) == 255.0
    body.place_object("box", dx=0.0)
    reading = body.read(0)
    assert 10 < reading < 20 and math.isclose(reading * 10, round(reading * 10))  # 0.1 cm
    assert body.device_type(0) == 30 and body.device_type(1) == 126 and body.device_type(17) == 7

"""The fake's VM, frame by frame: memories, conversions, jumps, output programs, errors."""

from __future__ import annotations

import struct

import ev3_dc
import pytest
from ev3_dc import GVX, LCX, LVX

from sensorimotor.adapters.ev3.physics import FakePusherBrick
from sensorimotor.adapters.ev3.vm import BrickInfo, VMError, execute
from tests.ev3.conftest import fast_robot

B = 2  # output bit of port B (a large motor)


@pytest.fixture
def body() -> FakePusherBrick:
    return FakePusherBrick(fast_robot(), seed=0, place=False)


def run(body: FakePusherBrick, ops: bytes, global_mem: int = 0, local_mem: int = 0) -> bytes:
    return execute(ops, global_mem, body, BrickInfo(), local_mem=local_mem)


def test_local_variables_carry_values_between_operations(body: FakePusherBrick) -> None:
    ops = (
        ev3_dc.opMove32_F + LCX(7) + LVX(0)
        + ev3_dc.opMulF + LVX(0) + LVX(0) + LVX(4)
        + ev3_dc.opMoveF_32 + LVX(4) + GVX(0)
        + ev3_dc.opSub32 + GVX(0) + LCX(50) + GVX(4)
    )  # fmt: skip
    assert struct.unpack("<2i", run(body, ops, 8, 8)) == (49, -1)
    with pytest.raises(VMError, match="outside the frame's local memory of 4 bytes"):
        run(body, ops, 8, 4)


def test_conversions_keep_nan_and_saturate(body: FakePusherBrick) -> None:
    ops = (
        ev3_dc.opMove32_F + LCX(0) + LVX(0)
        + ev3_dc.opDivF + LVX(0) + LVX(0) + LVX(4)  # 0 / 0
        + ev3_dc.opMoveF_8 + LVX(4) + GVX(0)
        + ev3_dc.opMove32_8 + LCX(300) + GVX(1)
        + ev3_dc.opMove32_8 + LCX(-300) + GVX(2)
        + ev3_dc.opMoveF_32 + LVX(4) + GVX(4)
        + ev3_dc.opDiv32 + LCX(7) + LCX(0) + GVX(8)  # integer division by zero
    )  # fmt: skip
    reply = run(body, ops, 12, 8)
    assert struct.unpack("<3b", reply[:3]) == (-128, 127, -127)
    assert struct.unpack("<2i", reply[4:]) == (-(2**31), 0)


def test_jumps_are_relative_and_stay_in_the_frame(body: FakePusherBrick) -> None:
    skip = ev3_dc.opMove8_8 + LCX(9) + GVX(0)  # 3 bytes
    ops = ev3_dc.opJr_Gteq32 + LCX(5) + LCX(2) + LCX(len(skip)) + skip
    ops += ev3_dc.opMove8_8 + LCX(1) + GVX(1)
    assert run(body, ops, 2) == bytes((0, 1))  # 5 >= 2: the first move was jumped over
    ops = ev3_dc.opJr_Lt32 + LCX(5) + LCX(2) + LCX(len(skip)) + skip
    assert run(body, ops, 2) == bytes((9, 0))
    with pytest.raises(VMError, match="leaves the frame"):
        run(body, ev3_dc.opJr + LCX(40))


def test_what_the_brick_refuses(body: FakePusherBrick) -> None:
    with pytest.raises(VMError, match="expected a variable for a result"):
        run(body, ev3_dc.opMove8_8 + LCX(1) + LCX(2))
    with pytest.raises(VMError, match="global memory of 1020 bytes"):
        run(body, ev3_dc.opNop, 1020)
    with pytest.raises(VMError, match="local memory of 64 bytes"):
        run(body, ev3_dc.opNop, 0, 64)
    with pytest.raises(VMError, match=r"opcode 0x94 is not supported"):  # opSound
        run(body, ev3_dc.opSound + ev3_dc.BREAK)
    with pytest.raises(VMError, match="nothing to read on input 1"):
        run(body, ev3_dc.opInput_Device + ev3_dc.READY_SI + LCX(0) + LCX(1) + LCX(0) * 2
            + LCX(1) + GVX(0), 4)  # fmt: skip
    with pytest.raises(VMError, match="step counts must be >= 0"):
        run(body, ev3_dc.opOutput_Step_Speed + LCX(0) + LCX(B) + LCX(20) + LCX(-1) + LCX(0) * 3)


def test_ready_holds_the_reply_until_a_ramped_move_is_done(body: FakePusherBrick) -> None:
    ops = ev3_dc.opOutput_Step_Speed + LCX(0) + LCX(B) + LCX(50)
    ops += LCX(20) + LCX(100) + LCX(20) + LCX(1)
    ops += ev3_dc.opOutput_Ready + LCX(0) + LCX(B)
    ops += ev3_dc.opOutput_Test + LCX(0) + LCX(B) + GVX(0)
    ops += ev3_dc.opOutput_Get_Count + LCX(0) + LCX(1) + GVX(4)
    reply = run(body, ops, 8)
    assert struct.unpack("<B3xi", reply) == (0, 140)
    assert body.time > 140 / (0.5 * 1050)  # the ramps made it slower than full speed


def test_time_moves_polarity_and_an_unlimited_run(body: FakePusherBrick) -> None:
    run(body, ev3_dc.opOutput_Polarity + LCX(0) + LCX(B) + LCX(-1))
    run(body, ev3_dc.opOutput_Time_Power + LCX(0) + LCX(B) + LCX(40)
        + LCX(100) + LCX(300) + LCX(100) + LCX(0))  # fmt: skip
    body.advance(0.45)
    assert body.busy(B)
    body.advance(0.1)
    assert not body.busy(B)
    motor = body.motors["B"]
    assert -420 * 0.45 < motor.tacho < -420 * 0.35  # 40 % backwards for 0.4 s at full speed
    run(body, ev3_dc.opOutput_Polarity + LCX(0) + LCX(B) + LCX(0))  # toggle: forwards again
    run(body, ev3_dc.opOutput_Reset + LCX(0) + LCX(B))  # the output's count, not the sensor's
    run(body, ev3_dc.opOutput_Speed + LCX(0) + LCX(B) + LCX(20))
    assert not body.busy(B)  # waits for opOutput_Start
    run(body, ev3_dc.opOutput_Start + LCX(0) + LCX(B))
    body.advance(1.0)
    reply = run(body, ev3_dc.opOutput_Read + LCX(0) + LCX(1) + GVX(0) + GVX(4), 8)
    speed, count = struct.unpack("<b3xi", reply)
    assert speed == 20 and count == pytest.approx(210, abs=3)
    run(body, ev3_dc.opOutput_Stop + LCX(0) + LCX(B) + LCX(1))
    assert not body.busy(B) and motor.tacho == pytest.approx(count - 420 * 0.4, abs=25)

"""The frames: ev3-dc's encoders against the fake's independent decoder, and the wiring check."""

from __future__ import annotations

import struct

import ev3_dc
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sensorimotor.adapters.ev3.bytecodes import Param, read_param
from sensorimotor.adapters.ev3.fake import FakeBrick
from sensorimotor.adapters.ev3.physics import FakePusherBrick
from sensorimotor.adapters.ev3.transport import (
    BrickConnectionError,
    BrickTransport,
    TcpChannel,
    WiringError,
)
from sensorimotor.adapters.ev3.vm import BrickInfo, VMError, execute
from tests.ev3.conftest import fast_robot


@given(st.integers(min_value=-(2**31), max_value=2**31 - 1))
def test_constants_decode_to_what_ev3_dc_encodes(value: int) -> None:
    encoded = ev3_dc.LCX(value)
    assert read_param(encoded + b"\x01", 0) == (Param("const", value), len(encoded))


@given(st.one_of(st.integers(0, 127), st.integers(256, 32767)))
def test_global_variables_decode_to_what_ev3_dc_encodes(offset: int) -> None:
    encoded = ev3_dc.GVX(offset)
    assert read_param(encoded, 0) == (Param("global", offset), len(encoded))


def test_strings_and_local_variables() -> None:
    assert read_param(ev3_dc.LCS("EV3"), 0) == (Param("string", "EV3"), 5)
    assert read_param(ev3_dc.LVX(3), 0) == (Param("local", 3), 1)


class Loopback:
    """A channel that hands frames straight to the fake's interpreter (no sockets)."""

    description = "loopback"

    def __init__(self, body: FakePusherBrick) -> None:
        self.body = body
        self.info = BrickInfo()
        self.sent: list[bytes] = []

    def send(self, ops: bytes, global_mem: int = 0) -> bytes:
        self.sent.append(ops)
        return execute(ops, global_mem, self.body, self.info)

    def close(self) -> None:
        pass


def test_one_combined_sample_reads_distance_tachos_and_busy_flags() -> None:
    config = fast_robot()
    body = FakePusherBrick(config, seed=0)
    loop = Loopback(body)
    link = BrickTransport(config, channel_factory=lambda _c: loop)
    link.connect()
    link.move({"A": 90, "B": -41}, speed=20, power=True, brake=True)
    body.advance(0.1)
    sample = link.sample()
    assert len(loop.sent) == 3  # port types, the move, one sample
    assert sample.busy == {"A": True, "B": True, "C": False, "D": False}
    assert 0 < sample.tachos["A"] < 90 and -41 < sample.tachos["B"] < 0
    assert sample.distance_cm == pytest.approx(body.read(0), abs=1.0)  # the sonar is noisy
    body.advance(1.0)
    sample = link.sample()
    assert sample.tachos["A"] == pytest.approx(90) and sample.tachos["B"] == pytest.approx(-41)
    assert not any(sample.busy.values())
    volts, percent = link.battery()
    assert volts == pytest.approx(loop.info.volts) and percent == loop.info.battery_percent


def test_a_zero_degree_move_is_never_sent() -> None:
    """The firmware may take zero steps as "no limit"; the fake does, so it would show."""
    config = fast_robot()
    body = FakePusherBrick(config, seed=0)
    loop = Loopback(body)
    link = BrickTransport(config, channel_factory=lambda _c: loop)
    link.connect()
    sent = len(loop.sent)
    link.move({"A": 0, "D": 0}, speed=20, power=False, brake=True)
    assert len(loop.sent) == sent
    raw = ev3_dc.opOutput_Step_Speed + b"".join(ev3_dc.LCX(v) for v in (0, 1, 20, 0, 0, 0, 1))
    execute(raw, 0, body, loop.info)
    body.advance(5.0)
    assert body.running() == {"A"}  # still turning: that is what the guard prevents


def test_unknown_opcodes_and_bad_frames_are_errors() -> None:
    body = FakePusherBrick(fast_robot(), seed=0)
    with pytest.raises(VMError, match="opcode 0x02 is not supported"):
        execute(b"\x02", 0, body, BrickInfo())
    with pytest.raises(VMError, match="outside the frame's global memory of 2 bytes"):
        execute(ev3_dc.opUI_Read + ev3_dc.GET_VBATT + ev3_dc.GVX(0), 2, body, BrickInfo())
    with pytest.raises(VMError, match="malformed frame"):
        execute(ev3_dc.opOutput_Stop + ev3_dc.LCX(0), 0, body, BrickInfo())


@pytest.mark.parametrize(
    ("wiring", "message"),
    [
        ({"B": 30}, "no motor on port B (drive): the brick reports type 30 there"),
        ({"A": None}, "no motor on port A (left_arm): the brick reports nothing there"),
        ({"1": None, "3": 30}, "no EV3 ultrasonic sensor on port 1: the brick reports nothing"),
    ],
)
def test_a_wrong_port_is_named(wiring: dict[str, int | None], message: str) -> None:
    with FakeBrick(fast_robot(), beacon=False, wiring=wiring) as brick:
        link = BrickTransport(brick.robot_config("tcp"))
        with pytest.raises(WiringError) as caught:
            link.connect()
        assert message in str(caught.value)
        assert not link.connected


def test_tcp_unlock_needs_the_serial_and_replies_carry_the_counter() -> None:
    with FakeBrick(fast_robot(), beacon=False) as brick:
        with pytest.raises(BrickConnectionError, match=r"did not unlock .*host its serial"):
            TcpChannel(brick.address, "00:16:53:00:00:00", 1.0)
        channel = TcpChannel(brick.address, brick.host, 1.0)
        try:
            reply = channel.send(ev3_dc.opUI_Read + ev3_dc.GET_LBATT + ev3_dc.GVX(0), 1)
            assert struct.unpack("<B", reply) == (brick.info.battery_percent,)
            assert brick.nudges >= 0 and brick.connections == 1 and brick.rejected == 1
        finally:
            channel.close()

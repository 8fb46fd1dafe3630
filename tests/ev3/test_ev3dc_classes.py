"""ev3-dc's own classes (``EV3``, ``Motor``, ``Ultrasonic``) drive the fake brick over WiFi.

Their frames use local variables, float arithmetic, a conditional jump, ramps in degrees and in
milliseconds, unlimited runs, busy tests and both tacho counters; each test checks what the
client saw against what the fake's physics did. The fake runs 40 times faster than a brick.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import ev3_dc
import pytest
from ev3_dc.exceptions import DirCmdError

from sensorimotor.adapters.ev3.fake import FakeBrick
from tests.ev3.conftest import TIME_SCALE
from tests.waiting import wait_until


@pytest.fixture
def ev3(wifi_brick: FakeBrick) -> Iterator[ev3_dc.EV3]:
    wifi_brick.info.errors.clear()
    with wifi_brick.state() as body:  # nothing in the way of the arms
        body.clear_object()
    brick = ev3_dc.EV3(protocol=ev3_dc.WIFI, host=wifi_brick.host)
    try:
        yield brick
    finally:
        brick.__exit__(None, None, None)


def until(done: Callable[[], bool]) -> None:
    wait_until(done, "the brick got there", every=0.002)


def test_a_step_move_with_ramps_turns_the_motor_and_moves_the_robot(
    wifi_brick: FakeBrick, ev3: ev3_dc.EV3
) -> None:
    with ev3_dc.Motor(ev3_dc.PORT_B, ev3_obj=ev3) as motor:
        with wifi_brick.state() as body:
            x0, angle0 = body.robot_x, body.motors["B"].angle
        assert motor.position == 0  # the constructor cleared the tacho count
        # after construction ev3-dc moves to a target position: opMove32_F, opSubF, opMath ABS,
        # opDivF, opMulF, opMoveF_8, opMoveF_32, opAdd32, opSub32, opJr_Gteq32 on locals
        motor.start_move_by(180, speed=2, ramp_up=30, ramp_down=30, brake=True)
        assert motor.busy  # about 9 brick seconds: 0.2 s here
        until(lambda: not motor.busy)
        assert motor.position == pytest.approx(180, abs=1)
        with wifi_brick.state() as body:
            turned = body.motors["B"].angle - angle0
            moved = body.robot_x - x0
        assert turned == pytest.approx(180, abs=1)
        nominal = 180 * wifi_brick.config.drive.cm_per_degree  # only B drives: C half of it
        assert 0.3 * nominal < moved < 0.6 * nominal
        motor.start_move_by(-90, speed=20)  # from the target position, back
        until(lambda: not motor.busy)
        assert motor.position == pytest.approx(90, abs=1)
        # the short move: step2 < 0, so the jump is not taken and the ramps are shared out
        motor.start_move_by(20, speed=20, ramp_up=15, ramp_down=15)
        until(lambda: not motor.busy)
        assert motor.position == pytest.approx(110, abs=1)
    assert not wifi_brick.info.errors
    assert {0x3B, 0x17, 0x8D, 0x1F, 0x1B, 0x3C, 0x3E, 0x12, 0x16, 0x7A} <= set(
        wifi_brick.info.opcodes
    )


def test_move_to_and_move_by_as_tasks(wifi_brick: FakeBrick, ev3: ev3_dc.EV3) -> None:
    with ev3_dc.Motor(ev3_dc.PORT_C, ev3_obj=ev3, speed=40) as motor:
        task = motor.move_to(-120, brake=True)
        task.start()
        task.join()
        assert motor.position == pytest.approx(-120, abs=1) and not motor.busy
        motor.move_by(60).start(thread=False)
        assert motor.position == pytest.approx(-60, abs=1)
        with wifi_brick.state() as body:
            assert body.motors["C"].tacho == pytest.approx(-60, abs=1)
    assert not wifi_brick.info.errors


def test_a_time_move_and_an_unlimited_run(wifi_brick: FakeBrick, ev3: ev3_dc.EV3) -> None:
    with ev3_dc.Motor(ev3_dc.PORT_A, ev3_obj=ev3) as motor:  # the medium motor of the left arm
        motor.start_move_for(8.0, speed=10, direction=-1)  # opOutput_Time_Speed, ms ramps
        assert motor.busy
        until(lambda: not motor.busy)
        with wifi_brick.state() as body:
            (started, _, _), (ended, done, _) = body.motors["A"].history[-2:]
            turned = body.motors["A"].tacho
        assert done == "done" and ended - started == pytest.approx(8.0, abs=0.02)
        # 10 % of 1560 deg/s for 7.7 s, and on average a bit more than half of it in the ramps
        assert -1260 < turned < -1190 and motor.position == round(turned)
        motor.position = 0  # opOutput_Clr_Count: the sensor's count, not the shaft
        assert motor.position == 0
        motor.start_move(speed=5)  # a time move of 596 hours
        until(lambda: motor.position > 30)
        assert motor.busy
        motor.stop(brake=True)
        assert not motor.busy
        stopped = motor.position
        time.sleep(0.5 / TIME_SCALE)
        assert motor.position == stopped
    assert not wifi_brick.info.errors


def test_the_ultrasonic_sees_an_object_put_in_front(wifi_brick: FakeBrick, ev3: ev3_dc.EV3) -> None:
    with ev3_dc.Ultrasonic(ev3_dc.PORT_1, ev3_obj=ev3) as sonar:
        assert sonar.distance is None  # the table is empty: no echo (255)
        with wifi_brick.state() as body:
            body.place_object("box", dx=0.0)
            expected = body.read(0) / 100
        metres = sonar.distance
        assert metres is not None and metres == pytest.approx(expected, abs=0.02)
        assert 0.1 < metres < 0.25


def test_the_brick_s_settings_and_its_error_reply(wifi_brick: FakeBrick, ev3: ev3_dc.EV3) -> None:
    battery = ev3.battery
    assert battery.voltage == pytest.approx(wifi_brick.info.volts)
    assert battery.current == pytest.approx(wifi_brick.info.amps)
    ev3.volume = 20  # opInfo SET_VOLUME
    ev3.sleep = 0  # opInfo SET_MINUTES
    ev3.name = "Pusher"  # opCom_Set SET_BRICKNAME, a string parameter
    assert ev3.battery.percentage == wifi_brick.info.battery_percent  # the three had no reply
    assert (wifi_brick.info.volume, wifi_brick.info.sleep_minutes) == (20, 0)
    assert wifi_brick.info.name == "Pusher"
    with pytest.raises(DirCmdError):  # the brick's error reply: opcode 0x02 is opProgram_Stop
        ev3.send_direct_cmd(b"\x02" + ev3_dc.LCX(1), global_mem=1)
    with pytest.raises(DirCmdError):  # a read beyond the frame's global memory
        ev3.send_direct_cmd(ev3_dc.opUI_Read + ev3_dc.GET_VBATT + ev3_dc.GVX(4), global_mem=4)
    assert len(wifi_brick.info.errors) == 2
    wifi_brick.info.name = "FakeEV3"

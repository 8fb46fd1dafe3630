"""The real ev3-dc client over the WiFi handshake (UDP beacon on 3015, unlock, frames).

The client binds UDP port 3015 without SO_REUSEADDR, so one such test at a time per machine:
the tests share the module fixture ``wifi_brick`` of conftest.py, which holds a file lock and
skips, with the reason, when the port is taken by something else.
"""

from __future__ import annotations

import ctypes.util
import socket
import time

import ev3_dc
import pytest
import zenoh

from sct_model.events import ObsEvent
from sensorimotor.adapters.ev3.check import check_robot
from sensorimotor.adapters.ev3.config import RobotConfig
from sensorimotor.adapters.ev3.fake import FakeBrick
from sensorimotor.adapters.ev3.transport import (
    LIBUSB_INSTALL,
    LIBUSB_MISSING,
    BrickConnectionError,
    open_channel,
)
from sensorimotor.services.bridge import run_world
from sensorimotor.services.link import AgentLink
from sensorimotor.services.service import SMCService
from sensorimotor.store.recorder import InMemoryRecorder
from tests.ev3.conftest import connect_world
from tests.waiting import CEILING_S, wait_until


def test_ev3_dc_connects_through_the_beacon_and_reads_the_fake(wifi_brick: FakeBrick) -> None:
    ev3 = ev3_dc.EV3(protocol=ev3_dc.WIFI, host=wifi_brick.host)
    try:
        assert ev3.host == wifi_brick.host
        types = ev3.sensors_as_dict  # ev3-dc's own introspection frame
        assert types[ev3_dc.PORT_1] == ev3_dc.EV3_ULTRASONIC and types[ev3_dc.PORT_2] is None
        assert types[ev3_dc.PORT_B_SENSOR] == types[ev3_dc.PORT_C_SENSOR] == 7
        assert types[ev3_dc.PORT_A_SENSOR] == types[ev3_dc.PORT_D_SENSOR] == 8
        assert ev3.name == "FakeEV3" and ev3.system.fw_version == "V1.09H"
        assert ev3.network.ip_adr == "127.0.0.1"
        assert ev3.battery.percentage == wifi_brick.info.battery_percent
        sensor = ev3_dc.Ultrasonic(ev3_dc.PORT_1, ev3_obj=ev3)
        metres = sensor.distance
        with wifi_brick.state() as body:
            expected = body.read(0) / 100
        assert metres is not None and metres == pytest.approx(expected, abs=0.02)
        del sensor
        assert ev3_dc.Motor(ev3_dc.PORT_A, ev3_obj=ev3).position == 0
    finally:
        ev3.__exit__(None, None, None)
    assert wifi_brick.connections == 1 and not wifi_brick.info.errors
    wait_until(lambda: wifi_brick.nudges > 0, "the client's answer to the beacon")
    assert wifi_brick.nudges == 1  # the client's answer to the beacon


def test_the_whole_path_over_wifi_to_the_service(
    wifi_brick: FakeBrick, session: zenoh.Session
) -> None:
    """EV3 world -> ev3-dc over WiFi -> fake brick -> physics -> profile -> events -> service."""
    recorder = InMemoryRecorder()
    with SMCService(session, recorder, service_id="wifi") as service:
        world = connect_world(wifi_brick, "wifi")
        try:
            with AgentLink(session, "ev3-wifi") as link:
                report = run_world(world, link, steps=40, seed=1, run="wifi")
            assert world.transport.description.startswith("WiFi brick " + wifi_brick.host)
        finally:
            world.close()
        assert service.wait_idle(CEILING_S)
    assert report.steps == 40 and service.stats.actions == 41
    obs = [s.event for s in recorder.read() if isinstance(s.event, ObsEvent)]
    assert len(obs) == 41 and all(e.raw and len(e.raw) >= 5 for e in obs)
    assert not wifi_brick.info.errors


def test_a_silent_brick_times_out_through_ev3_dc_s_own_socket(wifi_brick: FakeBrick) -> None:
    """The WiFi channel uses ev3-dc's public API only; its socket gets the timeout at birth."""
    config = RobotConfig().with_brick(transport="wifi", host=wifi_brick.host, timeout_s=0.3)
    channel = open_channel(config)
    try:
        reply = channel.send(ev3_dc.opUI_Read + ev3_dc.GET_LBATT + ev3_dc.GVX(0), 1)
        assert reply == bytes((wifi_brick.info.battery_percent,))
        wifi_brick.latency_s = 3.0
        started = time.monotonic()
        with pytest.raises(BrickConnectionError, match="lost the connection to the WiFi brick"):
            channel.send(ev3_dc.opUI_Read + ev3_dc.GET_LBATT + ev3_dc.GVX(0), 1)
        assert time.monotonic() - started < 2.5  # the 0.3 s timeout, not the late reply
        with pytest.raises(BrickConnectionError, match="is closed"):
            channel.send(ev3_dc.opUI_Read + ev3_dc.GET_LBATT + ev3_dc.GVX(0), 1)
    finally:
        wifi_brick.latency_s = 0.0
        channel.close()
    assert socket.getdefaulttimeout() is None  # put back after the connect
    wait_until(lambda: not wifi_brick.connected, "the fake notices the client went away")


def test_usb_without_libusb_says_so() -> None:
    """pyusb's "No backend available" becomes a hint to install libusb; with libusb (and no
    brick plugged in) ev3-dc finds no brick."""
    with pytest.raises(BrickConnectionError) as caught:
        open_channel(RobotConfig().with_brick(transport="usb", timeout_s=1.0)).close()
    message = str(caught.value)
    lines: list[str] = []
    report = check_robot(RobotConfig().with_brick(timeout_s=1.0), say=lines.append)
    assert len(report.problems) == 1 and len(lines) == 2  # the problem and its fix, once
    if ctypes.util.find_library("usb-1.0") is None:
        assert message.startswith("USB needs the libusb library") and "libusb-1.0-0" in message
        assert message.count("No backend available") == 1
        assert lines == [
            f"✗ connect: {LIBUSB_MISSING}",
            f"  fix: {LIBUSB_INSTALL}",
        ]
    else:
        assert "no EV3 brick found over USB" in message
        assert lines[1].startswith("  fix: plug the brick in")

"""``sct ev3 check`` and ``sct ev3 run`` with ``--fake``: the brick in process, the bus real."""

from __future__ import annotations

import argparse
import signal
import socket
import threading
from pathlib import Path

import pytest

from sensorimotor.adapters.ev3.check import check_robot
from sensorimotor.adapters.ev3.config import RobotConfigError, load_robot
from sensorimotor.adapters.ev3.fake import FakeBrick
from sensorimotor.cli import ev3
from sensorimotor.cli.errors import UsageError
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.service import SMCService
from sensorimotor.store.recorder import InMemoryRecorder
from tests.ev3.conftest import TIME_SCALE, fast_robot
from tests.waiting import CEILING_S

FAST_ROBOT = f"""
[brick]
timeout_s = 2.0
[sensor]
sample_hz = {25 * TIME_SCALE}
[drive]
timeout_s = 3.0
[arms]
timeout_s = 3.0
[fake]
time_scale = {TIME_SCALE}
seed = 4
"""


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="sct")
    ev3.register(parser.add_subparsers(dest="command"))
    return parser.parse_args(["ev3", *argv])


def robot_file(tmp_path: Path, text: str = FAST_ROBOT) -> str:
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return str(path)


def test_check_with_a_fake_brick_lists_the_ports_and_moves_each_motor(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = parse("check", "--fake", "--robot", robot_file(tmp_path))
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "port 1: EV3 ultrasonic sensor  (ultrasonic)" in out
    assert "port A: medium motor  (left arm)" in out and "port 2: nothing" in out
    for port, role in (("B", "drive 1"), ("C", "drive 2"), ("A", "left arm")):
        assert f"motor {port} ({role}): turned +30 of +30 degrees and back to +0" in out
    assert "motor D (right arm): turned -30 of -30 degrees and back to +0" in out  # to down
    assert "battery: 7.90 V, 80 %" in out and "all as the robot file says" in out
    assert "left arm: down (90 of 90 degrees) and up again; now both up" in out
    assert "right arm: down (90 of 90 degrees) and up again; now both up" in out
    assert "ultrasonic (port 1): 1" in out  # the fake puts a can in front: cm, not "no echo"


def test_check_shows_the_blocked_stop_of_an_arm_and_each_problem_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = parse("check", "--fake", "--robot", robot_file(tmp_path), "--blocked", "left")
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "left arm: blocked (stopped short, feedback -1), raised again; now both up" in out
    assert "as expected" in out
    # a blocked arm that was not expected: one problem, printed once, with what to fix
    with FakeBrick(fast_robot(), beacon=False, place=False) as brick:
        with brick.state() as body:
            body.place_object("box", dx=body.geometry.arm_offset_cm)  # under the right arm
        lines: list[str] = []
        report = check_robot(brick.robot_config(), say=lines.append)
    assert len(report.problems) == 1
    problem, fix = report.problems[0]
    assert problem.startswith("right arm: blocked") and "down_deg" in fix
    assert lines.count(f"✗ {problem}") == 1 and lines.count(f"  fix: {fix}") == 1


def test_run_with_a_fake_brick_speaks_the_bus_like_sct_sim(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    recorder = InMemoryRecorder()
    with (
        open_session(BusSettings(listen=(endpoint,))) as session,
        SMCService(session, recorder, service_id="cli") as service,
    ):
        args = parse(
            "run", "--fake", "--robot", robot_file(tmp_path), "--steps", "30",
            "--agent", "robot1", "--run", "cli-run", "--connect", endpoint,
        )  # fmt: skip
        assert args.func(args) == 0
        assert service.wait_idle(CEILING_S)
        assert service.stats.actions == 31
    err = capsys.readouterr().err
    assert "ev3 run cli-run: 30 steps" in err
    kinds = [s.event.kind for s in recorder.read()]
    assert kinds[0] == "run" and kinds[-1] == "end" and kinds.count("obs") == 31


def test_robot_file_mistakes_and_a_missing_robot_are_one_line_errors(tmp_path: Path) -> None:
    args = parse("run", "--steps", "1")
    with pytest.raises(UsageError, match="--robot FILE is required"):
        args.func(args)
    bad = robot_file(tmp_path, "[ports]\nright_arm = 'E'\n")
    args = parse("check", "--robot", bad)
    with pytest.raises(RobotConfigError, match=r"\[ports\] right_arm port 'E' is not one of"):
        args.func(args)


def test_check_names_a_port_that_is_not_as_the_robot_file_says() -> None:
    with FakeBrick(fast_robot(), beacon=False, wiring={"D": None, "4": 30}) as brick:
        report = check_robot(brick.robot_config())
    assert not report.ok
    assert [problem for problem, _ in report.problems] == [
        "wiring: no motor on port D (right_arm): the brick reports nothing there"
        " (a motor is type 7 or 8)"
    ]
    assert "change [ports]" in report.problems[0][1]
    assert "port 4: EV3 ultrasonic sensor" in report.lines
    assert "port D: nothing  (right arm)" in report.lines


def test_ctrl_c_stops_the_run_and_ends_it_on_the_bus(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    recorder = InMemoryRecorder()
    before = signal.getsignal(signal.SIGINT)
    with (
        open_session(BusSettings(listen=(endpoint,))) as session,
        SMCService(session, recorder, service_id="cli") as service,
    ):
        args = parse("run", "--fake", "--robot", robot_file(tmp_path), "--connect", endpoint)
        timer = threading.Timer(0.5, signal.raise_signal, args=(signal.SIGINT,))
        timer.start()
        try:
            assert args.func(args) == 130  # as after any Ctrl-C (it was 0, as if it ran out)
        finally:
            timer.cancel()
        assert service.wait_idle(CEILING_S)
    assert "stopped by Ctrl-C" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGINT) is before  # the handler is put back
    events = [s.event for s in recorder.read()]
    assert events[-1].kind == "end" and 0 < sum(e.kind == "obs" for e in events) < 10_000


def test_check_says_what_to_fix_when_nothing_answers(tmp_path: Path) -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]  # closed again: nothing listens there
    text = f"[brick]\ntransport = 'tcp'\nhost = '00:16:53:00:00:01'\naddress = '127.0.0.1:{port}'\n"
    config = load_robot(robot_file(tmp_path, text))
    lines: list[str] = []
    report = check_robot(config, say=lines.append)
    assert len(report.problems) == 1 and len(lines) == 2
    assert lines[0].startswith("✗ connect: could not connect to the TCP brick")
    assert lines[1].startswith("  fix: check [brick] address")


@pytest.mark.parametrize(
    ("transport", "extra", "loads"),
    [
        ("usb", (), True),
        ("wifi", (), True),
        ("bluetooth", (), False),  # the MAC is required: the file says so when loaded
        ("bluetooth", ("--host", "00:16:53:42:2B:99"), True),
        ("tcp", ("--host", "00:16:53:42:2B:99", "--address", "10.0.0.7:5555"), True),
    ],
)
def test_init_writes_a_commented_robot_file_for_the_transport(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    transport: str,
    extra: tuple[str, ...],
    loads: bool,
) -> None:
    out = tmp_path / "robot.toml"
    args = parse("init", "--transport", transport, "--out", str(out), *extra)
    assert args.func(args) == 0
    text = out.read_text()
    assert f'transport = "{transport}"' in text and text.count("#") > 40  # commented
    printed = capsys.readouterr().out
    assert f"wrote {out} (transport {transport})" in printed
    if loads:
        config = load_robot(out)
        assert config.brick.transport == transport and "edit it before use" not in printed
    else:
        assert "edit it before use: robot.toml: [brick] host is required" in printed
    with pytest.raises(UsageError, match="exists; give another --out FILE, or --force"):
        args.func(args)
    args = parse("init", "--transport", transport, "--out", str(out), "--force", *extra)
    assert args.func(args) == 0


def test_run_records_a_trace_that_replays(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    trace = tmp_path / "run.jsonl"
    with (
        open_session(BusSettings(listen=(endpoint,))) as session,
        SMCService(session, InMemoryRecorder(), service_id="cli") as service,
    ):
        args = parse(
            "run", "--fake", "--robot", robot_file(tmp_path), "--steps", "15",
            "--connect", endpoint, "--trace", str(trace),
        )  # fmt: skip
        assert args.func(args) == 0
        assert service.wait_idle(CEILING_S)
    assert f"trace {trace} (" in capsys.readouterr().err
    args = parse("replay", str(trace))
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "run.jsonl: 15 steps" in out and "sees the same as recorded" in out
    lines = trace.read_text().splitlines()
    broken = tmp_path / "broken.jsonl"
    broken.write_text("\n".join(line for line in lines if '"mark":"step"' not in line[:40]))
    args = parse("replay", str(broken))
    assert args.func(args) == 1
    assert "differs: " in capsys.readouterr().out
    with pytest.raises(UsageError, match="does not exist"):
        args = parse("replay", str(tmp_path / "none.jsonl"))
        args.func(args)

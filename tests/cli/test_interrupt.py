"""Ctrl-C ends a long-running command quietly with status 130, on a terminal and off it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.store.errors import LogError
from sensorimotor.store.log import SqlLog
from tests.cli.terminal import terminal
from tests.ports import free_port
from tests.synthetic import walk_events
from tests.waiting import CEILING_S, wait_for_token, wait_until

CTRL_C = b"\x03"


def test_demo_on_a_terminal(tmp_path: Path) -> None:
    with terminal(["demo", "--steps", "200000", "--db", "d.db"], str(tmp_path)) as term:
        assert term.wait_for("agent pusher", CEILING_S), term.text[-2000:]
        wait_until(lambda: logged(tmp_path / "d.db") > 0, "the demo's first events in d.db")
        term.press(CTRL_C)
        code = term.finish(CEILING_S)
    assert code == 130, term.text[-2000:]
    assert "Traceback" not in term.text and "KeyError" not in term.text
    assert "stopped by Ctrl-C" in term.text
    assert logged(tmp_path / "d.db") > 0  # what was logged stays


def logged(db: Path) -> int:
    """How many events the log ``db`` holds (0 while it is not there)."""
    try:
        with SqlLog.open(str(db), create=False) as log:
            return log.last_seq()
    except LogError:
        return 0


def test_demo_off_a_terminal(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "sensorimotor.cli.main", "demo", "--steps", "200000"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stderr is not None
        assert "learning:" in proc.stderr.readline()  # the plain progress line
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=CEILING_S)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err


def test_live_monitor_waiting_on_a_terminal(tmp_path: Path) -> None:
    port = free_port()
    args = ["monitor", "--connect", f"tcp/127.0.0.1:{port}"]
    with terminal(args, str(tmp_path)) as term:
        assert term.wait_for("waiting for `sct serve`", CEILING_S), term.text
        term.press(CTRL_C)
        assert term.finish(CEILING_S) == 130
    assert "Traceback" not in term.text


def test_playback_on_a_terminal(tmp_path: Path) -> None:
    db = tmp_path / "walk.db"
    with SqlLog.open(str(db)) as log:
        log.append(list(walk_events(3000, run="w1", agent="walker", seed=2)))
    with terminal(["monitor", "--log", str(db)], str(tmp_path), cols=80, rows=24) as term:
        assert term.wait_for("agent walker", CEILING_S), term.text[-2000:]
        term.press(b" ")
        assert term.wait_for("paused", CEILING_S)
        term.press(CTRL_C)
        assert term.finish(CEILING_S) == 130
    assert "Traceback" not in term.text
    with terminal(["monitor", "--log", str(db)], str(tmp_path)) as term:
        assert term.wait_for("agent walker", CEILING_S)
        term.press(b"q")
        assert term.finish(CEILING_S) == 0


def test_tail_off_a_terminal(tmp_path: Path) -> None:
    db = tmp_path / "walk.db"
    with SqlLog.open(str(db)) as log:
        log.append(list(walk_events(20, run="w1", agent="walker", seed=2)))
    proc = subprocess.Popen(
        [sys.executable, "-m", "sensorimotor.cli.main", "tail", "--db", str(db), "--since", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ},
    )
    assert proc.stdout is not None
    assert proc.stdout.readline().startswith("{")  # it is up and following the log
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=CEILING_S)
    assert proc.returncode == 130 and "Traceback" not in err


def test_sim_waiting_for_the_service(tmp_path: Path) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with open_session(BusSettings(listen=(endpoint,))) as session:  # a bus with no service
        proc = subprocess.Popen(
            [sys.executable, "-m", "sensorimotor.cli.main", "sim", "pusher",
             "--connect", endpoint],
            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            wait_for_token(session, "sct/live/adapter/**", "`sct sim` up, waiting for a service")
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=CEILING_S)
        finally:
            proc.kill()
    assert proc.returncode == 130 and "Traceback" not in err and "error" not in err


def test_an_experiment_stopped_by_ctrl_c_says_where_its_log_is(tmp_path: Path) -> None:
    out = tmp_path / "results"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sensorimotor.cli.main", "experiment", "fig4", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_until(lambda: logged(out / "fig4.db") > 0, "the first events of fig4", every=0.1)
        # once, in a CI run, the first Ctrl-C went unheeded (suspected: it fell inside a
        # physics callback, which swallows the exception); a user presses again
        err = ""
        for _ in range(int(CEILING_S / 3)):
            proc.send_signal(signal.SIGINT)
            try:
                _out, err = proc.communicate(timeout=3)
                break
            except subprocess.TimeoutExpired:
                continue
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert f"stopped by Ctrl-C; no results written; the log so far is {out / 'fig4.db'}" in err
    assert not (out / "fig4.json").exists()

"""Ctrl-C in a command that runs a world (sim, render, ev3 run) exits 130 with one line that
says what was kept, as ``sct demo`` does; a real ``sct serve`` answers the adapters."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from sensorimotor.store.log import SqlLog
from tests.cli.test_interrupt import free_port

SCT = [sys.executable, "-m", "sensorimotor.cli.main"]


def _lines_until(proc: subprocess.Popen[str], text: str, limit_s: float = 60.0) -> list[str]:
    """stderr lines of ``proc`` up to the first that holds ``text`` (a readiness signal)."""
    assert proc.stderr is not None
    seen: list[str] = []
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        seen.append(line)
        if text in line:
            return seen
    raise AssertionError(f"no {text!r} in: {''.join(seen)[-2000:]}")


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    """A running ``sct serve`` on a free loopback port: (endpoint, its log)."""
    folder = tmp_path_factory.mktemp("serve")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    db = folder / "s.db"
    proc = subprocess.Popen(
        [*SCT, "serve", "--db", str(db), "--listen", endpoint],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
    )
    try:
        _lines_until(proc, " up: zenoh ")
        yield endpoint, db
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=30)


def _steps_logged(db: Path, agent: str) -> int:
    with SqlLog.open(str(db), create=False, readonly=True, follow=True) as log:
        return sum(1 for s in log.read(agent=agent) if s.event.kind == "action")


def _interrupt_once_running(argv: list[str], db: Path, agent: str, cwd: Path) -> tuple[int, str]:
    """Start ``argv``, wait until its agent has steps in the service's log, press Ctrl-C."""
    proc = subprocess.Popen(
        [*SCT, *argv], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        deadline = time.monotonic() + 90
        while _steps_logged(db, agent) < 5:
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline, "no steps logged"
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    return proc.returncode, err


@pytest.mark.parametrize("world", ["pusher", "arena"])
def test_sim_stopped_by_ctrl_c(world: str, service: tuple[str, Path], tmp_path: Path) -> None:
    endpoint, db = service
    agent = f"ctrl-c-{world}"
    argv = ["sim", world, "--connect", endpoint, "--agent", agent, "--steps", "10000000"]
    code, err = _interrupt_once_running(argv, db, agent, tmp_path)
    assert code == 130, err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines[-1].startswith(f"sct sim {world}: stopped by Ctrl-C; run "), err
    assert "steps in the service's log" in lines[-1]


def test_ev3_run_stopped_by_ctrl_c(service: tuple[str, Path], tmp_path: Path) -> None:
    endpoint, db = service
    argv = ["ev3", "run", "--fake", "--connect", endpoint, "--agent", "ctrl-c-ev3"]
    argv += ["--steps", "10000000", "--trace", str(tmp_path / "t.jsonl")]
    code, err = _interrupt_once_running(argv, db, "ctrl-c-ev3", tmp_path)
    assert code == 130, err
    assert "Traceback" not in err
    last = [line for line in err.splitlines() if line.strip()][-1]
    assert last.startswith("sct ev3 run: stopped by Ctrl-C; the motors are stopped; run "), err
    assert f"trace {tmp_path / 't.jsonl'}" in last


def test_render_stopped_by_ctrl_c(tmp_path: Path) -> None:
    out = tmp_path / "w.gif"
    argv = ["render", "pusher", "--steps", "100000", "--window", "1-3000", "--every", "1"]
    proc = subprocess.Popen(
        [*SCT, *argv, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        _lines_until(proc, "Ctrl-C stops")  # its handler is in place
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    last = [line for line in err.splitlines() if line.strip()][-1]
    assert last.startswith("sct render: stopped by Ctrl-C; "), err
    if "frames filmed so far" in last:
        assert out.is_file()
    else:
        assert "no frame was filmed yet" in last and not out.exists()

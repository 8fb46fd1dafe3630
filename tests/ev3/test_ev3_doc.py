"""The snippet of docs/ev3.md that drives the fake brick with ev3-dc's own classes runs as
it is written."""

from __future__ import annotations

import fcntl
import re
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from sensorimotor.adapters.ev3.fake import BEACON_PORT
from tests.ev3.conftest import LOCK

DOC = Path(__file__).resolve().parents[2] / "docs" / "ev3.md"


def snippet() -> str:
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), re.S)
    found = [b for b in blocks if "ev3_dc.EV3(" in b and "FakeBrick" in b]
    assert len(found) == 1, "docs/ev3.md has one ev3-dc snippet"
    return found[0]


@pytest.fixture
def wifi_lock() -> Iterator[None]:
    """The WiFi handshake tests' lock (ev3-dc binds UDP 3015: one client per machine)."""
    with LOCK.open("w") as lock:
        deadline = time.monotonic() + 60.0
        while True:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    pytest.skip(f"another WiFi handshake test holds {LOCK} for over 60 s")
                time.sleep(0.1)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("", BEACON_PORT))
            except OSError as exc:
                pytest.skip(f"UDP port {BEACON_PORT} is taken ({exc}): ev3-dc cannot bind it")
        yield


def test_the_ev3_dc_snippet_runs(wifi_lock: None, tmp_path: Path) -> None:
    pytest.importorskip("ev3_dc")
    script = tmp_path / "snippet.py"
    script.write_text(snippet(), encoding="utf-8")
    done = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr[-2000:]
    drive, sonar = done.stdout.splitlines()[-2:]
    assert re.fullmatch(r"drive at (8[5-9]|9[0-5]) degrees", drive), drive
    metres = float(sonar.rsplit(" ", 2)[1])
    assert 0.05 < metres < 0.5, sonar

"""systemd's notify protocol and the Prometheus metrics: unit tests, then a real ``sct serve``
with a notify socket of the test's own (READY=1, WATCHDOG=1, STOPPING=1 on SIGTERM) and
``--metrics`` scraped while an adapter runs steps through it."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from sensorimotor.services.bridge import run_world
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.link import AgentLink
from sensorimotor.services.notify import Watchdog, notify, watchdog_interval
from tests.services.conftest import free_port
from tests.services.toy import ToyWorld


@pytest.fixture
def listener(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    """A Unix datagram socket standing in for systemd's, and its path."""
    path = str(tmp_path / "notify.sock")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(path)
        yield sock, path


def receive(sock: socket.socket, wanted: str, timeout: float = 60.0) -> list[str]:
    """Datagrams until one holds the line ``wanted``; all of them."""
    got: list[str] = []
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        assert left > 0, f"no {wanted} in time; got {got}"
        sock.settimeout(left)
        try:
            got.append(sock.recv(4096).decode())
        except TimeoutError:
            continue
        if wanted in got[-1].splitlines():
            return got


def test_notify_sends_a_datagram_to_a_path_and_an_abstract_socket(
    listener: tuple[socket.socket, str],
) -> None:
    sock, path = listener
    assert notify("READY=1\nSTATUS=up", {"NOTIFY_SOCKET": path})
    assert receive(sock, "READY=1")[-1] == "READY=1\nSTATUS=up"
    name = f"sct-test-{uuid.uuid4().hex}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as abstract:
        abstract.bind("\0" + name)
        assert notify("WATCHDOG=1", {"NOTIFY_SOCKET": "@" + name})
        assert receive(abstract, "WATCHDOG=1") == ["WATCHDOG=1"]
    assert not notify("READY=1", {})  # started by hand: nothing to tell


def test_watchdog_interval_is_half_of_watchdog_usec() -> None:
    assert watchdog_interval({"WATCHDOG_USEC": "3000000"}) == 1.5
    assert watchdog_interval({}) is None
    assert watchdog_interval({"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": "1"}) is None
    pid = str(os.getpid())
    assert watchdog_interval({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": pid}) == 1.0


def test_watchdog_pings_only_while_the_service_is_alive(
    listener: tuple[socket.socket, str],
) -> None:
    sock, path = listener
    healthy = [True]
    with Watchdog(lambda: healthy[0], interval=0.01, env={"NOTIFY_SOCKET": path}) as dog:
        receive(sock, "WATCHDOG=1")
        receive(sock, "WATCHDOG=1")
        healthy[0] = False
        sent = dog.sent
        # once the check fails no ping follows: wait for several intervals' worth of checks
        deadline = time.monotonic() + 0.3
        while time.monotonic() < deadline:
            time.sleep(0.01)
        assert dog.sent <= sent + 1  # at most one already past its check


@pytest.mark.slow
def test_sct_serve_notifies_systemd_and_serves_metrics(
    tmp_path: Path, listener: tuple[socket.socket, str]
) -> None:
    pytest.importorskip("prometheus_client")  # the metrics extra (in dev)
    sock, path = listener
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    metrics_port = free_port()
    env = {**os.environ, "NOTIFY_SOCKET": path, "WATCHDOG_USEC": "400000"}
    cmd = [
        sys.executable, "-m", "sensorimotor.cli.main", "serve",
        "--db", str(tmp_path / "log.db"), "--listen", endpoint,
        "--metrics", str(metrics_port), "--log-level", "warning",
    ]  # fmt: skip
    with subprocess.Popen(cmd, env=env) as proc:
        try:
            got = receive(sock, "READY=1")
            assert any(line.startswith("STATUS=service ") for g in got for line in g.split("\n"))
            receive(sock, "WATCHDOG=1")
            receive(sock, "WATCHDOG=1")  # again: it is periodic
            with (
                open_session(BusSettings(connect=(endpoint,))) as session,
                AgentLink(session, "metered", timeout=1.0, retries=20) as link,
            ):
                report = run_world(ToyWorld(), link, steps=25, seed=3, run="m")
            assert report.steps == 25
            url = f"http://127.0.0.1:{metrics_port}/metrics"
            with urllib.request.urlopen(url, timeout=30) as reply:
                text = reply.read().decode()
            values = {
                line.split(" ")[0]: float(line.split(" ")[1])
                for line in text.splitlines()
                if line and not line.startswith("#")
            }
            assert values["sct_steps_total"] >= 25
            assert values["sct_agents"] == 0  # the run ended: it left memory
            assert values["sct_log_bytes"] > 0
            assert values["process_resident_memory_bytes"] > 0
            assert values["sct_commit_seconds_count"] >= 1  # every step was committed, and timed
            assert "sct_archive_bytes" in values
            proc.send_signal(signal.SIGTERM)
            receive(sock, "STOPPING=1")
            assert proc.wait(60) == 0
        finally:
            if proc.poll() is None:
                proc.kill()


def test_metrics_flag_refuses_a_bad_port(capsys: pytest.CaptureFixture[str]) -> None:
    from sensorimotor.cli.main import main

    assert main(["serve", "--db", "unused.db", "--metrics", "70000"]) == 2
    assert "--metrics 70000; allowed: a TCP port 0..65535" in capsys.readouterr().err


def test_a_metrics_port_in_use_is_a_usage_error(tmp_path: Path) -> None:
    pytest.importorskip("prometheus_client")
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        cmd = [
            sys.executable, "-m", "sensorimotor.cli.main", "serve",
            "--db", str(tmp_path / "log.db"), "--listen", f"tcp/127.0.0.1:{free_port()}",
            "--metrics", str(port), "--log-level", "warning",
        ]  # fmt: skip
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert f"--metrics {port}: Address already in use; give a free port" in done.stderr
    assert "Traceback" not in done.stderr

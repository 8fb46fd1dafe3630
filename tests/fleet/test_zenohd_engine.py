"""``sct router --engine zenohd``: the native router run with a config file written from the
bus flags.  No zenohd binary is installed here, so a stand-in plays it: a script that reads
the config file it is given with zenoh's own config parser, opens a router with it and routes
real traffic, so a config zenohd could not read fails the test."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import zenoh

from sensorimotor.services.bus import BusSettings, open_session
from tests.fleet.procs import SCT
from tests.ports import free_port
from tests.waiting import CEILING_S, wait_until

STAND_IN = """#!{python}
import json, signal, sys, threading, zenoh
args = sys.argv[1:]
assert args[0] == "--config", args
conf = zenoh.Config.from_file(args[1])
with open({record!r}, "w") as out:
    json.dump({{"argv": args, "config": json.loads(open(args[1]).read()),
               "mode": oct(__import__("os").stat(args[1]).st_mode & 0o777)}}, out)
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
with zenoh.open(conf) as session:
    open({record!r} + ".up", "w").close()
    stop.wait(600)  # until SIGTERM (600 s: a stand-in never left behind)
sys.exit(0)
"""


def stand_in(tmp_path: Path) -> tuple[Path, Path]:
    record = tmp_path / "zenohd-record.json"
    script = tmp_path / "bin" / "zenohd"
    script.parent.mkdir()
    script.write_text(STAND_IN.format(python=sys.executable, record=str(record)))
    script.chmod(0o755)
    return script, record


def wait_for(path: Path, proc: subprocess.Popen[bytes]) -> None:
    wait_until(lambda: path.exists() or proc.poll() is not None, f"{path.name}", every=0.05)
    assert proc.poll() is None, f"sct router exited early with {proc.returncode}"


def test_zenohd_engine_routes_between_clients_and_stops_on_sigterm(tmp_path: Path) -> None:
    script, record = stand_in(tmp_path)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {**os.environ, "PATH": f"{script.parent}{os.pathsep}{os.environ['PATH']}"}
    cmd = [*SCT, "router", "--engine", "auto", "--listen", endpoint]
    with subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE) as proc:
        wait_for(Path(f"{record}.up"), proc)
        seen = json.loads(record.read_text())
        assert seen["config"]["mode"] == "router"
        assert seen["config"]["listen"]["endpoints"] == [endpoint]
        assert seen["config"]["scouting"]["multicast"]["enabled"] is False
        assert seen["mode"] == "0o600"
        got: list[bytes] = []
        arrived = threading.Event()

        def on_sample(sample: zenoh.Sample) -> None:
            got.append(sample.payload.to_bytes())
            arrived.set()

        client = BusSettings(mode="client", connect=(endpoint,))
        with open_session(client) as one, open_session(client) as two:
            sub = one.declare_subscriber("sct/test/ping", on_sample)

            def ping() -> bool:
                two.put("sct/test/ping", b"through zenohd")
                return arrived.wait(0.2)

            wait_until(ping, "a ping through zenohd", every=0)
            sub.undeclare()
        assert got and got[0] == b"through zenohd"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=CEILING_S)
    assert proc.returncode == 0, err.decode()
    assert "zenohd" in err.decode()
    # the config file (it may hold a password) is gone with the router
    assert not Path(seen["argv"][1]).exists()


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--engine", "zenohd"], "no zenohd on PATH"),
        (["--engine", "zenohd", "--zenohd", "/nonexistent/zenohd"], "not an executable"),
        (["--zenohd", "/usr/bin/true"], "--zenohd needs --engine zenohd"),
    ],
)
def test_zenohd_engine_errors_say_what_to_do(
    tmp_path: Path, flags: list[str], message: str
) -> None:
    env = {**os.environ, "PATH": str(tmp_path)}  # no zenohd here
    proc = subprocess.run(
        [*SCT, "router", *flags, "--listen", "tcp/127.0.0.1:1"],
        env=env,
        capture_output=True,
        timeout=CEILING_S,
    )
    assert proc.returncode == 2
    err = proc.stderr.decode()
    assert message in err
    assert "Traceback" not in err

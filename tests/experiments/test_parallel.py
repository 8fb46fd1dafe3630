"""``sct experiment NAME --workers N`` and ``--ray ADDRESS`` give a serial run's log, JSON and
figures; Ctrl-C stops the workers and keeps whole runs; bad values are usage errors."""

from __future__ import annotations

import dataclasses
import re
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from sct_model.events import Event, RunEvent
from sensorimotor.cli.experiment import main as run_experiment
from sensorimotor.cli.main import main
from sensorimotor.experiments import NAMES, experiment
from sensorimotor.experiments.parallel import Workers
from sensorimotor.store.log import SqlLog
from tests.ports import free_port
from tests.services.test_verify_logs import verified
from tests.waiting import CEILING_S

FIG5 = ["--quick", "--seeds", "0-2", "--learn-steps", "600", "--presentations", "4"]
"""Three runs of Fig. 5, small."""


def events(db: Path) -> list[Event]:
    with SqlLog.open(str(db), create=False) as log:
        return [s.event for s in log.read()]


def runs_in(db: Path) -> list[str]:
    return [e.run for e in events(db) if isinstance(e, RunEvent)]


def without_seconds(path: Path) -> bytes:
    """The JSON's bytes, its wall time (``seconds``, the one line that differs) blanked."""
    return re.sub(rb'\n "seconds": [0-9.]+,\n', b'\n "seconds": null,\n', path.read_bytes())


def cli(*argv: str) -> list[str]:
    return [sys.executable, "-m", "sensorimotor.cli.main", *argv]


def test_two_workers_write_the_serial_log_json_and_figures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, serial = tmp_path / "out", tmp_path / "serial"
    assert main(["experiment", "fig5", *FIG5, "--out", str(out)]) == 0
    out.rename(serial)  # the same --out for both: the paths in the JSON are the same
    assert main(["experiment", "fig5", *FIG5, "--out", str(out), "--workers", "2"]) == 0
    assert without_seconds(out / "fig5.json") == without_seconds(serial / "fig5.json")
    pngs = sorted(p.name for p in serial.glob("*.png"))
    assert pngs and pngs == sorted(p.name for p in out.glob("*.png"))
    for name in pngs:  # matplotlib's Agg output is deterministic for the same data
        assert (out / name).read_bytes() == (serial / name).read_bytes(), name
    assert events(out / "fig5.db") == events(serial / "fig5.db")
    assert runs_in(out / "fig5.db") == ["fig5-s0", "fig5-s1", "fig5-s2"]
    assert verified(str(out / "fig5.db"), capsys)["share"] == 1.0


SMALL: dict[str, dict[str, Any]] = {
    "fig3": {"seeds": (0, 1), "explore_steps": 300, "learn_steps": 300, "search_steps": 100,
             "follow_steps": 60},
    "fig4": {"seeds": (0, 1), "steps": 300},
    "fig5": {"seeds": (0, 1), "learn_steps": 300, "presentations": 3},
    "fig6": {"seeds": (0, 1), "steps": 300, "window": 150},
    "beyond": {"seeds": (0,), "steps": 300, "eval_steps": 150, "presentations": 2,
               "studies": ("sorting", "jitter")},
    "baselines": {"seeds": (0,), "steps": 200, "eval_steps": 100, "tune_steps": 150,
                  "strategies": ("schema", "ucb")},
    "recognition": {"seeds": (0, 1), "learn_steps": 300, "presentations": 2,
                    "hmm_iterations": 3},
    "twins": {"seeds": (0, 1), "learn_steps": 300, "presentations": 2, "hmm_iterations": 3},
    "nullmodel": {"seeds": (0, 1), "explore_steps": 200, "permutations": 2},
    "prediction": {"seeds": (0, 1), "learn_steps": 200, "test_steps": 60},
    "sensitivity": {"seeds": (0, 1), "max_steps": 300},
    "active": {"seeds": (0, 1), "pusher_learn_steps": 300, "pusher_presentations": 2,
               "twins_learn_steps": 400, "twins_presentations": 2},
    "planning": {"seeds": (0,), "steps": 200, "eval_steps": 100, "tune_steps": 150,
                 "strategies": ("schema", "planner")},
    "history": {"seeds": (0, 1), "checkpoints": (150, 300), "test_steps": 60},
}  # fmt: skip
"""Each experiment at a size with two runs or more."""


@pytest.fixture(scope="module")
def workers() -> Iterator[Workers]:
    """Two worker processes, shared by the experiments of this module."""
    with Workers(workers=2) as pool:
        yield pool


def test_every_experiment_is_small_here() -> None:
    assert sorted(SMALL) == sorted(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_every_experiment_runs_in_workers_as_serially(
    tmp_path: Path, workers: Workers, name: str
) -> None:
    settings = dataclasses.replace(experiment(name).settings.quick(), **SMALL[name])
    out, serial = tmp_path / "out", tmp_path / "serial"
    run_experiment(name, out, settings, figures=False, progress=False)
    out.rename(serial)
    run_experiment(name, out, settings, figures=False, progress=False, runner=workers)
    name_json = f"{name}.json"
    assert without_seconds(out / name_json) == without_seconds(serial / name_json)
    assert events(out / f"{name}.db") == events(serial / f"{name}.db")
    assert len(runs_in(out / f"{name}.db")) >= 2


def test_ctrl_c_stops_the_workers_and_keeps_whole_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "results"
    argv = ["experiment", "fig5", "--quick", "--seeds", "0-3", "--learn-steps", "1500",
            "--presentations", "4", "--workers", "2", "--no-figures",
            "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cli(*argv), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        said = ""
        while "1 of 4 runs done" not in said:  # off a terminal: a line per run done
            line = proc.stderr.readline()
            assert line, f"the experiment ended before a run was done: {said}"
            said += line
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=CEILING_S)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    db = out / "fig5.db"
    match = re.search(r"the log so far is (\S+): \d+ run\(s\) whole \(([^;]+);", err)
    assert match, err
    assert match[1] == str(db)
    kept = match[2].split(", ")
    assert runs_in(db) == kept  # what it says it kept is there, whole
    assert "fig5-s0" in err and "fig5-s3" in err  # every run is named: kept or not in it
    assert not (out / "fig5.json").exists()
    assert verified(str(db), capsys)["share"] == 1.0


@pytest.mark.parametrize(
    ("flags", "said"),
    [
        (["--workers", "0"], "argument --workers: 0 is out of range; allowed: an integer >= 1"),
        (["--workers", "abc"], "argument --workers: 'abc' is not an integer"),
        (["--workers", "2", "--ray", "local"], "not allowed with argument --workers"),
        (["--ray", "nowhere"], "--ray 'nowhere'; allowed: local, auto, HOST:PORT"),
    ],
)
def test_a_bad_runner_is_a_usage_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], said: str
) -> None:
    argv = ["experiment", "fig5", "--quick", "--out", str(tmp_path), *flags]
    with pytest.raises(SystemExit) as exit_:
        code = main(argv)
        raise SystemExit(code)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert said in err and "Traceback" not in err
    assert not (tmp_path / "fig5.db").exists()


def test_a_cluster_out_of_reach_is_a_usage_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    address = f"127.0.0.1:{free_port()}"  # nothing listens there
    assert main(["experiment", "fig5", "--quick", "--out", str(tmp_path), "--ray", address]) == 2
    err = capsys.readouterr().err
    assert f"--ray {address}: no Ray cluster answers there" in err
    assert not (tmp_path / "fig5.db").exists()


def test_without_ray_installed_ray_is_a_usage_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails, as without the extra
    assert main(["experiment", "fig5", "--quick", "--out", str(tmp_path), "--ray", "local"]) == 2
    assert "pip install 'sensorimotor[ray]'" in capsys.readouterr().err


@pytest.mark.slow  # a local Ray instance starts (about 10-30 s on the loaded 2-core machine)
def test_a_local_ray_cluster_gives_the_serial_results(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, serial = tmp_path / "out", tmp_path / "serial"
    small = [*FIG5[:2], "0-1", *FIG5[3:], "--no-figures"]
    assert main(["experiment", "fig5", *small, "--out", str(out)]) == 0
    out.rename(serial)
    done = subprocess.run(
        cli("experiment", "fig5", *small, "--out", str(out), "--ray", "local"),
        capture_output=True,
        text=True,
        timeout=CEILING_S * 2,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert without_seconds(out / "fig5.json") == without_seconds(serial / "fig5.json")
    assert events(out / "fig5.db") == events(serial / "fig5.db")
    assert verified(str(out / "fig5.db"), capsys)["share"] == 1.0


def test_the_progress_bar_counts_the_runs_done(
    tmp_path: Path, workers: Workers, capsys: pytest.CaptureFixture[str]
) -> None:
    settings = dataclasses.replace(experiment("fig5").settings.quick(), **SMALL["fig5"])
    run_experiment("fig5", tmp_path, settings, figures=False, progress=True, runner=workers)
    err = capsys.readouterr().err
    assert "660/660" in err and "steps, 2/2 runs done" in err, err[-500:]

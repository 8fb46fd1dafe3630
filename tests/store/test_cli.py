"""``sct log`` and ``sct replay``: what they print, where they look, how they fail."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sensorimotor.cli.main import main
from sensorimotor.store.jsonl import write_jsonl
from sensorimotor.store.log import SqlLog
from tests.synthetic import decided_events, walk_events


def sct(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture
def jsonl(tmp_path: Path) -> Path:
    path = tmp_path / "events.jsonl"
    with path.open("w") as fh:
        write_jsonl(walk_events(200, episode=50, label_obs=True), fh)
        write_jsonl(decided_events(100, run="decided"), fh)
    return path


def test_import_info_export_replay(
    tmp_path: Path, jsonl: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = str(tmp_path / "log.db")
    code, out, _ = sct(capsys, "log", "import", str(jsonl), "--db", db)
    n = len(jsonl.read_text().splitlines())
    assert code == 0 and f"{n} new" in out
    code, out, _ = sct(capsys, "log", "import", str(jsonl), "--db", db, "--json")
    assert code == 0 and json.loads(out)["duplicates"] == n

    code, out, _ = sct(capsys, "log", "info", "--db", db, "--json", "--check")
    info = json.loads(out)
    assert code == 0 and info["events"] == n and info["integrity_check"] == "ok"
    assert info["runs"] == ["decided", "run1"]
    assert info["agents"][0]["kinds"]["action"] == 200 and info["agents"][0]["episodes"] == 4
    code, out, _ = sct(capsys, "log", "info", "--db", db)
    assert code == 0 and "run1" in out and "decided" in out

    out_file = tmp_path / "back.jsonl"
    code, _, err = sct(capsys, "log", "export", "--db", db, "--out", str(out_file))
    assert code == 0 and f"exported {n} events" in err
    exported = [json.loads(x) for x in out_file.read_text().splitlines()]
    assert [d.pop("seq") for d in exported] == list(range(1, n + 1))
    assert all(isinstance(d.pop("at_ms"), int) for d in exported)
    assert exported == [json.loads(x) for x in jsonl.read_text().splitlines()]
    code, out, _ = sct(capsys, "log", "export", "--db", db, "--run", "decided", "--upto", "900")
    assert code == 0 and all(json.loads(x)["run"] == "decided" for x in out.splitlines())

    code, out, _ = sct(capsys, "replay", "--db", db, "--history", "1,2,3,4,5", "--json")
    report = json.loads(out)
    assert code == 0 and report["last_seq"] == n
    agent = report["agents"][0]
    assert list(agent["histories"]) == ["1", "2", "3", "4", "5"]
    assert agent["histories"]["1"]["smcs"] > 0 and agent["histories"]["5"]["contexts"] > 0
    assert report["timeline"]["run1/agent1"][-1]["belief"]["1"].keys() == {"cup", "ball"}

    code, out, _ = sct(capsys, "replay", "--db", db, "--run", "decided", "--verify", "--json")
    assert code == 0 and json.loads(out)["determinism"]["share"] == 1.0
    code, out, _ = sct(capsys, "replay", "--db", db, "--run", "decided", "--verify")
    assert code == 0 and "100 of 100 recorded actions" in out
    code, out, _ = sct(capsys, "replay", "--db", db, "--upto", "100", "--json")
    assert code == 0 and json.loads(out)["folded_events"] == 100


def test_replay_with_the_mixture_belief(
    tmp_path: Path, jsonl: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--history 1,2,3,mix``: the belief over the history lengths mixed beside each h's, in
    the report, the timeline and the printed summary; ``mix`` alone: each run's own h."""
    db = str(tmp_path / "log.db")
    assert sct(capsys, "log", "import", str(jsonl), "--db", db)[0] == 0
    code, out, _ = sct(capsys, "replay", "--db", db, "--history", "1,2,3,mix", "--json")
    report = json.loads(out)
    assert code == 0
    agent = next(a for a in report["agents"] if a["run"] == "run1")
    assert list(agent["histories"]) == ["1", "2", "3"]
    assert agent["belief_mix"].keys() == {"cup", "ball"}
    assert abs(sum(agent["belief_mix"].values()) - 1.0) < 1e-12
    assert report["timeline"]["run1/agent1"][-1]["belief_mix"] == agent["belief_mix"]
    assert report["version_tag"].endswith("/h=1,2,3/belief=window:10:0.01:mix:2.0")
    code, plain, _ = sct(capsys, "replay", "--db", db, "--history", "1,2,3", "--json")
    before = next(a for a in json.loads(plain)["agents"] if a["run"] == "run1")
    assert "belief_mix" not in before and before["belief"] == agent["belief"]
    code, out, _ = sct(capsys, "replay", "--db", db, "--history", "mix", "--belief", "leaky")
    assert code == 0 and "belief, h mixed: " in out
    argv = ("--history", "mix", "--run", "decided", "--verify", "--json")
    code, out, _ = sct(capsys, "replay", "--db", db, *argv)
    report = json.loads(out)
    assert code == 0 and report["determinism"]["share"] == 1.0
    assert report["version_tag"].endswith("/h=run/belief=window:10:0.01:mix:2.0")


def test_db_defaults_to_env_then_sct_db(
    tmp_path: Path, jsonl: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("SCT_DB", raising=False)
    assert sct(capsys, "log", "import", str(jsonl))[0] == 0
    assert (tmp_path / "sct.db").is_file()
    monkeypatch.setenv("SCT_DB", str(tmp_path / "other.db"))
    assert sct(capsys, "log", "import", str(jsonl))[0] == 0
    assert (tmp_path / "other.db").is_file()
    code, out, _ = sct(capsys, "log", "info", "--json")
    assert code == 0 and json.loads(out)["log"].endswith("other.db")


def test_postgresql_url(pg_url: str, jsonl: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert sct(capsys, "log", "import", str(jsonl), "--db", pg_url)[0] == 0
    code, out, _ = sct(capsys, "replay", "--db", pg_url, "--json", "--history", "1,2")
    assert code == 0 and list(json.loads(out)["agents"][0]["histories"]) == ["1", "2"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["log", "info", "--db", "{tmp}/absent.db"], "no event log at"),
        (["replay", "--db", "{tmp}/absent.db"], "no event log at"),
        (["replay", "--db", "{tmp}/text.db"], "not an SQLite database"),
        (["log", "export", "--db", "{tmp}/text.db"], "not an SQLite database"),
        (["log", "import", "{tmp}/absent.jsonl", "--db", "{tmp}/new.db"], "no such file"),
        (["log", "import", "{tmp}/bad.jsonl", "--db", "{tmp}/new.db"], "bad.jsonl:2: not JSON"),
        (["replay", "--db", "{tmp}/log.db", "--history", "1,x"], "--history"),
        (["replay", "--db", "{tmp}/log.db", "--history", "0"], "--history"),
        (["replay", "--db", "{tmp}/log.db", "--run", "nobody"], "no events of run"),
        (["replay", "--db", "{tmp}/log.db", "--history", "1,2,mixed"], "or run (each run's own)"),
        (["replay", "--db", "{tmp}/log.db", "--history", "1,mix,mix"], "mix given twice"),
        (["replay", "--db", "{tmp}/log.db", "--history", "run,2"], "run with history lengths"),
        (
            ["replay", "--db", "{tmp}/log.db", "--history", "mix", "--belief", "none"],
            "--belief none",
        ),
        (["log", "info", "--db", "mysql://u@h/db"], "not supported"),
    ],
)
def test_user_mistakes_are_one_line_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    (tmp_path / "text.db").write_text("not a database\n")
    (tmp_path / "bad.jsonl").write_text('{"kind":"end","run":"r","agent":"a"}\n{oops\n')
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        log.append(list(walk_events(10)))
    code, _, err = sct(capsys, *(a.replace("{tmp}", str(tmp_path)) for a in argv))
    assert code == 2
    assert message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "new.db").exists()
    assert (tmp_path / "text.db").read_text() == "not a database\n"


def test_the_replay_report_at_80_columns(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Each run's line is one line (it was a table title, wrapped at the table's width), and
    an episode is counted in the singular."""
    from sct_model.events import ObsEvent, RunEvent

    monkeypatch.setenv("COLUMNS", "80")
    db = str(tmp_path / "r.db")
    run = RunEvent(
        run="one", agent="a", world="w", n_actions=2, n_sensors=2, histories=(1,), seed=0
    )
    with SqlLog.open(db) as log:
        log.append([run, ObsEvent(run="one", agent="a", t=0, s=0, object="cup")])
    assert main(["replay", "--db", db]) == 0
    out = capsys.readouterr().out
    assert "one / a (w): 0 steps, 1 episode, 0 rewards, 0 penalties\n" in out
    assert all(len(line) <= 80 for line in out.splitlines())


def test_log_info_fits_80_columns(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """At 80 columns the counts per kind go below the table instead of wrapping in it."""
    monkeypatch.setenv("COLUMNS", "80")
    db = str(tmp_path / "i.db")
    with SqlLog.open(db) as log:
        log.append(decided_events(30, episode=10))
    assert main(["log", "info", "--db", db]) == 0
    out = capsys.readouterr().out
    assert all(len(line) <= 80 for line in out.splitlines())
    assert any(
        line.startswith("run1 / agent1: run 1, obs 33, action 30") for line in out.splitlines()
    )


def test_names_in_a_log_are_printed_as_they_are_not_as_markup(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Any peer on an open bus picks run, agent, world and object names: rich markup in them
    ("[/w]") made `sct replay` fail on the log and `sct log info` print other names."""
    from sct_model.events import ActionEvent, ObsEvent, RunEvent

    db = str(tmp_path / "m.db")
    ids = {"run": "r[x]", "agent": "[bold]x"}
    with SqlLog.open(db) as log:
        log.append(
            [
                RunEvent(**ids, world="[/w]", n_actions=2, n_sensors=2, histories=(1,), seed=0),
                ObsEvent(**ids, t=0, s=0, object="[/o]"),
                ActionEvent(**ids, t=0, a=0, episode=1),
            ]
        )
    assert main(["replay", "--db", db]) == 0
    assert "r[x] / [bold]x ([/w])" in capsys.readouterr().out
    assert main(["log", "info", "--db", db]) == 0
    out = capsys.readouterr().out
    assert "r[x]" in out and "[bold]x" in out

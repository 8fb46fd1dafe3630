"""Outputs as users give them: an export into a FIFO (or ``-``) is a stream that never
replaces its target, a new file gets the mode the umask gives, ``make demo`` twice says what
it does with the log already there."""

from __future__ import annotations

import json
import os
import stat
import threading
from pathlib import Path

import pytest

from sensorimotor.cli.main import main
from tests.test_error_table import good_log


def _drain(fifo: Path, into: list[bytes]) -> threading.Thread:
    def read() -> None:
        with fifo.open("rb") as fh:  # blocks until the writer opens it
            into.append(fh.read())

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    return reader


@pytest.mark.parametrize("fmt", ["jsonl", "mcap"])
def test_an_export_into_a_fifo_writes_into_it_and_leaves_it_a_fifo(
    fmt: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = good_log(tmp_path / "g.db")
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = _drain(fifo, got)
    assert main(["log", "export", "--db", str(db), "--out", str(fifo), "--format", fmt]) == 0
    reader.join(30)
    assert stat.S_ISFIFO(fifo.stat().st_mode)  # not replaced by a regular file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.db", "pipe"]  # no temporary file
    data = got[0]
    if fmt == "jsonl":
        assert len(data.decode().splitlines()) == 401
    else:
        import io

        from mcap.reader import make_reader

        from sensorimotor.store.mcap import event_topic

        topics = [c.topic for _s, c, _m in make_reader(io.BytesIO(data)).iter_messages()]
        assert topics.count(event_topic("obs")) == 200 and topics.count(event_topic("run")) == 1
    assert "exported 401 events" in capsys.readouterr().err


def test_an_export_to_dash_writes_stdout(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = good_log(tmp_path / "g.db")
    assert main(["log", "export", "--db", str(db), "--out", "-", "--kind", "run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [json.loads(line)["kind"] for line in lines] == ["run"]


def test_an_exported_file_gets_the_mode_of_the_umask(tmp_path: Path) -> None:
    db = good_log(tmp_path / "g.db")
    old = os.umask(0o022)
    try:
        for name in ("g.jsonl", "g.mcap"):
            assert main(["log", "export", "--db", str(db), "--out", str(tmp_path / name)]) == 0
            assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o644, name
        (tmp_path / "g.jsonl").chmod(0o600)  # a file replaced keeps its own mode
        assert main(["log", "export", "--db", str(db), "--out", str(tmp_path / "g.jsonl")]) == 0
        assert stat.S_IMODE((tmp_path / "g.jsonl").stat().st_mode) == 0o600
    finally:
        os.umask(old)


def test_a_second_demo_on_the_same_log_says_it_adds_a_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = str(tmp_path / "d.db")
    assert main(["demo", "--steps", "20", "--db", db]) == 0
    first = capsys.readouterr().out
    assert "earlier run" not in first
    assert main(["demo", "--steps", "20", "--db", db]) == 0
    second = " ".join(capsys.readouterr().out.split())  # rich wraps at the width
    assert "holds 1 earlier run(s) (demo-" in second and "this demo adds run demo-" in second
    assert "replay it: sct replay --db" in second and " --run demo-" in second


def test_an_export_from_a_terminal_shows_its_progress(tmp_path: Path) -> None:
    from tests.cli.terminal import terminal

    db = good_log(tmp_path / "g.db", steps=3000)
    argv = ["log", "export", "--db", str(db), "--out", str(tmp_path / "g.mcap")]
    with terminal(argv, str(tmp_path), cols=100) as term:
        code = term.finish(60)
    assert code == 0, term.text
    assert "export" in term.text and "seqs" in term.text  # rich's bar: "export ━━ 6001/6001 seqs"
    assert "exported 6001 events" in term.text

"""Every error path of the commands ends with one clear line and a non-zero exit, never a
traceback: one table, each case set up for real (files, permissions, a PostgreSQL server)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from sct_model.events import ActionEvent, ObsEvent, RunEvent
from sensorimotor.cli.main import main
from sensorimotor.store.log import SqlLog
from tests.store.conftest import pg_unavailable
from tests.waiting import CEILING_S

ROOT = os.geteuid() == 0


def good_log(path: Path, steps: int = 200) -> Path:
    events: list[object] = [
        RunEvent(run="r", agent="a", world="w", n_actions=2, n_sensors=2, histories=(1,), seed=0)
    ]
    for t in range(steps):
        events += [
            ObsEvent(run="r", agent="a", t=t, s=t % 2),
            ActionEvent(run="r", agent="a", t=t, a=t % 2),
        ]
    with SqlLog.open(str(path)) as log:
        log.append(events)  # type: ignore[arg-type]
    return path


def flipped(path: Path, start: int, stop: int) -> Path:
    good_log(path)
    data = bytearray(path.read_bytes())
    for i in range(start, min(stop, len(data))):
        data[i] ^= 0x5A
    path.write_bytes(bytes(data))
    return path


_locked: list[Path] = []


def unwritable(path: Path) -> Path:
    """A file or folder nobody may write: chmod, or for root (who ignores modes) the
    immutable flag."""
    if ROOT:
        if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(path)]).returncode:
            pytest.skip("running as root without chattr: cannot make a file unwritable")
        _locked.append(path)
    else:
        path.chmod(0o555 if path.is_dir() else 0o444)
    return path


@pytest.fixture(autouse=True)
def _unlock() -> Iterator[None]:
    yield
    while _locked:
        subprocess.run(["chattr", "-i", str(_locked.pop())], check=False)


def postgres_up() -> bool:
    return pg_unavailable() is None  # one probe per process, with a generous connect timeout


@dataclass(frozen=True)
class Case:
    name: str
    argv: Callable[[Path], list[str]]
    code: int
    message: str
    after: Callable[[Path], bool] = lambda _d: True
    needs: str = ""


def _other_sqlite(d: Path) -> list[str]:
    import sqlite3

    with sqlite3.connect(d / "other.db") as con:
        con.execute("CREATE TABLE people (name TEXT)")
    return ["replay", "--db", str(d / "other.db")]


def _jsonl(d: Path, line: str) -> str:
    (d / "in.jsonl").write_text(line + "\n")
    return str(d / "in.jsonl")


def _mcap(d: Path) -> str:
    from sensorimotor.cli.main import main

    assert (
        main(["log", "export", "--db", str(good_log(d / "m.db")), "--out", str(d / "out.mcap")])
        == 0
    )
    return str(d / "out.mcap")


RUN_LINE = (
    '{"kind":"run","run":"r","agent":"a","world":"w","n_actions":2,"n_sensors":2,'
    '"histories":[1],"seed":SEED}'
)

CASES = [
    Case(
        "serve: missing folder",
        lambda d: ["serve", "--db", str(d / "no" / "x.db")],
        2,
        r"folder .*no does not exist",
        lambda d: not (d / "no").exists(),
    ),
    Case(
        "serve: read-only log",
        lambda d: ["serve", "--db", str(unwritable(good_log(d / "ro.db")))],
        2,
        r"is read-only .* the service needs to write it",
    ),
    Case(
        "serve: unwritable folder",
        lambda d: ["serve", "--db", str(unwritable(d) / "new.db")],
        2,
        r"folder .* writable",
    ),
    Case(
        "replay: missing file",
        lambda d: ["replay", "--db", str(d / "none.db")],
        2,
        r"no event log at .*none.db \(the file does not exist\)",
    ),
    Case(
        "log info: empty file",
        lambda d: ["log", "info", "--db", str(_touch(d / "e.db"))],
        2,
        r"e.db is an empty file, not an event log",
    ),
    Case(
        "replay: foreign file",
        lambda d: ["replay", "--db", str(_text(d / "f.db"))],
        2,
        r"not an SQLite database",
    ),
    Case("replay: another program's database", _other_sqlite, 2, r"something else .*people"),
    Case(
        "replay: flipped bytes in page 1",
        lambda d: ["replay", "--db", str(flipped(d / "p1.db", 100, 4096))],
        2,
        r"corrupt|damaged",
    ),
    Case(
        "log export: flipped bytes in the data",
        lambda d: ["log", "export", "--db", str(flipped(d / "p2.db", 4096, 1 << 20))],
        2,
        r"corrupt|damaged",
    ),
    Case(
        "log info: flipped bytes in the data",
        lambda d: ["log", "info", "--db", str(flipped(d / "p3.db", 4096, 1 << 20))],
        2,
        r"corrupt|damaged",
    ),
    Case(
        "log import: integer out of range",
        lambda d: [
            "log",
            "import",
            "--db",
            str(d / "new.db"),
            _jsonl(d, RUN_LINE.replace("SEED", str(2**70))),
        ],
        2,
        r"in.jsonl:1: the integer 1180591620717411303424 is out of range",
        lambda d: not (d / "new.db").exists(),
    ),
    Case(
        "log import: not JSON",
        lambda d: ["log", "import", "--db", str(d / "new.db"), _jsonl(d, "{nope")],
        2,
        r"in.jsonl:1: not JSON",
        lambda d: not (d / "new.db").exists(),
    ),
    Case(
        "log import: missing file",
        lambda d: ["log", "import", "--db", str(d / "new.db"), str(d / "none.jsonl")],
        2,
        r"none.jsonl: no such file",
        lambda d: not (d / "new.db").exists(),
    ),
    Case(
        "log import: an MCAP export",
        lambda d: ["log", "import", "--db", str(d / "new.db"), _mcap(d)],
        2,
        r"out.mcap: an MCAP file, not JSON Lines; import reads what `sct log export --format",
        lambda d: not (d / "new.db").exists(),
    ),
    Case(
        "log import: a log given as the file",
        lambda d: ["log", "import", "--db", str(d / "new.db"), str(good_log(d / "g.db"))],
        2,
        r"g.db: a SQLite database, not JSON Lines",
        lambda d: not (d / "new.db").exists(),
    ),
    Case(
        "replay: unreadable file",
        lambda d: ["replay", "--db", str(_unreadable(good_log(d / "u.db")))],
        2,
        r"cannot read .*u.db: Permission denied",
        needs="non-root",
    ),
    Case(
        "replay: PostgreSQL database missing",
        lambda d: ["replay", "--db", "postgresql+psycopg://127.0.0.1:5432/sct_no_such_db"],
        2,
        r'database "sct_no_such_db" does not exist; create it first',
        needs="postgres",
    ),
    Case(
        "replay: PostgreSQL user missing",
        lambda d: ["replay", "--db", "postgresql+psycopg://sct_no_user@127.0.0.1:5432/test"],
        2,
        r'role "sct_no_user" does not exist; the user named in the URL',
        needs="postgres",
    ),
    Case(
        "replay: PostgreSQL host wrong",
        lambda d: ["replay", "--db", "postgresql+psycopg://127.0.0.1:1/test"],
        2,
        r"Connection refused; check the host and port",
    ),
    Case(
        "replay: unsupported database",
        lambda d: ["replay", "--db", "mysql://x@h/db"],
        2,
        r"database 'mysql' is not supported",
    ),
    Case(
        "serve: zenoh password file missing",
        lambda d: _bad_auth(d),
        2,
        r"could not open a zenoh session: .*Invalid user-password dictionary file",
        lambda d: not (d / "s.db").exists(),
    ),
    Case(
        "serve: zenoh config missing",
        lambda d: ["serve", "--db", str(d / "s.db"), "--zenoh-config", str(d / "z.json5")],
        2,
        r"zenoh config file .*z.json5.* does not exist",
    ),
    Case(
        "serve: zenoh config not JSON5",
        lambda d: ["serve", "--db", str(d / "s.db"), "--zenoh-config", str(_text(d / "z.json5"))],
        2,
        r"zenoh config file .*z.json5",
    ),
]


def _bad_auth(d: Path) -> list[str]:
    conf = d / "auth.json5"
    conf.write_text(
        '{ transport: { auth: { usrpwd: { user: "s", password: "p", '
        f'dictionary_file: "{d / "no-such-users.txt"}" }} }} }} }}'
    )
    return [
        "serve",
        "--db",
        str(d / "s.db"),
        "--zenoh-config",
        str(conf),
        "--listen",
        "tcp/127.0.0.1:0",
    ]


def _touch(path: Path) -> Path:
    path.touch()
    return path


def _text(path: Path) -> Path:
    path.write_text("hello, not a database {\n")
    return path


def _unreadable(path: Path) -> Path:
    path.chmod(0)
    return path


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_error_table(
    case: Case, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    if case.needs == "postgres" and not postgres_up():
        pytest.skip("no PostgreSQL server at 127.0.0.1:5432")
    if case.needs == "non-root" and ROOT:
        pytest.skip("root reads every file: a permission error cannot be made")
    monkeypatch.delenv("SCT_TRACEBACK", raising=False)
    argv = case.argv(tmp_path)
    code = main(argv)  # an uncaught exception fails the test: that would be a traceback
    err = capsys.readouterr().err
    assert code == case.code, err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines and lines[-1].startswith(f"sct {argv[0]}: error: "), err
    import re

    assert re.search(case.message, lines[-1]), lines[-1]
    assert case.after(tmp_path)


def test_a_damaged_log_through_the_real_command_prints_no_traceback(tmp_path: Path) -> None:
    db = flipped(tmp_path / "d.db", 100, 4096)
    env = {k: v for k, v in os.environ.items() if k != "SCT_TRACEBACK"}
    done = subprocess.run(
        [sys.executable, "-m", "sensorimotor.cli.main", "log", "export", "--db", str(db)],
        capture_output=True,
        text=True,
        timeout=CEILING_S,
        env=env,
    )
    assert done.returncode == 2
    assert "Traceback" not in done.stderr and "error:" in done.stderr


@pytest.mark.skipif(not ROOT or shutil.which("setpriv") is None, reason="needs root and setpriv")
def test_an_unreadable_log_as_an_unprivileged_user(tmp_path: Path) -> None:
    """Root reads every file, so the unreadable-file case runs as nobody here."""
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="sct-unreadable-"))
    try:
        folder.chmod(0o755)
        db = good_log(folder / "u.db", steps=5)
        db.chmod(0)
        done = subprocess.run(
            [
                "setpriv",
                "--reuid=65534",
                "--regid=65534",
                "--clear-groups",
                sys.executable,
                "-m",
                "sensorimotor.cli.main",
                "replay",
                "--db",
                str(db),
            ],
            capture_output=True,
            text=True,
            timeout=CEILING_S,
            cwd=folder,
            env={"PATH": os.environ.get("PATH", ""), "HOME": str(folder)},
        )
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    assert "cannot read" in done.stderr and "Permission denied" in done.stderr, done.stderr


@pytest.mark.slow
def test_a_log_locked_by_another_writer_is_named_as_such(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Another program holds the write lock past the 10 s busy timeout (about 10 s)."""
    import sqlite3

    db = good_log(tmp_path / "locked.db", steps=5)
    holder = sqlite3.connect(db, isolation_level=None)
    try:
        holder.execute("BEGIN IMMEDIATE")
        code = main(["serve", "--db", str(db)])
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert "is locked (database is locked): another program holds its write lock" in err

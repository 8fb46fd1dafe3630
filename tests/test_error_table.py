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
        lambda d: ["serve", "--db", str(d / "no" / "x.db"), "--listen", "tcp/127.0.0.1:0"],
        2,
        r"folder .*no does not exist",
        lambda d: not (d / "no").exists(),
    ),
    Case(
        "serve: read-only log",
        lambda d: [
            "serve",
            "--db",
            str(unwritable(good_log(d / "ro.db"))),
            "--listen",
            "tcp/127.0.0.1:0",
        ],
        2,
        r"is read-only .* the service needs to write it",
    ),
    Case(
        "serve: unwritable folder",
        lambda d: ["serve", "--db", str(unwritable(d) / "new.db"), "--listen", "tcp/127.0.0.1:0"],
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


CASES += [
    Case(
        "log export: an agent the log does not hold",
        lambda d: ["log", "export", "--db", str(good_log(d / "g.db")), "--agent", "nobody",
                   "--out", str(d / "x.jsonl")],
        2,
        r"--agent 'nobody': no such agent in .*g.db; it holds agent\(s\) a in run\(s\) r",
        lambda d: not (d / "x.jsonl").exists(),
    ),
    Case(
        "monitor --log: an agent the log does not hold",
        lambda d: ["monitor", "--log", str(good_log(d / "g.db")), "--agent", "nobody", "--once"],
        2,
        r"--agent 'nobody': no such agent .*; it holds agent\(s\) a",
    ),
    Case(
        "experiment: --out names a file",
        lambda d: ["experiment", "fig4", "--quick", "--out", str(_touch(d / "f"))],
        2,
        r"--out .*f is a file; allowed: a folder",
    ),
    Case(
        "experiment: --out a read-only folder",
        lambda d: ["experiment", "fig4", "--quick", "--out", str(_locked_folder(d / "ro"))],
        2,
        r"--out .*ro: the folder is not writable \(permission denied\)",
        lambda d: not (d / "ro" / "fig4.db").exists(),
    ),
    Case(
        "render: --out into a read-only folder",
        lambda d: ["render", "pusher", "--steps", "5", "--out",
                   str(_locked_folder(d / "ro") / "w.gif")],
        2,
        r"--out .*w.gif: the folder .*ro is not writable \(permission denied\)",
    ),
    Case(
        "monitor --svg into a read-only folder",
        lambda d: ["monitor", "--log", str(good_log(d / "g.db")), "--svg",
                   str(_locked_folder(d / "ro") / "s.svg")],
        2,
        r"--svg .*s.svg: the folder .*ro is not writable \(permission denied\)",
    ),
    Case(
        "log export: --out into a read-only folder",
        lambda d: ["log", "export", "--db", str(good_log(d / "g.db")), "--out",
                   str(_locked_folder(d / "ro") / "x.jsonl")],
        2,
        r"--out .*x.jsonl: the folder .*ro is not writable \(permission denied\)",
    ),
    Case(
        "ev3 run: --robot names a folder",
        lambda d: ["ev3", "run", "--robot", str(d), "--steps", "1"],
        2,
        r"--robot .* is a folder; allowed: a robot file \(TOML\)",
    ),
    Case(
        "ev3 replay: a folder as the trace",
        lambda d: ["ev3", "replay", str(d)],
        2,
        r"FILE .* is a folder; allowed: a brick trace",
    ),
    Case(
        "serve: a log with damaged pages is refused before anything is written",
        lambda d: ["serve", "--db", str(_damaged(d / "p.db")), "--listen", "tcp/127.0.0.1:0"],
        2,
        r"the log .*p.db is damaged \(SQLite's check says: .*\); nothing was written",
        lambda d: _unchanged(d / "p.db"),
    ),
    Case(
        "demo: a log with damaged pages is refused before anything is written",
        lambda d: ["demo", "--steps", "5", "--db", str(_damaged(d / "p.db"))],
        2,
        r"the log .*p.db is damaged \(SQLite's check says: .*\); nothing was written",
        lambda d: _unchanged(d / "p.db"),
    ),
    Case(
        "demo: a read-only log is refused before the demo starts",
        lambda d: ["demo", "--steps", "5", "--db", str(unwritable(good_log(d / "ro.db")))],
        2,
        r"the log .*ro.db is read-only",
    ),
    Case(
        "serve: a TLS CA file that does not exist",
        lambda d: ["serve", "--db", str(d / "s.db"), "-c", str(_tls_conf(d))],
        2,
        r"root_ca_certificate names .*no-ca.pem', which does not exist \(a TLS certificate",
        lambda d: not (d / "s.db").exists(),
    ),
]  # fmt: skip

_damaged_bytes: dict[Path, bytes] = {}


def _damaged(path: Path) -> Path:
    flipped(path, 4096, 1 << 20)
    _damaged_bytes[path] = path.read_bytes()
    return path


def _unchanged(path: Path) -> bool:
    """Nothing was written into the damaged log, and no -wal beside it holds a write."""
    wal = Path(f"{path}-wal")
    return path.read_bytes() == _damaged_bytes.pop(path) and (
        not wal.exists() or wal.stat().st_size == 0
    )


def _locked_folder(path: Path) -> Path:
    path.mkdir(exist_ok=True)
    return unwritable(path)


def _tls_conf(d: Path) -> Path:
    conf = d / "tls.json5"
    conf.write_text(
        '{ mode: "peer", listen: { endpoints: ["tls/127.0.0.1:0"] }, transport: { link: { tls: '
        f'{{ root_ca_certificate: "{d / "no-ca.pem"}" }} }} }} }}'
    )
    return conf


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


AS_NOBODY = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"]


def _nobody_runs_python() -> bool:
    """Whether user nobody can start this interpreter at all (a pyenv Python built with a shared
    libpython under /root, as 3.12 and 3.13 are here, cannot be loaded by nobody)."""
    if not ROOT or shutil.which("setpriv") is None:
        return False
    probe = subprocess.run([*AS_NOBODY, sys.executable, "-c", "pass"], capture_output=True)
    return probe.returncode == 0


@pytest.mark.skipif(
    not _nobody_runs_python(), reason="needs root, setpriv and a Python that nobody can start"
)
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
                *AS_NOBODY,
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
        code = main(["serve", "--db", str(db), "--listen", "tcp/127.0.0.1:0"])
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert "is locked (database is locked): another program holds its write lock" in err


PARSE_CASES = [
    (["demo", "--steps", "0"], "--steps", "0 is out of range; allowed: an integer >= 1"),
    (["demo", "--steps", "-5"], "--steps", "-5 is out of range; allowed: an integer >= 1"),
    (["serve", "--max-agents", "-1"], "--max-agents", "allowed: an integer >= 1"),
    (["serve", "--park-after", "-5"], "--park-after", "-5 is out of range; allowed: 0 to"),
    (["serve", "--abandon-after", "nan"], "--abandon-after", "allowed: a finite number"),
    (["serve", "--snapshot-every", "-1"], "--snapshot-every", "allowed: an integer >= 0"),
    (["monitor", "--log", "x.db", "--rate", "inf"], "--rate", "allowed: a finite number"),
    (["sim", "pusher", "--seed", "-1"], "--seed", "allowed: an integer >= 0"),
    (["log", "export", "--derive-every", "0"], "--derive-every", "allowed: an integer >= 1"),
    (["experiment", "fig3", "--out", "x", "--pole-speed-deg", "nan"], "--pole-speed-deg",
     "allowed: a finite number"),
]  # fmt: skip


@pytest.mark.parametrize(
    ("argv", "flag", "message"), PARSE_CASES, ids=[" ".join(c[0]) for c in PARSE_CASES]
)
def test_a_bad_number_is_refused_where_the_flags_are_parsed(
    argv: list[str], flag: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert f"error: argument {flag}: " in lines[0] and message in lines[0], lines[0]


@pytest.mark.parametrize("locked", [False, True], ids=["folder", "read-only folder"])
def test_read_only_commands_read_a_log_and_make_no_file_beside_it(
    locked: bool, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A good log is read, also in a folder nobody may write (it is not "corrupt"), and
    reading it makes no -wal or -shm file beside it."""
    folder = tmp_path / "logs"
    folder.mkdir()
    db = good_log(folder / "g.db")
    if locked:
        unwritable(folder)
    out = tmp_path / "out"
    out.mkdir()
    for argv in (
        ["replay", "--db", str(db)],
        ["replay", "--db", str(db), "--json"],
        ["log", "info", "--db", str(db), "--check"],
        ["log", "export", "--db", str(db), "--out", str(out / "g.jsonl")],
        ["log", "export", "--db", str(db), "--out", str(out / "g.mcap")],
        ["monitor", "--log", str(db), "--once"],
        ["tail", "--db", str(db), "--since", "0", "--no-follow", "--count", "3"],
    ):
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 0, (argv, err)
        assert sorted(p.name for p in folder.iterdir()) == ["g.db"], argv
    assert len((out / "g.jsonl").read_text().splitlines()) == 401


def test_a_permission_error_is_called_one() -> None:
    from sensorimotor.cli.errors import describe_failure

    message, code = describe_failure(PermissionError(13, "Permission denied", "/x/y.db"))
    assert code == 2 and message.startswith("permission denied: /x/y.db (Permission denied)")
    assert "damaged" not in message and "unexpected" not in message
    message, code = describe_failure(FileExistsError(17, "File exists", "/x/f"))
    assert code == 2 and message == "/x/f exists (File exists)"


def test_a_writer_s_check_of_a_large_log_is_bounded_in_time(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """quick_check reads the whole file (about 10 ms per MB): past its budget a writer starts
    unchecked and says so, rather than taking minutes to start on a large log."""
    import sensorimotor.cli.dbarg as dbarg

    db = good_log(tmp_path / "g.db", steps=3000)
    monkeypatch.setattr(dbarg, "CHECK_BUDGET_S", 0.0)
    dbarg.refuse_damaged(str(db))
    err = capsys.readouterr().err
    assert "SQLite's check of its pages did not finish in 0 s and was left off" in err
    monkeypatch.setattr(dbarg, "CHECK_BUDGET_S", 60.0)
    dbarg.refuse_damaged(str(db))
    assert capsys.readouterr().err == ""

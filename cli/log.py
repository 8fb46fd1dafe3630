"""``sct log``: import, export and describe an event log."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from sensorimotor.cli.dbarg import add_db_argument, db_value
from sensorimotor.cli.errors import UsageError


def import_main(db: str, path: str, synchronous: str = "NORMAL") -> dict[str, Any]:
    """Import a JSON Lines file into the log at ``db`` (created if absent).  Every line is
    checked before the log is opened: a bad file creates or changes nothing."""
    from sensorimotor.store.engine import Synchronous
    from sensorimotor.store.jsonl import import_jsonl, read_jsonl
    from sensorimotor.store.log import SqlLog

    if not Path(path).is_file():
        raise UsageError(f"{path}: no such file")
    from sensorimotor.store.recorder import InMemoryRecorder

    read_jsonl(path)  # every line valid, and
    import_jsonl(InMemoryRecorder(), path)  # in an order the fold takes, before the log is opened
    sync: Synchronous = "FULL" if synchronous.upper() == "FULL" else "NORMAL"
    with SqlLog.open(db, create=True, synchronous=sync) as log:
        report = import_jsonl(log, path)  # checked by the fold, then one transaction
        return {
            "log": log.where,
            "file": path,
            "events": report.events,
            "stored": report.stored,
            "duplicates": report.duplicates,
            "last_seq": report.last_seq,
        }


def export_main(
    db: str,
    out: str | None = None,
    *,
    upto: int | None = None,
    run: str | None = None,
    agent: str | None = None,
) -> int:
    """Export the log at ``db`` as JSON Lines to ``out`` (None: stdout); events written.
    A file is written under a temporary name and renamed when complete."""
    from sensorimotor.store.jsonl import export_jsonl
    from sensorimotor.store.log import SqlLog

    with SqlLog.open(db, create=False) as log:
        if out is None or out == "-":
            return export_jsonl(log, sys.stdout, upto=upto, run=run, agent=agent)
        target = Path(out)
        folder = target.parent if str(target.parent) else Path(".")
        if not folder.is_dir():
            raise UsageError(f"--out {out}: folder {folder} does not exist")
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=folder)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                n = export_jsonl(log, fh, upto=upto, run=run, agent=agent)
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return n


def info_main(db: str, check: bool = False) -> dict[str, Any]:
    """The description of the log at ``db`` (with ``check``: SQLite's integrity check, and
    every event the fold refuses)."""
    from sensorimotor.store.info import fold_check, integrity_check, log_info
    from sensorimotor.store.log import SqlLog

    with SqlLog.open(db, create=False) as log:
        info = log_info(log)
        if check:
            info["integrity_check"] = integrity_check(log)
            info["refused"] = fold_check(log)
        return info


def _when(ms: int | None) -> str:
    if ms is None:
        return "-"
    return datetime.fromtimestamp(ms / 1000, tz=UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def print_info(info: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    console.print(
        f"[bold]{info['log']}[/] ({info['dialect']}, layout v{info['layout_version']}): "
        f"{info['events']} events, seq {info['first_seq']}..{info['last_seq']}, "
        f"{len(info['runs'])} run(s), {len(info['agents'])} agent(s), "
        f"recorded {_when(info['first_at_ms'])} .. {_when(info['last_at_ms'])}"
    )
    kinds = ("run", "obs", "action", "reward", "object", "phase", "end")
    table = Table()
    for name in ("run", "agent", "seq", "episodes", "max t", "events per kind"):
        table.add_column(name, overflow="fold")
    for a in info["agents"]:
        counts = ", ".join(f"{k} {a['kinds'][k]}" for k in kinds if a["kinds"].get(k))
        table.add_row(
            a["run"],
            a["agent"],
            f"{a['first_seq']}..{a['last_seq']}",
            str(a["episodes"]),
            str(a["max_t"]),
            counts,
        )
    console.print(table)
    if info["snapshots"]:
        latest = max(info["snapshots"], key=lambda s: s["seq"])
        console.print(
            f"{len(info['snapshots'])} snapshot(s), latest at seq {latest['seq']} ({latest['tag']})"
        )
    if "integrity_check" in info:
        console.print(f"integrity check: {info['integrity_check']}")
    if "refused" in info:
        refused = info["refused"]
        console.print(
            f"fold check: {len(refused)} event(s) the fold refuses"
            + (" (a replay and the service skip them; --strict refuses the log)" if refused else "")
        )
        for r in refused:
            console.print(f"  seq {r['seq']} ({r['kind']}, {r['run']}/{r['agent']}): {r['why']}")


def _run_import(args: argparse.Namespace) -> int:
    result = import_main(db_value(args), args.file, args.synchronous)
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"imported {result['events']} events from {result['file']} into {result['log']}: "
            f"{result['stored']} new, {result['duplicates']} already there "
            f"(last seq {result['last_seq']})"
        )
    return 0


def _run_export(args: argparse.Namespace) -> int:
    n = export_main(db_value(args), args.out, upto=args.upto, run=args.run, agent=args.agent)
    if args.out not in (None, "-"):
        print(f"exported {n} events to {args.out}", file=sys.stderr)
    return 0


def _run_info(args: argparse.Namespace) -> int:
    info = info_main(db_value(args), check=args.check)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print_info(info)
    sound = info.get("integrity_check", "ok") in ("ok", "n/a")
    return 0 if sound and not info.get("refused") else 1


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "log",
        help="import, export and describe an event log",
        description="The append-only event log: JSON Lines import/export and a summary.",
    )
    commands = p.add_subparsers(dest="log_command", metavar="ACTION", required=True)

    imp = commands.add_parser(
        "import",
        help="append the events of a JSON Lines file (all or nothing; duplicates skipped)",
    )
    imp.add_argument("file", metavar="FILE.jsonl")
    add_db_argument(imp)
    imp.add_argument(
        "--synchronous",
        choices=("NORMAL", "FULL"),
        default="NORMAL",
        help="SQLite durability: NORMAL survives a process crash, FULL also power loss",
    )
    imp.add_argument("--json", action="store_true", help="print the result as JSON")
    imp.set_defaults(func=_run_import)

    exp = commands.add_parser("export", help="write the log as JSON Lines, one event per line")
    add_db_argument(exp)
    exp.add_argument("--out", metavar="FILE", default=None, help="file to write (default: stdout)")
    exp.add_argument("--upto", type=int, metavar="SEQ", default=None, help="only seq <= SEQ")
    exp.add_argument("--run", default=None, help="only this run")
    exp.add_argument("--agent", default=None, help="only this agent")
    exp.set_defaults(func=_run_export)

    inf = commands.add_parser(
        "info", help="runs, agents, counts per kind, seq and time spans, snapshots"
    )
    add_db_argument(inf)
    inf.add_argument("--json", action="store_true", help="print the description as JSON")
    inf.add_argument(
        "--check",
        action="store_true",
        help=(
            "also run SQLite's integrity check and name every event the fold refuses "
            "(reads it all; exit 1 if either finds something)"
        ),
    )
    inf.set_defaults(func=_run_info)

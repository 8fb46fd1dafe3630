"""``sct log``: import, export, describe, archive and upgrade an event log."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, TextIO, cast

from sensorimotor.cli.dbarg import add_db_argument, db_value
from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.numbers import integer_in
from sensorimotor.cli.paths import output_file

if TYPE_CHECKING:
    from sensorimotor.store.log import SqlLog
    from sensorimotor.store.logslice import LogSlice

EXPORT_FORMATS = ("jsonl", "mcap")


def import_main(db: str, path: str, synchronous: str = "NORMAL") -> dict[str, Any]:
    """Import a JSON Lines file into the log at ``db`` (created if absent).  Every line is
    checked before the log is opened: a bad file creates or changes nothing."""
    from sensorimotor.store.engine import Synchronous
    from sensorimotor.store.jsonl import import_columns, read_columns
    from sensorimotor.store.log import SqlLog
    from sensorimotor.store.recorder import InMemoryRecorder

    if not Path(path).is_file():
        raise UsageError(f"{path}: no such file")
    batch, lines = read_columns(path)  # every line valid (read once), and in an order the
    import_columns(InMemoryRecorder(), batch, path, lines, check_only=True)  # fold takes
    sync: Synchronous = "FULL" if synchronous.upper() == "FULL" else "NORMAL"
    with _not_served(db), SqlLog.open(db, create=True, synchronous=sync) as log:
        _refuse_served_agents(log, sorted({agent for _run, agent in batch.by_stream()}))
        report = import_columns(log, batch, path, lines)  # checked after the log's
        return {
            "log": log.where,
            "file": path,
            "events": report.events,
            "stored": report.stored,
            "duplicates": report.duplicates,
            "last_seq": report.last_seq,
        }


def _not_served(db: str) -> contextlib.AbstractContextManager[object]:
    """While it is held, no `sct serve` writes the SQLite file ``db`` (its one-service lock,
    services/ownership.py); an import into a file a service holds is refused, naming it: the
    service would not know the imported events, and the log would not fold."""
    from sensorimotor.services.ownership import FileLock
    from sensorimotor.store.engine import resolve_url, sqlite_path
    from sensorimotor.store.errors import LogError

    path = sqlite_path(resolve_url(db))
    if path is None or not path.parent.is_dir():
        return contextlib.nullcontext()
    try:
        return FileLock(path, "of `sct log import`")
    except OSError:  # no lock file beside it: the log cannot be written either, and its
        return contextlib.nullcontext()  # opening says why
    except LogError as exc:
        holder = str(exc).split(" is already served by ", 1)[-1].split("; one service", 1)[0]
        raise LogError(
            f"the log {path} is being written by {holder}: stop it before importing into "
            "its log (a running service would not know the imported events), or import "
            "into another file"
        ) from None


def _refuse_served_agents(log: SqlLog, agents: list[str]) -> None:
    """PostgreSQL: refuse an import of agents that a running shard owns (it would not know
    the imported events), naming the shard."""
    from sensorimotor.services.ownership import owners
    from sensorimotor.store.errors import LogError

    served = {agent: who for agent, who in owners(log, agents).items() if who is not None}
    if served:
        shown = ", ".join(f"{agent!r} by service {who}" for agent, who in sorted(served.items()))
        raise LogError(
            f"the log {log.where}: agents of the file are being served ({shown}); stop those "
            "services, or wait until they let the agents go, before importing them"
        )


def archive_main(
    db: str,
    *,
    before: int | None = None,
    keep_days: float | None = None,
    keep_events: int | None = None,
    archive_dir: str | None = None,
) -> dict[str, Any]:
    """Move the sealed events of the log at ``db`` that the retention lets go into archive
    segments (:mod:`sensorimotor.store.archiving`); refused while a service writes the log."""
    from sensorimotor.store.archiving import Retention, archive
    from sensorimotor.store.errors import LogError
    from sensorimotor.store.log import SqlLog

    try:
        keep = Retention(before=before, keep_days=keep_days, keep_events=keep_events)
    except LogError as exc:
        raise UsageError(str(exc)) from None
    with (
        _not_served_by(db, "of `sct log archive`", "archiving"),
        SqlLog.open(db, create=False) as log,
    ):
        _refuse_shards(log)
        report = archive(log, keep, folder=archive_dir)
        return {
            "log": log.where,
            "archived_through": report.boundary,
            "moved": report.moved,
            "segments": report.segments,
            "folder": report.folder,
            "snapshot_seq": report.snapshot_seq,
            "live_events": report.live_events,
        }


def _not_served_by(db: str, who: str, doing: str) -> contextlib.AbstractContextManager[object]:
    """:func:`_not_served` for another writer than the import: ``who`` holds the lock,
    ``doing`` is named in the refusal."""
    from sensorimotor.services.ownership import FileLock
    from sensorimotor.store.engine import resolve_url, sqlite_path
    from sensorimotor.store.errors import LogError

    path = sqlite_path(resolve_url(db))
    if path is None or not path.parent.is_dir():
        return contextlib.nullcontext()
    try:
        return FileLock(path, who)
    except OSError:
        return contextlib.nullcontext()
    except LogError as exc:
        holder = str(exc).split(" is already served by ", 1)[-1].split("; one service", 1)[0]
        raise LogError(
            f"the log {path} is being written by {holder}: stop it before {doing} its log, "
            "or let the service archive it (sct serve --retain-days N)"
        ) from None


def _refuse_shards(log: SqlLog) -> None:
    """PostgreSQL: refuse to archive while a running shard owns an agent of the log."""
    from sensorimotor.services.ownership import owners
    from sensorimotor.store.errors import LogError

    agents = sorted({agent for _run, agent in log.stream_names().values()})
    served = {agent: who for agent, who in owners(log, agents).items() if who is not None}
    if served:
        shown = ", ".join(f"{agent!r} by service {who}" for agent, who in sorted(served.items()))
        raise LogError(
            f"the log {log.where}: agents are being served ({shown}); stop those services "
            "before archiving, or let a service archive (sct serve --retain-days N)"
        )


def export_main(
    db: str,
    out: str | None = None,
    *,
    upto: int | None = None,
    run: str | None = None,
    agent: str | None = None,
    part: LogSlice | None = None,
    fmt: str = "jsonl",
    derived: bool = True,
    derive_every: int = 1,
    progress: bool | None = None,
) -> int:
    """Export the log at ``db`` as JSON Lines or MCAP to ``out`` (None or ``-``: stdout,
    JSON Lines only); the number of events written.  ``part`` (or ``upto``/``run``/``agent``)
    says which events; a run or agent the log does not hold is refused, naming those it
    does.  A regular file is written under a temporary name and renamed when complete, with
    the mode a new file gets from the umask (or the mode of the file it replaces); anything
    else (a FIFO, a device, stdout) is written as a stream and never replaced.
    ``progress``: a rich progress bar on stderr (None: when stderr is a terminal and the
    events go to a file)."""
    from sensorimotor.store.log import SqlLog
    from sensorimotor.store.logslice import LogSlice

    if fmt not in EXPORT_FORMATS:
        raise UsageError(f"--format {fmt!r}; allowed: {', '.join(EXPORT_FORMATS)}")
    if part is None:
        part = LogSlice(run=run, agent=agent, last_seq=upto)
    to_stdout = out is None or out == "-"
    if fmt == "mcap" and to_stdout and (out is None or sys.stdout.isatty()):
        raise UsageError(
            "--format mcap writes a binary file; give it with --out FILE.mcap (or --out - "
            "into a pipe)"
        )
    target = None if to_stdout else Path(str(out))
    if target is not None:
        folder = target.parent if str(target.parent) else Path(".")
        if not folder.is_dir():
            raise UsageError(f"--out {out}: folder {folder} does not exist")
        if target.is_dir():
            raise UsageError(f"--out {out} is a folder; allowed: a file, a FIFO or - (stdout)")
        if not target.exists() or target.is_file():  # written beside it, then renamed
            output_file("--out", target)
    with SqlLog.open(db, create=False, readonly=True) as log:
        from sensorimotor.cli.eventfilter import require_streams

        require_streams(log, part.run, part.agent)
        show = progress if progress is not None else target is not None and _stderr_tty()
        with _ExportProgress(show, log, part) as seen:
            if target is None:
                if fmt == "mcap":
                    return _export_mcap(log, sys.stdout.buffer, part, derived, derive_every, seen)
                return _export_jsonl(log, sys.stdout, part, seen)
            if target.exists() and not target.is_file():  # a FIFO, a device: a stream
                with target.open("wb" if fmt == "mcap" else "w", encoding=_enc(fmt)) as fh:
                    return _write(log, fh, fmt, part, derived, derive_every, seen)
            return _replace_file(
                target, lambda fh: _write(log, fh, fmt, part, derived, derive_every, seen), fmt
            )


def _enc(fmt: str) -> str | None:
    return None if fmt == "mcap" else "utf-8"


def _stderr_tty() -> bool:
    return sys.stderr.isatty()


def _write(
    log: SqlLog,
    fh: Any,
    fmt: str,
    part: LogSlice,
    derived: bool,
    derive_every: int,
    seen: Callable[[Iterable[Any]], Iterator[Any]],
) -> int:
    if fmt == "mcap":
        return _export_mcap(log, fh, part, derived, derive_every, seen)
    return _export_jsonl(log, fh, part, seen)


def _replace_file(target: Path, write: Callable[[Any], int], fmt: str) -> int:
    """Write a regular file under a temporary name beside it, then rename it over
    ``target``: a reader never sees half a file.  Its mode: that of the file it replaces,
    else what the umask leaves of 0666 (0644 typically), as any new file gets."""
    try:
        mode = target.stat().st_mode & 0o7777
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb" if fmt == "mcap" else "w", encoding=_enc(fmt)) as fh:
            n = write(fh)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return n


def _export_jsonl(
    log: SqlLog, out: TextIO, part: LogSlice, seen: Callable[[Iterable[Any]], Iterator[Any]]
) -> int:
    from sensorimotor.store.jsonl import write_pages
    from sensorimotor.store.logslice import read_pages

    at = getattr(seen, "at_seq", None)  # the progress bar, told the seq after each page
    return write_pages(read_pages(log, part), out, at_seq=at)


def _export_mcap(
    log: SqlLog,
    out: BinaryIO,
    part: LogSlice,
    derived: bool,
    derive_every: int,
    seen: Callable[[Iterable[Any]], Iterator[Any]],
) -> int:
    from sensorimotor.cli.main import version
    from sensorimotor.store.logslice import read_pages
    from sensorimotor.store.mcap import write_mcap_pages

    source = read_pages(log, part.streams_only() if derived else part)
    report = write_mcap_pages(
        source,
        out if out.seekable() else cast("BinaryIO", _Counted(out)),
        part=part,
        derived=derived,
        derive_every=derive_every,
        metadata={"log": log.where, "sct": version()},
        at_seq=getattr(seen, "at_seq", None),  # the progress bar, told the seq of each page
    )
    return report.events


class _Counted(io.RawIOBase):
    """A stream that cannot seek (a FIFO, a pipe) with the ``tell()`` the MCAP writer asks
    for: the bytes written so far."""

    def __init__(self, out: BinaryIO) -> None:
        super().__init__()
        self._out = out
        self._written = 0

    def writable(self) -> bool:
        return True

    def write(self, data: Any) -> int:
        n = self._out.write(data)
        self._written += len(data) if n is None else n
        return len(data) if n is None else n

    def tell(self) -> int:
        return self._written

    def flush(self) -> None:
        self._out.flush()


class _ExportProgress:
    """A rich progress bar over the seqs an export reads (or nothing): entered, it gives
    the wrapper that counts the events as they pass."""

    def __init__(self, show: bool, log: SqlLog, part: LogSlice) -> None:
        self.show = show
        self._progress: Any = None
        if show:
            last = log.last_seq()
            self.first = max((part.first_seq or 1) - 1, 0)
            self.total = max((part.last_seq if part.last_seq is not None else last) - self.first, 0)
            self.where = log.where

    def __enter__(self) -> Callable[[Iterable[Any]], Iterator[Any]]:
        if not self.show:
            return iter
        from sensorimotor.cli.progress import count_bar

        self._progress = count_bar("export", "seqs", transient=True)
        self._progress.start()
        task = self._progress.add_task("export", total=self.total)
        progress, first = self._progress, self.first

        def seen(items: Iterable[Any]) -> Iterator[Any]:
            for k, item in enumerate(items):
                if k % 1000 == 0:
                    progress.update(task, completed=item.seq - first)
                yield item
            progress.update(task, completed=self.total)

        def at_seq(seq: int) -> None:
            progress.update(task, completed=min(seq - first, self.total))

        seen.at_seq = at_seq  # type: ignore[attr-defined]
        return seen

    def __exit__(self, *_exc: object) -> None:
        if self._progress is not None:
            self._progress.stop()


def parse_time(value: str, flag: str) -> int:
    """A time for ``--since``/``--until``: ISO 8601 (UTC unless it says otherwise) or unix
    seconds; unix milliseconds."""
    try:
        return round(float(value) * 1000)
    except ValueError:
        pass
    try:
        when = datetime.fromisoformat(value)
    except ValueError:
        raise UsageError(
            f"{flag} {value!r}; allowed: an ISO 8601 time (2026-12-15T04:30:00, UTC unless it "
            "has an offset) or unix seconds"
        ) from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return round(when.timestamp() * 1000)


def slice_from_args(args: argparse.Namespace) -> LogSlice:
    """The :class:`~sensorimotor.store.logslice.LogSlice` the export flags describe."""
    from sensorimotor.store.errors import LogError
    from sensorimotor.store.logslice import LogSlice, parse_kinds

    last = args.last_seq
    if args.upto is not None:
        if last is not None and last != args.upto:
            raise UsageError("--upto is --last-seq; give one of them")
        last = args.upto
    try:
        return LogSlice(
            run=args.run,
            agent=args.agent,
            kinds=parse_kinds(args.kind) if args.kind is not None else None,
            first_seq=args.first_seq,
            last_seq=last,
            since_ms=parse_time(args.since, "--since") if args.since is not None else None,
            until_ms=parse_time(args.until, "--until") if args.until is not None else None,
        )
    except LogError as exc:
        raise UsageError(str(exc)) from None


def info_main(db: str, check: bool = False) -> dict[str, Any]:
    """The description of the log at ``db`` (with ``check``: SQLite's integrity check, and
    every event the fold refuses)."""
    from sensorimotor.services.ownership import owners
    from sensorimotor.store.archive import verify_archive
    from sensorimotor.store.info import fold_check, integrity_check, log_info
    from sensorimotor.store.log import SqlLog

    with SqlLog.open(db, create=False, readonly=True) as log:
        info = log_info(log)
        if log.dialect == "postgresql":  # shards: who owns each agent now
            owner = owners(log, sorted({a["agent"] for a in info["agents"]}))
            for a in info["agents"]:
                a["owner"] = owner[a["agent"]]
        if check:
            info["integrity_check"] = integrity_check(log)
            info["archive_check"] = verify_archive(log)
            if not info["archive_check"]:  # a damaged archive: the fold check cannot read it
                info["refused"] = fold_check(log)
        return info


def _days(value: str) -> float:
    """``--keep-days``: a number of days >= 0."""
    try:
        days = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r}; allowed: a number of days >= 0") from None
    if not days >= 0 or days == float("inf"):
        raise argparse.ArgumentTypeError(f"{value}; allowed: a number of days >= 0")
    return days


def _when(ms: int | None) -> str:
    if ms is None:
        return "-"
    return datetime.fromtimestamp(ms / 1000, tz=UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def _duration(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, secs = divmod(round(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


def _rate(value: float | None) -> str:
    return "-" if value is None else f"{value:,.0f}"


def print_info(info: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(markup=False)  # run, agent and world names are data, not markup
    console.print(
        f"{info['log']} ({info['dialect']}, layout v{info['layout_version']}): "
        f"{info['events']} events, seq {info['first_seq']}..{info['last_seq']}, "
        f"{len(info['runs'])} run(s), {len(info['agents'])} agent(s), "
        f"recorded {_when(info['first_at_ms'])} .. {_when(info['last_at_ms'])}"
    )
    kinds = ("run", "obs", "action", "reward", "object", "phase", "end")
    wide = console.width >= 120  # else the counts per kind go below the table, one line each
    table = Table()
    shards = any("owner" in a for a in info["agents"])
    names = ("run", "agent", *(("owner",) if shards else ()), "seq", "episodes", "max t")
    for name in (*names, "duration", "steps/s"):
        table.add_column(name, overflow="fold", no_wrap=name not in ("run", "agent", "owner"))
    if wide:
        table.add_column("kinds", overflow="fold")
    below = []
    for a in info["agents"]:
        counts = ", ".join(f"{k} {a['kinds'][k]}" for k in kinds if a["kinds"].get(k))
        owner = ((a.get("owner") or "nobody"),) if shards else ()
        row = [
            a["run"],
            a["agent"],
            *owner,
            f"{a['first_seq']}..{a['last_seq']}",
            str(a["episodes"]),
            str(a["max_t"]),
            _duration(a["duration_s"]),
            _rate(a["steps_per_s"]),
        ]
        table.add_row(*row, *([counts] if wide else []))
        below.append(f"{a['run']} / {a['agent']}: {counts}")
    console.print(table)
    if not wide:
        for line in below:
            console.print(line)
    if len(info["agents"]) > 1:
        for r in info["run_rates"]:
            console.print(
                f"run {r['run']}: {r['agents']} agent(s), {r['events']:,} events and "
                f"{r['steps']:,} steps in {_duration(r['duration_s'])}, "
                f"{_rate(r['events_per_s'])} events/s, {_rate(r['steps_per_s'])} steps/s"
            )
    if info["snapshots"]:
        latest = max(info["snapshots"], key=lambda s: s["seq"])
        console.print(
            f"{len(info['snapshots'])} snapshot(s), latest at seq {latest['seq']} ({latest['tag']})"
        )
    archived = info.get("archive", {})
    if archived.get("segments"):
        console.print(
            f"archive: {archived['events']:,} events up to seq {archived['through_seq']} in "
            f"{archived['segments']} segment(s), {archived['bytes']:,} bytes, {archived['folder']}"
        )
    if "integrity_check" in info:
        console.print(f"integrity check: {info['integrity_check']}")
    for problem in info.get("archive_check", []):
        console.print(f"archive check: {problem['why']}")
    if info.get("archive_check"):
        console.print("fold check: not run (the archive is damaged: it cannot be read)")
    if "refused" in info:
        refused = info["refused"]
        console.print(
            f"fold check: {len(refused)} event(s) the fold refuses"
            + (" (a replay and the service skip them; --strict refuses the log)" if refused else "")
        )
        for r in refused:
            console.print(f"  seq {r['seq']} ({r['kind']}, {r['run']}/{r['agent']}): {r['why']}")


def upgrade_main(source: str, target: str) -> dict[str, Any]:
    """Copy the log at ``source`` into a new log at ``target`` at the current schema version
    (:mod:`sensorimotor.store.upgrade`), checked to fold to the same model.  ``target`` must
    hold no log yet; a copy that fails is removed where it is a file this call made."""
    from sensorimotor.store.engine import resolve_url, sqlite_path
    from sensorimotor.store.log import SqlLog
    from sensorimotor.store.upgrade import upgrade_log

    src_url, dst_url = resolve_url(source), resolve_url(target)
    src_path, dst_path = sqlite_path(src_url), sqlite_path(dst_url)
    same = (
        src_path.resolve() == dst_path.resolve()
        if src_path is not None and dst_path is not None
        else src_url == dst_url
    )
    if same:
        raise UsageError(f"DST {target!r} is SRC; upgrade writes a copy, never in place")
    if dst_path is not None and dst_path.exists():
        raise UsageError(f"DST {target!r} exists; give a new file (upgrade never overwrites)")
    with SqlLog.open(source, create=False) as log:
        try:
            with SqlLog.open(target, create=True) as copy:
                report = upgrade_log(log, copy)
                where = copy.where
        except BaseException:
            if dst_path is not None:
                for leftover in (dst_path, *(Path(f"{dst_path}{x}") for x in ("-wal", "-shm"))):
                    leftover.unlink(missing_ok=True)
            raise
        return {
            "log": log.where,
            "copy": where,
            "events": report.events,
            "upcast_actions": report.upcast,
            "skipped": len(report.skipped),
            "first_skipped": [{"seq": q, "reason": why} for q, why in report.skipped[:10]],
            "last_seq": report.last_seq,
            "verified": True,
        }


def _run_upgrade(args: argparse.Namespace) -> int:
    result = upgrade_main(args.source, args.target)
    if args.json:
        print(json.dumps(result))
    else:
        skipped = result["skipped"]
        print(
            f"copied {result['events']} events of {result['log']} into {result['copy']} at "
            f"the current schema ({result['upcast_actions']} actions now name their episode"
            + (f"; {skipped} events the fold refuses left out" if skipped else "")
            + "); the copy folds to the same model"
        )
    return 0


def _run_archive(args: argparse.Namespace) -> int:
    result = archive_main(
        db_value(args),
        before=args.before,
        keep_days=args.keep_days,
        keep_events=args.keep_events,
        archive_dir=args.archive_dir,
    )
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"archived {result['moved']:,} events of {result['log']} into "
            f"{len(result['segments'])} segment(s) in {result['folder']}; every event up to seq "
            f"{result['archived_through']} is archived, {result['live_events']:,} live"
        )
    return 0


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
    fmt = args.format
    if fmt is None:
        fmt = "mcap" if str(args.out or "").endswith(".mcap") else "jsonl"
    if args.derive_every < 1:
        raise UsageError(f"--derive-every {args.derive_every}; allowed: an integer >= 1")
    n = export_main(
        db_value(args),
        args.out,
        part=slice_from_args(args),
        fmt=fmt,
        derived=not args.no_derived,
        derive_every=args.derive_every,
    )
    if args.out not in (None, "-"):
        print(f"exported {n} events to {args.out}", file=sys.stderr)
    return 0


def _run_info(args: argparse.Namespace) -> int:
    info = info_main(db_value(args), check=args.check)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print_info(info)
    sound = info.get("integrity_check", "ok") in ("ok", "n/a") and not info.get("archive_check")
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

    exp = commands.add_parser(
        "export",
        help="write the log as JSON Lines or MCAP (Foxglove), with filters",
        description=(
            "Write the log's events in seq order: JSON Lines (one event per line, led by its "
            "seq and at_ms, the wall-clock commit time) or MCAP (a channel per event kind, "
            "plus belief per object and history length and SMC counts, for Foxglove). "
            "Filters combine; times are ISO 8601 (UTC unless given) or unix seconds."
        ),
    )
    add_db_argument(exp)
    exp.add_argument("--out", metavar="FILE", default=None, help="file to write (default: stdout)")
    exp.add_argument(
        "--format",
        choices=EXPORT_FORMATS,
        default=None,
        help="jsonl or mcap (default: mcap for an --out ending in .mcap, else jsonl)",
    )
    exp.add_argument("--run", default=None, help="only this run")
    exp.add_argument("--agent", default=None, help="only this agent")
    exp.add_argument("--kind", metavar="KINDS", default=None, help="only these kinds: obs,action")
    seq = integer_in("seq", 0)
    exp.add_argument("--first-seq", type=seq, metavar="SEQ", default=None, help="only seq >= SEQ")
    exp.add_argument("--last-seq", type=seq, metavar="SEQ", default=None, help="only seq <= SEQ")
    exp.add_argument("--upto", type=seq, metavar="SEQ", default=None, help="the same as --last-seq")
    exp.add_argument(
        "--since", metavar="TIME", default=None, help="only events committed at or after TIME"
    )
    exp.add_argument(
        "--until", metavar="TIME", default=None, help="only events committed at or before TIME"
    )
    exp.add_argument(
        "--no-derived", action="store_true", help="mcap: no belief and SMC count channels"
    )
    exp.add_argument(
        "--derive-every",
        type=integer_in("observations", 1),
        metavar="N",
        default=1,
        help="mcap: belief after every N-th observation (1)",
    )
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
            "also run SQLite's integrity check, check every archive segment (present, size, "
            "SHA-256, count) and name every event the fold refuses (reads it all; exit 1 "
            "if any finds something)"
        ),
    )
    inf.set_defaults(func=_run_info)

    arc = commands.add_parser(
        "archive",
        help="move sealed events into compressed segment files beside the log",
        description=(
            "Move the events older than the boundary into zstd-compressed MCAP segment files "
            "(beside a SQLite log, in LOG.archive/; a PostgreSQL log names its folder with "
            "--archive-dir once), recorded with their seq range, count and SHA-256 in the "
            "log. Replay, export and info read archive and database as one log. The tail "
            "of every run that goes on stays in the database. Refused while a service "
            "writes the log (let it archive: sct serve --retain-days N)."
        ),
    )
    add_db_argument(arc)
    keep = arc.add_mutually_exclusive_group(required=True)
    keep.add_argument(
        "--before",
        type=integer_in("seq", 1),
        metavar="SEQ",
        default=None,
        help="archive the events with seq < SEQ",
    )
    keep.add_argument(
        "--keep-days",
        type=_days,
        metavar="N",
        default=None,
        help="keep the events of the last N days live (N may be a fraction)",
    )
    keep.add_argument(
        "--keep-events",
        type=integer_in("events", 0),
        metavar="N",
        default=None,
        help="keep the latest N events live",
    )
    arc.add_argument(
        "--archive-dir",
        metavar="DIR",
        default=None,
        help="PostgreSQL: the folder of the segment files (recorded at the first archive)",
    )
    arc.add_argument("--json", action="store_true", help="print the result as JSON")
    arc.set_defaults(func=_run_archive)

    upg = commands.add_parser(
        "upgrade",
        help="copy a log into a new one at the current schema version (never in place)",
        description=(
            "Write a copy of the log SRC into the new log DST with every event at the current "
            "schema version (actions of version 1 get the episode the fold counts for them), "
            "then check that the copy folds to the same model as SRC. SRC is never changed."
        ),
    )
    upg.add_argument("source", metavar="SRC", help="the log to copy: a SQLite file or a URL")
    upg.add_argument("target", metavar="DST", help="the new log: a SQLite file or a URL")
    upg.add_argument("--json", action="store_true", help="print the result as JSON")
    upg.set_defaults(func=_run_upgrade)

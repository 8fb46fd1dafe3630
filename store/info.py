"""What a log holds: runs, agents, counts per kind, seq and time spans (``sct log info``)."""

from __future__ import annotations

from typing import Any

from sqlalchemy import text

from sct_model.fold import FoldError, Gate
from sensorimotor.store.archive import archive_folder, segments
from sensorimotor.store.log import SqlLog
from sensorimotor.store.schema import KIND_NAMES, LAYOUT_VERSION, check_layout
from sensorimotor.store.snapshots import list_snapshots

_PER_KIND = text(
    "SELECT stream, kind, count(*), min(seq), max(seq), max(ep), min(t), max(t), min(at), "
    "max(at) FROM sct_events GROUP BY stream, kind"
)


def log_info(log: SqlLog) -> dict[str, Any]:
    """A JSON-ready description of the log (one scan of the events table; the archived
    events counted from their segments' summaries)."""
    with log.read_tx() as conn:
        layout = check_layout(conn, log.where)
        found = segments(conn)
        folder = archive_folder(log, conn)
        rows = [tuple(r) for s in found for r in s.summary] + list(conn.execute(_PER_KIND).all())
        names = log.stream_names(conn)
        n_labels = len(log.label_names(conn))
    streams: dict[int, dict[str, Any]] = {}
    for sid, kind, n, lo, hi, ep, _t_lo, t_hi, at_lo, at_hi in rows:
        run, agent = names.get(int(sid), ("?", "?"))
        entry = streams.setdefault(
            int(sid),
            {
                "run": run,
                "agent": agent,
                "events": 0,
                "kinds": {},
                "first_seq": int(lo),
                "last_seq": int(hi),
                "episodes": 0,
                "max_t": 0,
                "first_at_ms": int(at_lo),
                "last_at_ms": int(at_hi),
            },
        )
        entry["events"] += int(n)
        entry["kinds"][KIND_NAMES.get(int(kind), str(kind))] = int(n)
        entry["first_seq"] = min(entry["first_seq"], int(lo))
        entry["last_seq"] = max(entry["last_seq"], int(hi))
        entry["episodes"] = max(entry["episodes"], int(ep))
        entry["max_t"] = max(entry["max_t"], int(t_hi))
        entry["first_at_ms"] = min(entry["first_at_ms"], int(at_lo))
        entry["last_at_ms"] = max(entry["last_at_ms"], int(at_hi))
    agents = sorted(streams.values(), key=lambda e: e["first_seq"])
    for entry in agents:
        entry.update(_rates(entry["events"], entry["kinds"].get("obs", 0), entry))
    kinds: dict[str, int] = {}
    for entry in agents:
        for kind, n in entry["kinds"].items():
            kinds[kind] = kinds.get(kind, 0) + n
    per_run: dict[str, dict[str, Any]] = {}
    for entry in agents:
        totals = per_run.setdefault(
            entry["run"],
            {
                "run": entry["run"],
                "agents": 0,
                "events": 0,
                "steps": 0,
                "first_at_ms": entry["first_at_ms"],
                "last_at_ms": entry["last_at_ms"],
            },
        )
        totals["agents"] += 1
        totals["events"] += entry["events"]
        totals["steps"] += entry["kinds"].get("obs", 0)
        totals["first_at_ms"] = min(totals["first_at_ms"], entry["first_at_ms"])
        totals["last_at_ms"] = max(totals["last_at_ms"], entry["last_at_ms"])
    for totals in per_run.values():
        totals.update(_rates(totals["events"], totals["steps"], totals))
    snaps = list_snapshots(log)
    return {
        "log": log.where,
        "dialect": log.dialect,
        "layout_version": layout,
        "layout_version_supported": LAYOUT_VERSION,
        "events": sum(e["events"] for e in agents),
        "runs": sorted({e["run"] for e in agents}),
        "run_rates": [per_run[r] for r in sorted(per_run)],
        "agents": agents,
        "kinds": kinds,
        "first_seq": min((e["first_seq"] for e in agents), default=0),
        "last_seq": max((e["last_seq"] for e in agents), default=0),
        "first_at_ms": min((e["first_at_ms"] for e in agents), default=None),
        "last_at_ms": max((e["last_at_ms"] for e in agents), default=None),
        "labels": n_labels,
        "archive": {
            "folder": None if folder is None else str(folder),
            "segments": len(found),
            "events": sum(seg.events for seg in found),
            "bytes": sum(seg.bytes for seg in found),
            "through_seq": max((seg.last_seq for seg in found), default=0),
        },
        "snapshots": [
            {"id": s.id, "seq": s.seq, "tag": s.tag, "scope": s.scope, "bytes": s.size}
            for s in snaps
        ],
    }


def _rates(events: int, steps: int, span: dict[str, Any]) -> dict[str, Any]:
    """Duration (s, first to last commit) and events and steps (observations) per second;
    rates are None where the span is under a millisecond."""
    duration = (span["last_at_ms"] - span["first_at_ms"]) / 1000
    return {
        "duration_s": duration,
        "events_per_s": events / duration if duration > 0 else None,
        "steps_per_s": steps / duration if duration > 0 else None,
    }


def integrity_check(log: SqlLog) -> str:
    """SQLite's ``PRAGMA integrity_check`` ("ok" when sound); "n/a" for other databases."""
    if log.dialect != "sqlite":
        return "n/a"
    with log.read_tx() as conn:
        rows = conn.exec_driver_sql("PRAGMA integrity_check").all()
    return "; ".join(str(r[0]) for r in rows)


def fold_check(log: SqlLog) -> list[dict[str, Any]]:
    """Every event of the log that the fold refuses after the events before it in its
    stream (the write-time rule, :meth:`sct_model.fold.Position.admit`), with its seq and why;
    an empty list for a log that folds from the first event to the last."""
    gate = Gate()
    refused: list[dict[str, Any]] = []

    def broken(seq: int, why: str) -> None:  # a row that makes no event (raw SQL)
        refused.append({"seq": seq, "kind": "?", "run": "?", "agent": "?", "why": why})

    for stored in log.read(on_broken=broken):
        try:
            gate.admit(stored.event)
        except FoldError as exc:
            e = stored.event
            refused.append(
                {"seq": stored.seq, "kind": e.kind, "run": e.run, "agent": e.agent, "why": str(exc)}
            )
    return refused

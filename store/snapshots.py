"""Snapshots: a fold's state up to seq N, kept in the log's database as a disposable cache.

A snapshot row holds a fold's state (:meth:`sct_model.fold.Fold.state_dict`) encoded by
:func:`encode_snapshot` (numpy .npz with a JSON ``meta`` array, no pickle), the seq it
covers, the fold's ``version_tag`` (code and parameter version: history lengths, belief) and
the replay's scope (all agents, or one run / agent).  Loading takes the latest snapshot of the
same tag and scope at or before the wanted seq that restores cleanly; any other is ignored,
never trusted.  The log stays the truth: deleting every snapshot only makes the next replay
slower.
"""

from __future__ import annotations

import io
import json
import time
from dataclasses import dataclass

import numpy as np
from sqlalchemy import delete, func, insert, select

from sct_model.fold import Fold
from sensorimotor.store import schema
from sensorimotor.store.log import SqlLog


def encode_snapshot(fold: Fold) -> bytes:
    """The whole state of ``fold`` as bytes: its arrays and its JSON values (as the array
    ``meta``) in one numpy .npz (no pickle)."""
    meta, arrays = fold.state_dict()
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # type: ignore[arg-type]
    return buf.getvalue()


def decode_snapshot(blob: bytes, verify: bool = False) -> Fold:
    """The fold of :func:`encode_snapshot` bytes; ValueError where they are not a snapshot
    (or one of another fold version)."""
    try:
        data = np.load(io.BytesIO(blob), allow_pickle=False)
        meta = json.loads(bytes(data["meta"]).decode())
    except Exception as exc:
        raise ValueError(f"not an sct snapshot: {exc}") from None
    try:
        return Fold.from_state_dict(meta, data, verify)
    except (KeyError, TypeError, IndexError) as exc:
        raise ValueError(f"not an sct snapshot: {exc!r} missing or malformed") from None


def scope_of(run: str | None = None, agent: str | None = None) -> str:
    """The scope string of a replay of ``run`` / ``agent`` (None: all)."""
    return json.dumps({"agent": agent, "run": run}, sort_keys=True, separators=(",", ":"))


@dataclass(frozen=True, slots=True)
class SnapshotInfo:
    id: int
    seq: int
    tag: str
    scope: str
    created: float
    size: int


def save_snapshot(log: SqlLog, fold: Fold, seq: int, *, scope: str | None = None) -> int:
    """Store ``fold`` as covering every event of ``scope`` with seq <= ``seq``; its id."""
    blob = encode_snapshot(fold)
    with log.write_tx(lock_events=False) as conn:
        result = conn.execute(
            insert(schema.snapshots)
            .values(
                seq=int(seq),
                tag=fold.version_tag,
                scope=scope or scope_of(),
                created=time.time(),
                blob=blob,
            )
            .returning(schema.snapshots.c.id)
        )
        return int(result.scalar_one())


def load_snapshot(
    log: SqlLog,
    tag: str,
    *,
    scope: str | None = None,
    upto: int | None = None,
    verify: bool = False,
) -> tuple[int, Fold] | None:
    """(seq, fold) of the latest valid snapshot with ``tag`` and ``scope`` at or before
    ``upto``; None if there is none.  Snapshots that do not restore, or restore to another
    version tag, are skipped."""
    table = schema.snapshots
    query = (
        select(table.c.id, table.c.seq)
        .where(table.c.tag == tag, table.c.scope == (scope or scope_of()))
        .order_by(table.c.seq.desc(), table.c.id.desc())
    )
    if upto is not None:
        query = query.where(table.c.seq <= upto)
    with log.read_tx() as conn:
        candidates = [(int(i), int(s)) for i, s in conn.execute(query)]
    for snap_id, seq in candidates:
        with log.read_tx() as conn:
            blob = conn.execute(select(table.c.blob).where(table.c.id == snap_id)).scalar_one()
        try:
            fold = decode_snapshot(bytes(blob), verify=verify)
        except ValueError:
            continue  # not a snapshot of this code: ignore it
        if fold.version_tag == tag:
            return seq, fold
    return None


def list_snapshots(log: SqlLog) -> list[SnapshotInfo]:
    table = schema.snapshots
    query = select(
        table.c.id,
        table.c.seq,
        table.c.tag,
        table.c.scope,
        table.c.created,
        func.length(table.c.blob),
    ).order_by(table.c.id)
    with log.read_tx() as conn:
        return [
            SnapshotInfo(int(i), int(s), str(t), str(sc), float(c), int(n or 0))
            for i, s, t, sc, c, n in conn.execute(query)
        ]


def prune_snapshots(log: SqlLog, keep: int = 2) -> int:
    """Delete all but the ``keep`` latest snapshots of each (tag, scope); how many went."""
    gone: list[int] = []
    seen: dict[tuple[str, str], int] = {}
    for info in sorted(list_snapshots(log), key=lambda s: (s.seq, s.id), reverse=True):
        key = (info.tag, info.scope)
        seen[key] = seen.get(key, 0) + 1
        if seen[key] > keep:
            gone.append(info.id)
    if gone:
        with log.write_tx(lock_events=False) as conn:
            conn.execute(delete(schema.snapshots).where(schema.snapshots.c.id.in_(gone)))
    return len(gone)

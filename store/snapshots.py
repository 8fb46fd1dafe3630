"""Snapshots: a fold's state up to seq N, kept in the log's database as a disposable cache.

A snapshot row holds a fold's state (:meth:`sct_model.fold.Fold.state_dict`) encoded by
:func:`encode_snapshot` (numpy .npz with a JSON ``meta`` array, no pickle), the seq it
covers, the fold's ``version_tag`` (code and parameter version: history lengths, belief) and
the replay's scope (all agents, or one run / agent).  Loading takes the latest snapshot of the
same tag and scope at or before the wanted seq that restores cleanly; any other is ignored,
never trusted.  The log stays the truth: deleting every snapshot only makes the next replay
slower.

A snapshot also records the position of each stream it covers (the seq of the last event of
the stream folded into it, ``sct_snapshot_positions``), so that it never hides a row: rows
at or before its seq that it does not cover (another writer's, stored while the fold did not
look) are folded when it is loaded, stream by stream.  A snapshot written before snapshots
recorded positions is ignored, with a warning.  Positions count archived rows too
(:func:`positions_upto`); a snapshot whose seq falls inside an archive segment is not used.
"""

from __future__ import annotations

import io
import json
import logging
import time
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from sqlalchemy import Connection, delete, func, insert, inspect, select

from sct_model.fold import Fold, FoldError
from sensorimotor.store import schema
from sensorimotor.store.archive import archived_through, segments
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import Stream

log_ = logging.getLogger("sct.store")


COMPRESS_LEVEL = 1
"""zlib level of a snapshot's arrays: a model's SMC keys and counts shrink about ninefold at
the fastest level, where the higher ones gain little more for several times the time."""


def encode_snapshot(fold: Fold) -> bytes:
    """The whole state of ``fold`` as bytes: its arrays and its JSON values (as the array
    ``meta``) in one numpy .npz (no pickle), each compressed (``np.load`` reads it as it
    reads an uncompressed one, which snapshots were before)."""
    meta, arrays = fold.state_dict()
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=COMPRESS_LEVEL) as zf:
        for name, value in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(value), allow_pickle=False)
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


def save_snapshot(
    log: SqlLog,
    fold: Fold,
    seq: int,
    *,
    scope: str | None = None,
    positions: Mapping[Stream, int] | None = None,
) -> int:
    """Store ``fold`` as covering the events of ``scope`` with seq <= ``seq``; its id.

    ``positions``: the position of each stream of ``fold`` (the seq of the last event of it
    folded), from a writer that knows what it folded (``sensorimotor.store.discipline.FoldWriter``);
    None: each stream of ``fold`` counts as folded up to ``seq`` (true of a fold that has
    read the log up to ``seq``).  Streams of the log that ``fold`` lacks are not covered."""
    covered = _covered(log, fold, seq, positions)
    blob = encode_snapshot(fold)
    with log.write_tx(lock_events=False) as conn:
        schema.snapshot_positions.create(conn, checkfirst=True)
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
        snap_id = int(result.scalar_one())
        conn.execute(
            insert(schema.snapshot_positions).values(
                snapshot=snap_id, positions=_dump_positions(covered)
            )
        )
        return snap_id


def _covered(
    log: SqlLog, fold: Fold, seq: int, positions: Mapping[Stream, int] | None
) -> dict[Stream, int]:
    """The position of each stream of ``fold`` as the snapshot records it."""
    mine = list(fold.agents)
    if positions is None:
        found = positions_upto(log, seq, mine)
        return {} if found is None else found  # (None: inside a segment; never loaded)
    return {s: min(int(positions[s]), int(seq)) for s in mine if positions.get(s)}


def _dump_positions(positions: Mapping[Stream, int]) -> str:
    rows = [[run, agent, int(at)] for (run, agent), at in sorted(positions.items())]
    return json.dumps({"v": 1, "streams": rows}, separators=(",", ":"))


def _load_positions(text: str) -> dict[Stream, int] | None:
    try:
        data = json.loads(text)
        return {(str(r), str(a)): int(at) for r, a, at in data["streams"]}
    except (ValueError, KeyError, TypeError):
        return None


def load_snapshot(
    log: SqlLog,
    tag: str,
    *,
    scope: str | None = None,
    upto: int | None = None,
    verify: bool = False,
    streams: list[Stream] | None = None,
) -> tuple[int, Fold] | None:
    """(seq, fold) of the latest valid snapshot with ``tag`` and ``scope`` at or before
    ``upto``; None if there is none.  Snapshots that do not restore, or restore to another
    version tag, are skipped; so are snapshots that record no stream positions (with a
    warning).  The rows at or before ``seq`` of the streams in ``scope`` that the snapshot
    does not cover are folded into it (module docstring).  ``streams``: only those streams
    are wanted (the fold keeps just them; only their uncovered rows are folded)."""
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
        recorded = _recorded_positions(conn, [i for i, _s in candidates])
    old = [snap_id for snap_id, _seq in candidates if snap_id not in recorded]
    if old:
        log_.warning(
            "log %s: %d snapshot(s) written before snapshots recorded the position of each "
            "stream they cover are ignored (they may hide rows of another writer); the "
            "next snapshot replaces them",
            log.where,
            len(old),
        )
    for snap_id, seq in candidates:
        covered = recorded.get(snap_id)
        if covered is None:
            continue
        with log.read_tx() as conn:
            blob = conn.execute(select(table.c.blob).where(table.c.id == snap_id)).scalar_one()
        try:
            fold = decode_snapshot(bytes(blob), verify=verify)
        except ValueError:
            continue  # not a snapshot of this code: ignore it
        if fold.version_tag != tag:
            continue
        if streams is not None:
            keep = set(streams)
            for key in [k for k in fold.agents if k not in keep]:
                fold.detach(*key)
        if _fold_uncovered(log, fold, seq, covered, scope, streams):
            return seq, fold
    return None


def _recorded_positions(conn: Connection, ids: list[int]) -> dict[int, dict[Stream, int]]:
    """Snapshot id -> the stream positions it records (snapshots without: left out)."""
    if not ids or not inspect(conn).has_table(schema.snapshot_positions.name):
        return {}
    table = schema.snapshot_positions
    out: dict[int, dict[Stream, int]] = {}
    query = select(table.c.snapshot, table.c.positions).where(table.c.snapshot.in_(ids))
    for snap_id, text in conn.execute(query):
        positions = _load_positions(str(text))
        if positions is not None:
            out[int(snap_id)] = positions
    return out


def _fold_uncovered(
    log: SqlLog,
    fold: Fold,
    seq: int,
    covered: Mapping[Stream, int],
    scope: str | None,
    streams: list[Stream] | None = None,
) -> bool:
    """Fold into ``fold`` the rows at or before ``seq`` of the streams in ``scope`` that the
    snapshot does not cover; False where the snapshot is not of this log (it covers rows
    that the log does not have)."""
    wanted = json.loads(scope or scope_of())
    run, agent = wanted.get("run"), wanted.get("agent")
    heads = positions_upto(log, seq, streams)
    if heads is None:  # its seq is inside an archive segment: not checked, so not used
        return False
    for stream, head in heads.items():
        if (run is not None and stream[0] != run) or (agent is not None and stream[1] != agent):
            continue
        at = covered.get(stream, 0)
        if head < at:
            return False
        if head == at:
            continue
        for stored in log.read(at, seq, run=stream[0], agent=stream[1]):
            try:
                fold.apply(stored.event)
            except FoldError:  # refused (a log written before the write-time rule): skipped
                continue  # as a replay skips it
    return True


def positions_upto(
    log: SqlLog, seq: int, streams: list[Stream] | None = None
) -> dict[Stream, int] | None:
    """:meth:`SqlLog.positions` as of ``seq`` over archive and live rows: the archived
    streams' positions from the segments' summaries; None where ``seq`` falls inside a
    segment (its positions there are not recorded)."""
    live = log.positions(upto=seq, streams=streams)
    with log.read_tx() as conn:
        found = segments(conn)
        names = log.stream_names(conn) if found else {}
    if any(s.first_seq <= seq < s.last_seq for s in found):
        return None
    out: dict[Stream, int] = {}
    for segment in found:
        if segment.last_seq > seq:
            continue
        for sid, _kind, _n, _lo, hi, *_rest in segment.summary:
            name = names.get(int(sid))
            if name is not None:
                out[name] = max(out.get(name, 0), int(hi))
    if streams is not None:
        wanted = set(streams)
        out = {name: at for name, at in out.items() if name in wanted}
    out.update(live)  # live rows come after every archived one
    return out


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
    """Delete all but the ``keep`` latest snapshots after the archive's boundary of each
    (tag, scope) and, at or before it, all but the latest (where folding over the archive
    starts: the next archive folds on from it); how many went.  A snapshot the boundary's
    supersedes only takes room: the events before it are in the archive."""
    with log.read_tx() as conn:
        through = archived_through(conn)
    gone: list[int] = []
    after: dict[tuple[str, str], int] = {}
    boundary: set[tuple[str, str]] = set()
    for info in sorted(list_snapshots(log), key=lambda s: (s.seq, s.id), reverse=True):
        key = (info.tag, info.scope)
        if info.seq > through:
            after[key] = after.get(key, 0) + 1
            if after[key] > keep:
                gone.append(info.id)
        elif key in boundary:
            gone.append(info.id)
        else:
            boundary.add(key)
    _delete(log, gone)
    return len(gone)


def drop_snapshots(log: SqlLog, tag: str, scope: str, upto: int) -> int:
    """Delete the snapshots of ``tag`` and ``scope`` at or before ``upto`` (the archive's,
    before it writes the one at its new boundary, so that their room is free for it); how
    many went."""
    table = schema.snapshots
    query = select(table.c.id).where(
        table.c.tag == tag, table.c.scope == scope, table.c.seq <= upto
    )
    with log.read_tx() as conn:
        gone = [int(i) for i in conn.execute(query).scalars()]
    _delete(log, gone)
    return len(gone)


def _delete(log: SqlLog, gone: list[int]) -> None:
    if not gone:
        return
    with log.write_tx(lock_events=False) as conn:
        conn.execute(delete(schema.snapshots).where(schema.snapshots.c.id.in_(gone)))
        if inspect(conn).has_table(schema.snapshot_positions.name):
            table = schema.snapshot_positions
            conn.execute(delete(table).where(table.c.snapshot.in_(gone)))

"""The database of a log under retention stays bounded: archive after archive, the file
settles at the retention's events plus the model's snapshot and does not grow with the
number of archives (docs/store.md, "The database's size")."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from sct_model.events import Event
from sct_model.fold import Fold
from sensorimotor.store.archiving import Retention, archive
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay
from sensorimotor.store.snapshots import decode_snapshot, encode_snapshot, list_snapshots, scope_of
from tests.synthetic import walk_events

ROUNDS = 8
STEPS = 1500
"""Steps a round writes: the model (2 sensors, 2 actions, history 1) has seen every SMC it
will see after the first round, so its snapshot stops growing."""


def _file_bytes(db: Path) -> int:
    return sum(p.stat().st_size for p in db.parent.glob(db.name + "*") if p.is_file())


def _rounds() -> list[list[Event]]:
    events = list(
        walk_events(
            ROUNDS * STEPS, n_actions=2, n_sensors=2, histories=(1,), episode=300, end=False
        )
    )
    per = len(events) // ROUNDS
    return [events[i * per : (i + 1) * per if i < ROUNDS - 1 else None] for i in range(ROUNDS)]


def test_the_file_stays_bounded_archive_after_archive(tmp_path: Path) -> None:
    db = tmp_path / "log.db"
    sizes: list[int] = []
    with SqlLog.open(str(db)) as log:
        for events in _rounds():
            log.append(events)
            report = archive(log, Retention(keep_events=len(events)))
            sizes.append(_file_bytes(db))
            kept = [s for s in list_snapshots(log) if s.scope == scope_of()]
            if report.moved:  # only the boundary's snapshot: the ones it supersedes are gone
                assert [s.seq for s in kept] == [report.boundary]
        assert replay(log).fold.summary() == replay(log, use_snapshots=False).fold.summary()
    settled = sizes[2]  # two rounds live at the peak, the first archive's tables made
    slack = 8 * 4096  # the segments' rows and a page here and there of the indexes' balance
    assert max(sizes[2:]) <= settled + slack, sizes


def test_a_snapshot_is_compressed_and_an_uncompressed_one_still_loads() -> None:
    """The snapshots are most of a database under retention: their arrays are stored
    compressed; one written before (plain .npz) restores as it did."""
    fold = Fold()
    for event in walk_events(3000, histories=(1, 2, 3), end=False):
        fold.apply(event)
    blob = encode_snapshot(fold)
    meta, arrays = fold.state_dict()
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    plain = io.BytesIO()
    np.savez(plain, **arrays)  # type: ignore[arg-type]
    assert len(blob) < len(plain.getvalue()) / 3
    for stored in (blob, plain.getvalue()):
        assert decode_snapshot(stored).summary() == fold.summary()

"""The event log: append-only, idempotent, replayable (see docs/store.md).

Layers: :mod:`~sensorimotor.store.schema` (tables, triggers, layout version),
:mod:`~sensorimotor.store.engine` (``--db`` values, connection settings),
:mod:`~sensorimotor.store.codec` (event <-> row), :mod:`~sensorimotor.store.recorder` (the
recorder interface and the in-memory recorder), :mod:`~sensorimotor.store.log` (the SQLAlchemy
recorder), :mod:`~sensorimotor.store.writer` (batched writer thread),
:mod:`~sensorimotor.store.jsonl` (JSON Lines), :mod:`~sensorimotor.store.scan` +
:mod:`~sensorimotor.store.replay` (vectorized replay), :mod:`~sensorimotor.store.snapshots`,
:mod:`~sensorimotor.store.upgrade` (a copy at the current schema),
:mod:`~sensorimotor.store.info`.
"""

from sensorimotor.store.engine import DEFAULT_DB, ENV_DB, resolve_url
from sensorimotor.store.errors import LogError
from sensorimotor.store.info import log_info
from sensorimotor.store.jsonl import export_jsonl, import_jsonl, read_jsonl
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import InMemoryRecorder, Receipt, Recorder, StoredEvent
from sensorimotor.store.replay import ReplayResult, replay
from sensorimotor.store.schema import LAYOUT_VERSION
from sensorimotor.store.snapshots import load_snapshot, prune_snapshots, save_snapshot
from sensorimotor.store.writer import BatchWriter, Ticket, WriterClosed

__all__ = [
    "DEFAULT_DB",
    "ENV_DB",
    "LAYOUT_VERSION",
    "BatchWriter",
    "InMemoryRecorder",
    "LogError",
    "Receipt",
    "Recorder",
    "ReplayResult",
    "SqlLog",
    "StoredEvent",
    "Ticket",
    "WriterClosed",
    "export_jsonl",
    "import_jsonl",
    "load_snapshot",
    "log_info",
    "prune_snapshots",
    "read_jsonl",
    "replay",
    "resolve_url",
    "save_snapshot",
]

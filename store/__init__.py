"""The event log: append-only, idempotent, replayable (see docs/store.md).

Layers: :mod:`store.schema` (tables, triggers, layout version), :mod:`store.engine` (``--db``
values, connection settings), :mod:`store.codec` (event <-> row), :mod:`store.recorder` (the
recorder interface and the in-memory recorder), :mod:`store.log` (the SQLAlchemy recorder),
:mod:`store.writer` (batched writer thread), :mod:`store.jsonl` (JSON Lines),
:mod:`store.scan` + :mod:`store.replay` (vectorized replay), :mod:`store.snapshots`,
:mod:`store.info`, :mod:`store.discipline` (the write discipline from a writer's side).
"""

from sensorimotor.store.discipline import FoldWriter
from sensorimotor.store.engine import DEFAULT_DB, ENV_DB, resolve_url
from sensorimotor.store.errors import ConcurrencyConflict, LogError
from sensorimotor.store.info import log_info
from sensorimotor.store.jsonl import export_jsonl, import_jsonl, read_jsonl
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import NO_STREAM, InMemoryRecorder, Receipt, Recorder, StoredEvent
from sensorimotor.store.replay import ReplayResult, replay
from sensorimotor.store.schema import LAYOUT_VERSION
from sensorimotor.store.snapshots import load_snapshot, prune_snapshots, save_snapshot
from sensorimotor.store.writer import BatchWriter, Ticket, WriterClosed

__all__ = [
    "DEFAULT_DB",
    "ENV_DB",
    "LAYOUT_VERSION",
    "NO_STREAM",
    "BatchWriter",
    "ConcurrencyConflict",
    "FoldWriter",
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

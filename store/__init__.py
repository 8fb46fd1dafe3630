"""The event log: append-only, idempotent, replayable (see docs/store.md).

Layers: :mod:`~sensorimotor.store.schema` (tables, triggers, layout version),
:mod:`~sensorimotor.store.engine` (``--db`` values, connection settings),
:mod:`~sensorimotor.store.codec` (event <-> row), :mod:`~sensorimotor.store.recorder` (the
recorder interface and the in-memory recorder), :mod:`~sensorimotor.store.log` (the SQLAlchemy
recorder), :mod:`~sensorimotor.store.writer` (batched writer thread),
:mod:`~sensorimotor.store.jsonl` (JSON Lines), :mod:`~sensorimotor.store.scan` +
:mod:`~sensorimotor.store.replay` (vectorized replay), :mod:`~sensorimotor.store.snapshots`,
:mod:`~sensorimotor.store.upgrade` (a copy at the current schema),
:mod:`~sensorimotor.store.info`, :mod:`~sensorimotor.store.discipline` (the write discipline from a
writer's side).  The package's names are imported when first used: a
command's ``--help`` imports no SQLAlchemy.
"""

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sensorimotor.store.discipline import FoldWriter
    from sensorimotor.store.engine import DEFAULT_DB, ENV_DB, resolve_url
    from sensorimotor.store.errors import ConcurrencyConflict, LogError
    from sensorimotor.store.info import log_info
    from sensorimotor.store.jsonl import export_jsonl, import_jsonl, read_jsonl
    from sensorimotor.store.log import SqlLog
    from sensorimotor.store.recorder import (
        NO_STREAM,
        InMemoryRecorder,
        Receipt,
        Recorder,
        StoredEvent,
    )
    from sensorimotor.store.replay import ReplayResult, replay
    from sensorimotor.store.schema import LAYOUT_VERSION
    from sensorimotor.store.snapshots import load_snapshot, prune_snapshots, save_snapshot
    from sensorimotor.store.writer import BatchWriter, Ticket, WriterClosed

_HOME = {
    "FoldWriter": "discipline",
    "ConcurrencyConflict": "errors",
    "NO_STREAM": "recorder",
    "DEFAULT_DB": "names",
    "ENV_DB": "names",
    "resolve_url": "engine",
    "LogError": "errors",
    "log_info": "info",
    "export_jsonl": "jsonl",
    "import_jsonl": "jsonl",
    "read_jsonl": "jsonl",
    "SqlLog": "log",
    "InMemoryRecorder": "recorder",
    "Receipt": "recorder",
    "Recorder": "recorder",
    "StoredEvent": "recorder",
    "ReplayResult": "replay",
    "replay": "replay",
    "LAYOUT_VERSION": "schema",
    "load_snapshot": "snapshots",
    "prune_snapshots": "snapshots",
    "save_snapshot": "snapshots",
    "BatchWriter": "writer",
    "Ticket": "writer",
    "WriterClosed": "writer",
}
"""Where each name of the package lives: imported on first use (PEP 562), so that a module
of the package (``sensorimotor.store.names``, for ``sct --help``) is imported without SQLAlchemy."""


def __getattr__(name: str) -> Any:
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f"{__name__}.{home}"), name)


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

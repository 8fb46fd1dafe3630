"""The retention of ``sct serve --retain-days N`` (or ``--retain-events N``): the log's sealed
events older than that are archived (:mod:`sensorimotor.store.archiving`) now and then, by a
thread of its own on a connection of its own, off the step path.

The archive is one more writer of the log the service writes, and it is the service's own:
on SQLite the service holds the file's one-service lock, on PostgreSQL one archive at a time
runs (the archive's advisory lock).  It deletes only rows a committed segment holds and never
the tail of a run that goes on, so the service's positions and episode counts, read from
those tails, stay as they are; the commits of the service wait for its transactions (one per
segment) as they wait for any other writer's.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

from sqlalchemy.exc import SQLAlchemyError

from sensorimotor.store.archiving import ArchiveReport, Retention, archive
from sensorimotor.store.errors import LogError
from sensorimotor.store.log import SqlLog

log = logging.getLogger("sct.service")


class Retainer:
    """Archives ``db`` as ``keep`` says every ``every_s`` seconds (the first time at once),
    until :meth:`close`."""

    def __init__(
        self,
        db: str | None,
        keep: Retention,
        *,
        every_s: float = 3600.0,
        folder: str | Path | None = None,
    ) -> None:
        self.db, self.keep, self.every_s, self.folder = db, keep, every_s, folder
        self.passes = 0
        """Archive passes done (each may have moved nothing)."""
        self.moved = 0
        """Events moved by all passes."""
        self.last: ArchiveReport | None = None
        self.error: str | None = None
        """The latest pass's error (it is logged; the next pass tries again)."""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sct-retention", daemon=True)

    def start(self) -> Retainer:
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            with SqlLog.open(self.db, create=False) as sql_log:
                while not self._stop.is_set():
                    self._pass(sql_log)
                    self._stop.wait(self.every_s)
        except LogError as exc:  # the log cannot be opened: retention stops, the service not
            self.error = str(exc)
            log.error("retention stopped: %s", exc)

    def _pass(self, sql_log: SqlLog) -> None:
        try:
            report = archive(sql_log, self.keep, folder=self.folder)
        except (LogError, OSError, SQLAlchemyError) as exc:  # the next pass tries again
            self.error = str(exc)
            log.error("retention: the archive failed, the log is as it was: %s", exc)
        else:
            self.error = None
            self.last = report
            self.moved += report.moved
            if report.moved:
                log.info(
                    "retention: archived %d events into %d segment(s) (every event up to seq "
                    "%d is archived, %d live)",
                    report.moved,
                    len(report.segments),
                    report.boundary,
                    report.live_events,
                )
        self.passes += 1

    def close(self) -> None:
        """Stop after the pass under way; safe to call twice."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()

    def __enter__(self) -> Retainer:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.close()

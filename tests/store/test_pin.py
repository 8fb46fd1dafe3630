"""A pinned log never goes on, unnoticed, on another connection: where the database ended
the one it was pinned to (and with it a session's locks), every read and write says so."""

from __future__ import annotations

import psycopg
import pytest

from sct_model.events import ActionEvent, ObsEvent, RunEvent
from sensorimotor.store.errors import ConnectionReplaced
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay


def _run() -> RunEvent:
    return RunEvent(run="r", agent="a", world="w", n_actions=2, n_sensors=2, histories=(1,), seed=0)


def test_a_pinned_log_refuses_a_replaced_connection(pg_url: str) -> None:
    with SqlLog.open(pg_url) as log:
        log.append([_run()])
        log.pin("its locks went with it")
        with log.read_tx() as conn:
            pid = int(conn.exec_driver_sql("SELECT pg_backend_pid()").scalar_one())
        plain = pg_url.replace("postgresql+psycopg://", "postgresql://").split("?")[0]
        with psycopg.connect(plain, autocommit=True) as admin:
            assert admin.execute("SELECT pg_terminate_backend(%s, 5000)", (pid,)).fetchone()
        with pytest.raises(Exception):  # noqa: B017 - the driver's error for the lost one
            log.last_seq()
        for attempt in (log.last_seq, lambda: log.append([_run()])):
            with pytest.raises(ConnectionReplaced, match="its locks went with it"):
                attempt()
        assert log.connection_lost
        # other connections of its engine (a replay's reader) are not concerned
        assert len(replay(pg_url, progress=False).fold.agents) == 1


def test_an_unpinned_log_reconnects(pg_url: str) -> None:
    with SqlLog.open(pg_url) as log:
        log.append([_run()])
        with log.read_tx() as conn:
            pid = int(conn.exec_driver_sql("SELECT pg_backend_pid()").scalar_one())
        plain = pg_url.replace("postgresql+psycopg://", "postgresql://").split("?")[0]
        with psycopg.connect(plain, autocommit=True) as admin:
            admin.execute("SELECT pg_terminate_backend(%s, 5000)", (pid,))
        with pytest.raises(Exception):  # noqa: B017
            log.last_seq()
        assert log.last_seq() == 1 and not log.connection_lost


def test_the_one_trip_step_goes_on_over_a_new_connection(pg_url: str) -> None:
    """The step's INSERT is prepared on the connection: where the server ended it mid-run,
    the failing step says so, and the next one, on the new connection, prepares it again."""
    obs = [ObsEvent(run="r", agent="a", t=t, s=t % 2) for t in range(4)]
    acts = [ActionEvent(run="r", agent="a", t=t, a=1) for t in range(4)]
    with SqlLog.open(pg_url) as log:
        log.append([_run()])
        for t in (0, 1):  # the second step is a one-trip one: the statement is prepared
            assert log.append([obs[t], acts[t]]).stored == 2
        with log.read_tx() as conn:
            pid = int(conn.exec_driver_sql("SELECT pg_backend_pid()").scalar_one())
        plain = pg_url.replace("postgresql+psycopg://", "postgresql://").split("?")[0]
        with psycopg.connect(plain, autocommit=True) as admin:
            admin.execute("SELECT pg_terminate_backend(%s, 5000)", (pid,))
        with pytest.raises(Exception):  # noqa: B017 - the driver's error for the lost one
            log.append([obs[2], acts[2]])
        for t in (2, 3):
            assert log.append([obs[t], acts[t]]).stored == 2
        prepared = "SELECT count(*) FROM pg_prepared_statements WHERE name LIKE 'sct_append_step%'"
        assert log._dbapi().execute(prepared).fetchone() == (1,)  # on the new connection
        assert [s.event for s in log.read()][1:] == [e for t in range(4) for e in (obs[t], acts[t])]

"""A batch on PostgreSQL goes as one INSERT of column arrays: in order, duplicates skipped
(also within the batch), all or nothing."""

from __future__ import annotations

from dataclasses import replace

import pytest

from sct_model.events import ActionEvent, ObsEvent, RunEvent
from sensorimotor.store.log import SqlLog


def _run(agent: str) -> RunEvent:
    return RunEvent(
        run="r", agent=agent, world="toy", n_actions=3, n_sensors=4, histories=(1,), seed=1
    )


def test_a_batch_keeps_its_order_and_skips_duplicates(pg_url: str) -> None:
    with SqlLog.open(pg_url) as log:
        assert log.append([_run("a"), _run("b")]).stored == 2
        batch = []
        for t in range(5):
            for agent in ("b", "a"):
                batch.append(ObsEvent(run="r", agent=agent, t=t, s=t % 4, object="cup"))
                batch.append(ActionEvent(run="r", agent=agent, t=t, a=t % 3, episode=1))
        doubled = [*batch[:4], batch[1], *batch[4:]]  # an action twice within the batch
        receipt = log.append(doubled)
        assert (receipt.stored, receipt.duplicates) == (len(batch), 1)
        stored = list(log.read())
        assert [s.event for s in stored[2:]] == batch
        assert receipt.last_seq == stored[-1].seq
        again = log.append(batch[4:])  # stored already (after the episodes' first steps)
        assert (again.stored, again.duplicates) == (0, len(batch) - 4)
        assert again.last_seq == receipt.last_seq


def test_a_failed_batch_stores_nothing_and_the_log_goes_on(pg_url: str) -> None:
    with SqlLog.open(pg_url) as log:
        log.append([_run("a")])
        batch = [ObsEvent(run="r", agent="a", t=0, s=1), ActionEvent(run="r", agent="a", t=0, a=2)]
        good = log._sql
        log._sql = replace(
            good, insert_columns=str(good.insert_columns).replace("bigint[]", "nope[]")
        )
        with pytest.raises(Exception, match="nope"):
            log.append(batch)
        log._sql = good
        assert [s.event.kind for s in log.read()] == ["run"]
        assert log.append(batch).stored == 2
        assert [s.event for s in log.read()][1:] == batch

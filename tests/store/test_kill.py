"""Nothing lost: SIGKILL a writer process in the middle of its batches, again and again; the
file stays sound, every acknowledged batch is there, and no batch is there in part."""

from __future__ import annotations

import functools
import os
import random
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

from sct_model.events import ObsEvent
from sensorimotor.store.log import SqlLog
from tests.waiting import CEILING_S, wait_until

ROOT = Path(__file__).resolve().parents[2]
BATCH = 250
CHILD = r"""
import os, sys
from sct_model.events import ObsEvent, RunEvent
from sensorimotor.store.log import SqlLog
from sensorimotor.store.writer import BatchWriter

db, acks, run = sys.argv[1], sys.argv[2], sys.argv[3]
BATCH = int(sys.argv[4])
fd = os.open(acks, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
with BatchWriter(lambda: SqlLog.open(db), max_batch=4 * BATCH, max_delay=0.001) as w:
    w.append([RunEvent(run=run, agent="a", world="w", n_actions=2, n_sensors=2,
                       histories=(1,), seed=0)])
    k = 0
    while True:
        tickets = []
        for j in range(3):  # several submissions in flight: the writer may merge them
            b = k + j
            events = [ObsEvent(run=run, agent="a", t=b * BATCH + i, s=i % 2)
                      for i in range(BATCH)]
            tickets.append((b, w.submit(events)))
        for b, ticket in tickets:
            ticket.result()
            os.write(fd, f"{run} {b}\n".encode())  # acknowledged: committed
        k += 3
"""


def _two_acked(child: subprocess.Popen[bytes], acks: Path, tag: str) -> bool:
    """Whether the child acknowledged two batches (or ended: the test then says why)."""
    return child.poll() is not None or (acks.exists() and acks.read_text().count(tag) >= 2)


def test_sigkill_in_the_middle_of_batches_loses_nothing(tmp_path: Path) -> None:
    db = tmp_path / "log.db"
    acks = tmp_path / "acks.txt"
    SqlLog.open(str(db)).close()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    rng = random.Random(1)
    kills = 0
    for round_ in range(5):
        with subprocess.Popen(  # killed on the way out, should the test fail first
            [sys.executable, "-c", CHILD, str(db), str(acks), f"run{round_}", str(BATCH)],
            env=env,
            cwd=ROOT,
            stderr=subprocess.PIPE,
        ) as child:
            try:
                two_acked = functools.partial(_two_acked, child, acks, f"run{round_} ")
                wait_until(two_acked, "two batches acknowledged")
                assert child.poll() is None, child.stderr.read().decode() if child.stderr else ""
                time.sleep(rng.uniform(0.0, 0.15))  # somewhere in the middle of a batch
            finally:
                child.send_signal(signal.SIGKILL)
                child.wait(timeout=CEILING_S)
        assert child.returncode == -signal.SIGKILL
        kills += 1

    con = sqlite3.connect(db)
    try:
        assert con.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        rows = con.execute(
            "SELECT s.run, e.t FROM sct_events e JOIN sct_streams s ON s.id = e.stream "
            "WHERE e.kind = 1"
        ).fetchall()
    finally:
        con.close()
    present: dict[tuple[str, int], int] = {}
    for run, t in rows:
        key = (str(run), int(t) // BATCH)
        present[key] = present.get(key, 0) + 1
    acked = {(line.split()[0], int(line.split()[1])) for line in acks.read_text().splitlines()}
    assert kills == 5 and len(acked) >= 10
    missing = [key for key in acked if present.get(key) != BATCH]
    assert missing == []  # every acknowledged batch, complete
    partial = {key: n for key, n in present.items() if n != BATCH}
    assert partial == {}  # no batch half-written
    with SqlLog.open(str(db), create=False) as log:  # and the log still reads and appends
        assert sum(1 for _ in log.read()) == len(rows) + 5
        more = [ObsEvent(run="run0", agent="a", t=10**9 + i, s=0) for i in range(3)]
        assert log.append(more).stored == 3

"""How ``sct serve`` starts on a SQLite log: lazily, folding only the runs that go on.

A run goes on where it is its agent's latest run and has no ``end``; every other run is in
the log only (services/gone.py), folded on demand by a query that needs it.  The log's
streams, in the order they started, name each agent's latest run; those runs are replayed in
one pass (``replay(streams=...)``: one look at the stream names, one read of their rows) and
kept where they have not ended, whatever the number of agents: a restart after 20,000 ended
runs of 50 agents takes 0.23 CPU s, where folding them all takes 10.3
(bench/bench_lazy_start.py, docs/performance.md).  A latest run with a snapshot of its own
(an agent parked while it went on, services/parking.py) is replayed on its own, from that
snapshot.

With ``strict`` (which must look at every event) the whole log is folded as before and the
service lets go of the runs that do not go on.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

from sct_model import BeliefConfig
from sct_model.fold import Fold
from sensorimotor.services.gone import UNKNOWN
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import DEFAULT_BELIEF, ReplayResult, replay
from sensorimotor.store.snapshots import list_snapshots, scope_of

log = logging.getLogger("sct.service")


@dataclass
class Start:
    """The fold of the running runs, and what is left of the others: (run, agent, digest,
    ended)."""

    result: ReplayResult
    gone: list[tuple[str, str, int, bool]] = field(default_factory=list)
    lazy: bool = False


def start(sql_log: SqlLog, *, belief: BeliefConfig = DEFAULT_BELIEF, strict: bool = False) -> Start:
    """Fold what a service needs to start on ``sql_log`` (see the module docstring), its
    models' belief kept by ``belief``."""
    if strict:
        return Start(replay(sql_log, belief=belief, progress=False, strict=True))
    began = time.perf_counter()
    last_seq = sql_log.last_seq()
    latest: dict[str, tuple[str, str]] = {}
    streams = [name for _sid, name in sorted(sql_log.stream_names().items())]
    for run, agent in streams:  # in the order they started: the latest of each agent wins
        latest[agent] = (run, agent)
    scopes = {info.scope for info in list_snapshots(sql_log)}
    parked = [key for key in latest.values() if scope_of(*key) in scopes]
    rest = [key for key in latest.values() if scope_of(*key) not in scopes]
    parts = [
        replay(sql_log, upto=last_seq, run=r, agent=a, belief=belief, progress=False)
        for r, a in parked
    ]
    if rest:
        parts.append(replay(sql_log, upto=last_seq, streams=rest, belief=belief, progress=False))
    states = {key: st for one in parts for key, st in one.fold.agents.items()}
    fold = Fold(None, belief)
    for key in latest.values():  # agent by agent, in the order they started
        st = states.get(key)
        if st is not None and not st.ended:
            fold.attach(st)
    skipped = sorted(seq_why for one in parts for seq_why in one.skipped)
    folded = sum(one.folded for one in parts)
    # (the others: a replaced run counts as ended here, so a stray end of it is a duplicate)
    gone = [(r, a, UNKNOWN, True) for r, a in streams if (r, a) not in fold.agents]
    seconds = time.perf_counter() - began
    snapshot = max((one.snapshot_seq for one in parts if one.snapshot_seq), default=None)
    result = ReplayResult(fold, last_seq, folded, snapshot, True, seconds, skipped=skipped)
    return Start(result, gone, lazy=True)

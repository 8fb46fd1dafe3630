"""How ``sct serve`` starts on a SQLite log: lazily, folding only the runs that go on.

A run goes on where it is its agent's latest run and has no ``end``; every other run is in
the log only (services/gone.py), folded on demand by a query that needs it.  The log's
streams, in the order they started, name each agent's latest run; each is replayed on its own
and kept where it has not ended: a restart after 20,000 ended runs of four agents takes
0.5 CPU s (tests/services/test_lazy_start.py), where folding them all took 13.5.

Where the log has many agents (more than :data:`LAZY_MAX`), or with ``strict`` (which must
look at every event), the whole log is folded as before and the service lets go of the runs
that do not go on.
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

log = logging.getLogger("sct.service")

LAZY_MAX = 8
"""Agents a lazy start replays the latest run of, one by one, at most (more: one replay of
the whole log; each replay of one run costs a look at every stream's name)."""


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
    if len(latest) > LAZY_MAX:
        return Start(replay(sql_log, belief=belief, progress=False))
    fold = Fold(None, belief)
    skipped: list[tuple[int, str]] = []
    folded = 0
    for run, agent in latest.values():
        one = replay(sql_log, upto=last_seq, run=run, agent=agent, belief=belief, progress=False)
        skipped += one.skipped
        folded += one.folded
        st = one.fold.agents.get((run, agent))
        if st is not None and not st.ended:
            fold.attach(st)
    # (the others: a replaced run counts as ended here, so a stray end of it is a duplicate)
    gone = [(r, a, UNKNOWN, True) for r, a in streams if (r, a) not in fold.agents]
    seconds = time.perf_counter() - began
    result = ReplayResult(fold, last_seq, folded, None, True, seconds, skipped=skipped)
    return Start(result, gone, lazy=True)

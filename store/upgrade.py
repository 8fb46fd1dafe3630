"""``sct log upgrade``: a copy of a log whose every event is of the current schema version.

A log of schema version 1 (its actions name no episode) folds as a current one does, and a
replay reads its actions as columns all the same; the upgrade is for the tools that read
events one by one (an export, another program): every action of the copy names its episode,
the one the fold counts for it.  The copy is a new log, never the source changed: events go
in through the store's checked append, in the source's order, and the copy is then replayed
and compared with a replay of the source (the same model, count for count).  Snapshots are
not copied (they are a cache), and each event's commit time is that of the copy.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from sct_model.events import ActionEvent, Event
from sct_model.fold import Fold, FoldError
from sensorimotor.store.checked import CheckedLog
from sensorimotor.store.errors import LogError
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay

BATCH = 20_000
"""Events appended to the copy per transaction."""


@dataclass
class UpgradeReport:
    """What an upgrade copied."""

    events: int = 0
    """Events written to the copy."""
    upcast: int = 0
    """Actions that named no episode and now name it."""
    skipped: list[tuple[int, str]] = field(default_factory=list)
    """(seq, reason) of the source's events the fold refuses: left out, as a replay skips
    them."""
    last_seq: int = 0
    """The copy's last seq."""


def upgraded_events(source: SqlLog, report: UpgradeReport) -> Iterator[Event]:
    """The events of ``source`` in seq order at the current schema version: an action that
    names no episode gets the one the fold is in (the stream's episode so far).  An event
    the fold refuses is left out and listed in ``report.skipped``."""
    fold = Fold(belief=None)
    for stored in source.read(0):
        event = stored.event
        if (
            isinstance(event, ActionEvent)
            and event.episode is None
            and fold.knows(event.run, event.agent)
        ):
            episode = fold.position(event.run, event.agent).episode
            if episode > 0:
                event = ActionEvent(
                    run=event.run,
                    agent=event.agent,
                    t=event.t,
                    a=event.a,
                    mode=event.mode,
                    episode=episode,
                )
                report.upcast += 1
        try:
            new = fold.apply(event)
        except FoldError as exc:
            report.skipped.append((stored.seq, str(exc)))
            continue
        if new:
            yield event


def upgrade_log(source: SqlLog, target: SqlLog) -> UpgradeReport:
    """Copy ``source`` into the empty log ``target`` at the current schema version, then
    check that the copy folds to the same model as the source; :class:`LogError` where the
    target holds events already or the two folds differ."""
    if target.last_seq() != 0:
        raise LogError(f"{target.where} holds events already; upgrade writes a new log")
    report = UpgradeReport()
    checked = CheckedLog(target)  # not closed here: the caller's log
    batch: list[Event] = []
    for event in upgraded_events(source, report):
        batch.append(event)
        if len(batch) >= BATCH:
            report.events += checked.append(batch).stored
            batch = []
    if batch:
        report.events += checked.append(batch).stored
    report.last_seq = target.last_seq()
    before = replay(source, use_snapshots=False).fold
    after = replay(target, use_snapshots=False).fold
    difference = fold_difference(before, after)
    if difference is not None:
        raise LogError(
            f"the copy {target.where} does not fold to the model of {source.where}: {difference}"
        )
    return report


def fold_difference(a: Fold, b: Fold) -> str | None:
    """What differs between the models of two folds (None: the same agents, positions,
    rewards and counts, table for table)."""
    if list(a.agents) != list(b.agents):
        return f"agents {sorted(a.agents)} and {sorted(b.agents)}"
    for key, one in a.agents.items():
        other = b.agents[key]
        name = "/".join(key)
        if one.summary() != other.summary():
            return f"agent {name}: the summaries differ"
        if (one.episode, one.t, one.last_action) != (other.episode, other.t, other.last_action):
            return f"agent {name}: the positions differ"
        mine, theirs = one.model.state_dict()["tables"], other.model.state_dict()["tables"]
        if list(mine) != list(theirs):
            return f"agent {name}: the objects differ"
        for label, entry in mine.items():
            for x, y in zip(entry["smc"], theirs[label]["smc"], strict=True):
                if not np.array_equal(x, y):
                    return f"agent {name}: the counts of object {label!r} differ"
    return None

"""Runs that left the agent host's memory: what is left of each is a few bytes.

A run that ended, or that a new run of its agent replaced, leaves the fold (services/agent.py,
``forgets=True``): its events are in the log, and a query that needs its state folds it from
there (services/state.py).  The host keeps only what it needs to take the next message
right: that the run exists (a retried announcement is a duplicate, another one with the same
id is refused), whether it ended (a repeated ``end`` is a duplicate), and a digest of its run
event: a few hundred bytes a run, against ~74 KiB for a run of the largest allowed shape in
the fold (the whole service grows by 1.4 KiB a run, the log's caches of each stream included:
docs/security.md).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from sct_model.events import RunEvent, event_to_dict

UNKNOWN = 0
"""The digest of a run whose run event was not read (a lazy start knows only the stream)."""


def digest(event: RunEvent) -> int:
    """A digest of the run event's settings (within this process: it tells a retried
    announcement from another one with the same id)."""
    return hash(repr(sorted(event_to_dict(event).items()))) or 1


@dataclass(frozen=True, slots=True)
class GoneRun:
    digest: int
    ended: bool


RECENT = 256
"""Summaries of the runs that left memory last, kept to answer at once (an adapter that ends
its run asks whether the service has it ended)."""


class GoneRuns:
    """(run, agent) -> :class:`GoneRun`, by agent, in the order they left; the summaries of
    the latest :data:`RECENT` of them."""

    def __init__(self) -> None:
        self._by_agent: dict[str, dict[str, GoneRun]] = {}
        self.count = 0
        self.recent: OrderedDict[tuple[str, str], dict[str, Any]] = OrderedDict()

    def remember(self, run: str, agent: str, summary: dict[str, Any]) -> None:
        self.recent[(run, agent)] = summary
        self.recent.move_to_end((run, agent))
        while len(self.recent) > RECENT:
            self.recent.popitem(last=False)

    def __len__(self) -> int:
        return self.count

    def add(self, run: str, agent: str, code: int, *, ended: bool) -> None:
        runs = self._by_agent.setdefault(agent, {})
        if run not in runs:
            self.count += 1
        runs[run] = GoneRun(code, ended)

    def get(self, run: str, agent: str) -> GoneRun | None:
        runs = self._by_agent.get(agent)
        return None if runs is None else runs.get(run)

    def runs_of(self, agent: str) -> list[tuple[str, GoneRun]]:
        """The gone runs of ``agent``, the latest first."""
        return list(reversed(self._by_agent.get(agent, {}).items()))

    def agents(self) -> Iterator[str]:
        yield from self._by_agent

    def drop(self, run: str, agent: str) -> None:
        self.recent.pop((run, agent), None)
        runs = self._by_agent.get(agent)
        if runs is not None and runs.pop(run, None) is not None:
            self.count -= 1
            if not runs:
                del self._by_agent[agent]

    def forget_agent(self, agent: str) -> None:
        """(A shard lets go of ``agent``.)  What is known of its runs is the log's again."""
        for run in self._by_agent.get(agent, {}):
            self.recent.pop((run, agent), None)
        self.count -= len(self._by_agent.pop(agent, {}))

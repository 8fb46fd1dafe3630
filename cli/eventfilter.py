"""Which events a reader wants: by run, agent and kind (``sct tail``, ``sct monitor --log``)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import TYPE_CHECKING

from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.names import EVENT_KINDS as KINDS

if TYPE_CHECKING:
    from sct_model.events import Event
    from sensorimotor.store.log import SqlLog


def parse_kinds(text: str) -> frozenset[str]:
    """``"obs,reward"`` as a set of event kinds; an empty item or an unknown kind is refused."""
    items = [item.strip() for item in text.split(",")]
    bad = [item for item in items if item not in KINDS]
    if bad:
        shown = ", ".join(repr(b) for b in bad)
        raise UsageError(
            f"--kind {text!r}: {shown} not an event kind; allowed: {', '.join(KINDS)} "
            "separated by commas"
        )
    return frozenset(items)


@dataclass(frozen=True)
class EventFilter:
    """Events of one run and/or agent, of some kinds (None: any)."""

    run: str | None = None
    agent: str | None = None
    kinds: frozenset[str] | None = None

    def __call__(self, event: Event) -> bool:
        return (
            (self.run is None or event.run == self.run)
            and (self.agent is None or event.agent == self.agent)
            and (self.kinds is None or event.kind in self.kinds)
        )

    @property
    def everything(self) -> bool:
        return self.run is None and self.agent is None and self.kinds is None


def add_filter_arguments(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    p.add_argument("--run", default=None, help="only the events of this run")
    p.add_argument("--agent", default=None, help="only the events of this agent")
    p.add_argument(
        "--kind",
        default=None,
        metavar="KIND,...",
        help=f"only events of these kinds ({', '.join(KINDS)})",
    )


def filter_from_args(args: argparse.Namespace) -> EventFilter:
    kinds = None if args.kind is None else parse_kinds(args.kind)
    return EventFilter(run=args.run, agent=args.agent, kinds=kinds)


def require_streams(log: SqlLog, run: str | None, agent: str | None) -> None:
    """Refuse a ``--run`` / ``--agent`` that names nothing in ``log`` (:class:`UsageError`
    listing what the log holds): an unknown name is a mistake, not an empty answer."""
    if run is None and agent is None:
        return
    with log.read_tx() as conn:
        names = log.stream_names(conn)
    pairs = set(names.values())
    if any((run is None or r == run) and (agent is None or a == agent) for r, a in pairs):
        return

    def listed(values: set[str]) -> str:
        shown = sorted(values)
        return ", ".join(shown[:10]) + (f" and {len(shown) - 10} more" if len(shown) > 10 else "")

    agents = {a for r, a in pairs if run is None or r == run} or {a for _r, a in pairs}
    runs = {r for r, a in pairs if agent is None or a == agent} or {r for r, _a in pairs}
    if agent is not None and agent not in {a for _r, a in pairs}:
        given = f"--agent {agent!r}: no such agent"
    elif run is not None and run not in {r for r, _a in pairs}:
        given = f"--run {run!r}: no such run"
    else:
        given = f"--run {run!r} has no agent {agent!r}"
    raise UsageError(
        f"{given} in {log.where}; it holds agent(s) {listed(agents) or 'none'} "
        f"in run(s) {listed(runs) or 'none'}"
    )

"""Which events a reader wants: by run, agent and kind (``sct tail``, ``sct monitor --log``)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from sct_model.events import KINDS, Event
from sensorimotor.cli.errors import UsageError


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

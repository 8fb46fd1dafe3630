"""The options every adapter command shares: how long, which seed, which agent and run,
which history lengths and strategy, and the bus (``sct sim``, ``sct ev3 run``)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.names import STRATEGY_NAMES
from sensorimotor.cli.numbers import integer_in, number_in


def parse_int_list(flag: str, text: str, example: str = "1,2,3") -> tuple[int, ...]:
    """A comma-separated list of distinct integers >= 1: every item must be one (``1,,2``,
    ``1,2,`` and ``1,x`` are refused), as given, in order."""
    items = [item.strip() for item in text.split(",")]
    allowed = f"allowed: distinct integers >= 1 separated by commas, e.g. {example}"
    if any(not item.isdigit() for item in items):
        raise UsageError(f"{flag} {text!r}; {allowed}")
    values = tuple(int(item) for item in items)
    if min(values) < 1 or len(set(values)) != len(values):
        raise UsageError(f"{flag} {text!r}; {allowed}")
    return values


def parse_histories(text: str) -> tuple[int, ...]:
    return parse_int_list("--history", text)


minutes = number_in("minutes", 0.0, 7 * 24 * 60, symbol="min", lo_open=True)
"""The ``--give-up-after`` type: more than 0 minutes, up to a week."""
GIVE_UP_AFTER_S = 300.0
"""The link's default (services/link.py; tests/cli/test_startup.py keeps the two equal)."""
steps = integer_in("steps", 0)
seed = integer_in("seed", 0)


def add_run_arguments(p: argparse.ArgumentParser, agent: str, seed_help: str) -> None:
    # the bus (zenoh) only for the commands that run an agent: ``sct replay`` parses its
    # history lengths here too and starts without it
    from sensorimotor.cli.busargs import add_bus_arguments
    from sensorimotor.services.bus import DEFAULT_ENDPOINT

    p.add_argument("--steps", type=steps, default=10_000, help="stop after N steps (10000)")
    p.add_argument("--seed", type=seed, default=0, help=f"{seed_help} (0)")
    p.add_argument("--agent", default=agent, help=f"agent id (default: {agent})")
    p.add_argument("--run", default=None, help="run id (default: a new one)")
    p.add_argument("--history", default="1,2,3", help="history lengths (default 1,2,3)")
    p.add_argument(
        "--strategy",
        choices=STRATEGY_NAMES,
        default="schema",
        metavar="NAME",
        help=f"action selection: {', '.join(STRATEGY_NAMES)} (default: schema, Fig. 2)",
    )
    p.add_argument(
        "--give-up-after",
        type=minutes,
        default=GIVE_UP_AFTER_S / 60,
        metavar="MIN",
        help=(
            "when the service does not answer, keep retrying (with backoff) this many minutes "
            f"before ending the run (default {GIVE_UP_AFTER_S / 60:g})"
        ),
    )
    add_bus_arguments(p)
    p.epilog = f"Without endpoints or a zenoh config it connects to {DEFAULT_ENDPOINT}."


@dataclass(frozen=True)
class RunOptions:
    steps: int
    histories: tuple[int, ...]


def run_options(args: argparse.Namespace) -> RunOptions:
    """The checked values of :func:`add_run_arguments`' options."""
    if args.steps < 0:
        raise UsageError(f"--steps {args.steps}; allowed: an integer >= 0")
    if args.seed < 0:
        raise UsageError(f"--seed {args.seed}; allowed: an integer >= 0")
    return RunOptions(args.steps, parse_histories(args.history))

"""``sct demo``'s flags, apart from the demo (:mod:`sensorimotor.cli.demo` imports zenoh, the
service, the world and the monitor; ``sct demo --help`` and shell completion do not)."""

from __future__ import annotations

import argparse

from sensorimotor.cli.numbers import integer_in

DESCRIPTION = """``sct demo``: the main job in one process.

In-process zenoh (one session, no sockets), the SMC service with its SQLite log in the working
folder, and the simulated pusher robot of section III-B as the adapter: the agent explores,
learns from the simulated observer's rewards to push cans right and boxes left, and the demo
ends with a summary (steps, SMCs per history length, rewards, penalties, sorting and
recognition figures) and the path of the log, which ``sct replay`` reads.  On a terminal the
monitor's dashboard shows the run as it learns; otherwise a plain progress line.
"""


def run(args: argparse.Namespace) -> int:
    from sensorimotor.cli import demo

    return demo.run(args)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "demo",
        help="the main job in one process: the pusher learns to sort, then a summary",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--steps", type=integer_in("steps", 1), default=60_000, help="learning steps (60000)"
    )
    p.add_argument(
        "--seed", type=integer_in("seed", 0), default=0, help="world and decision seed (0)"
    )
    p.add_argument(
        "--db",
        default="sct.db",
        help="the log (default: sct.db here; a log there already gets this run added to it)",
    )
    p.set_defaults(func=run)

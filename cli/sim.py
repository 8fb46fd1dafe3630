"""``sct sim arena|pusher``: run a simulated world as an adapter on the bus."""

from __future__ import annotations

import argparse
import signal
import threading
from types import FrameType

from rich.console import Console

from sensorimotor.adapters.bridge import run_world
from sensorimotor.adapters.sim import SIM_WORLDS, make_sim_world
from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.runargs import add_run_arguments, run_options
from sensorimotor.services.bus import DEFAULT_ENDPOINT, open_session, settings_from_args
from sensorimotor.services.link import AgentLink, LinkError


def run(args: argparse.Namespace) -> int:
    histories = run_options(args).histories
    bus = settings_from_args(args).with_defaults(connect=(DEFAULT_ENDPOINT,))
    stop = threading.Event()

    def handler(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    previous = signal.signal(signal.SIGINT, handler)
    console = Console(stderr=True)
    try:
        world = make_sim_world(args.world)
        with (
            open_session(bus) as session,
            AgentLink(session, args.agent, give_up_after=args.give_up_after * 60) as link,
        ):
            try:
                report = run_world(
                    world,
                    link,
                    steps=args.steps,
                    seed=args.seed,
                    run=args.run,
                    histories=histories,
                    config={"strategy": args.strategy},
                    stop=stop,
                )
            except LinkError as exc:
                raise UsageError(str(exc)) from None
            finally:
                world.close()
    finally:
        signal.signal(signal.SIGINT, previous)
    console.print(
        f"{args.world} run {report.run}: {report.steps} steps, {report.rewards} rewards, "
        f"{report.penalties} penalties, modes {report.modes}, retries {report.retries}"
    )
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("sim", help="run a simulated world (arena or pusher) as an adapter")
    p.add_argument("world", choices=sorted(SIM_WORLDS), help="which world")
    add_run_arguments(p, agent="sim", seed_help="world and decision seed")
    p.set_defaults(func=run)

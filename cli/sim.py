"""``sct sim arena|pusher``: run a simulated world as an adapter on the bus."""

from __future__ import annotations

import argparse

from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.interrupt import CtrlC, ran, stopped
from sensorimotor.cli.names import SIM_WORLD_NAMES
from sensorimotor.cli.runargs import add_run_arguments, run_options


def run(args: argparse.Namespace) -> int:
    # the world, the bus and the link only when it runs: ``sct sim pusher --help`` is quick
    from rich.console import Console

    from sensorimotor.adapters.sim import make_sim_world
    from sensorimotor.cli.busargs import settings_from_args
    from sensorimotor.services.bridge import run_world
    from sensorimotor.services.bus import DEFAULT_ENDPOINT, open_session
    from sensorimotor.services.link import AgentLink, LinkError

    histories = run_options(args).histories
    bus = settings_from_args(args).with_defaults(connect=(DEFAULT_ENDPOINT,))
    console = Console(stderr=True)
    command = f"sim {args.world}"
    with CtrlC() as ctrl_c:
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
                    stop=ctrl_c.stop,
                )
            except LinkError as exc:
                if ctrl_c.pressed:  # Ctrl-C while it waited for the service
                    return stopped(command, "no run was started (no service answered)")
                raise UsageError(str(exc)) from None
            finally:
                world.close()
    if ctrl_c.pressed:
        return stopped(command, ran(report))
    console.print(
        f"{args.world} run {report.run}: {report.steps} steps, {report.rewards} rewards, "
        f"{report.penalties} penalties, modes {report.modes}, retries {report.retries}"
    )
    return 0


WORLDS = {
    "arena": (
        "the arena of section III-A: a round robot with a sonar in a walled square, "
        "rewarded for moving without touching a wall"
    ),
    "pusher": (
        "the pusher of section III-B: a robot with two arms that learns to push cans to "
        "the right and boxes to the left, rewarded by a simulated observer"
    ),
}
"""Each simulated world's one-line description (``sct sim WORLD --help``)."""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "sim",
        help="run a simulated world (arena or pusher) as an adapter",
        description=(
            "Run a simulated world as an adapter on the bus: it sends observations to "
            "`sct serve` and acts on the actions the service decides."
        ),
    )
    worlds = p.add_subparsers(dest="world", metavar="WORLD", required=True)
    for name in SIM_WORLD_NAMES:
        text = WORLDS.get(name, f"the simulated world {name}")
        w = worlds.add_parser(name, help=text, description=f"Run {text}, as an adapter on the bus.")
        add_run_arguments(w, agent="sim", seed_help="world and decision seed")
        w.set_defaults(func=run)

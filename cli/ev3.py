"""``sct ev3 run|check``: the pusher on a LEGO Mindstorms EV3 robot, as an adapter on the bus.

``sct ev3 run --robot robot.toml`` speaks the same wire protocol as ``sct sim`` (the bridge of
:mod:`adapters.bridge` over an :class:`~services.link.AgentLink`); ``sct ev3 check`` moves each
motor a little and prints the sensor, to verify the wiring. ``--fake`` starts a fake brick in
this process (the simulated pusher's physics behind the real protocol): a demo without a robot.
Ctrl-C stops the motors at the next sample, ends the step and the run, and closes the brick.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import threading
import time
from pathlib import Path
from types import FrameType

from rich.console import Console

from sensorimotor.adapters.bridge import run_world
from sensorimotor.adapters.ev3.check import check_robot
from sensorimotor.adapters.ev3.config import RobotConfig, load_robot
from sensorimotor.adapters.ev3.fake import FakeBrick
from sensorimotor.adapters.ev3.robot import EV3PusherWorld
from sensorimotor.adapters.ev3.transport import BrickError, MissingExtraError
from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.runargs import add_run_arguments, run_options
from sensorimotor.services.bus import DEFAULT_ENDPOINT, open_session, settings_from_args
from sensorimotor.services.link import AgentLink, LinkError

__all__ = ["check", "register", "run"]


def _robot(args: argparse.Namespace) -> RobotConfig:
    if args.robot is not None:
        return load_robot(args.robot)
    if args.fake:
        return RobotConfig(source="built-in defaults")
    raise UsageError("--robot FILE is required (or --fake, for a demo without a robot)")


def _fake(stack: contextlib.ExitStack, config: RobotConfig, args: argparse.Namespace) -> FakeBrick:
    brick = FakeBrick(config, time_scale=args.fake_time_scale)
    return stack.enter_context(brick)


def run(args: argparse.Namespace) -> int:
    histories = run_options(args).histories
    config = _robot(args)
    bus = settings_from_args(args).with_defaults(connect=(DEFAULT_ENDPOINT,))
    console = Console(stderr=True)
    stop = threading.Event()
    with contextlib.ExitStack() as stack:
        brick = _fake(stack, config, args) if args.fake else None
        if brick is not None:
            config = brick.robot_config("tcp")
        world = EV3PusherWorld(config)
        stack.callback(world.close)  # stops the motors, whatever happens below
        if brick is not None:
            with brick.state() as body:
                body.on_place = world.place
                world.place(body.object_label)
        if args.object is not None:
            world.place(args.object)

        def handler(_signum: int, _frame: FrameType | None) -> None:
            # only flags: the motors are stopped by the sampling loop, never from here
            stop.set()
            world.request_stop()

        previous = signal.signal(signal.SIGINT, handler)
        stack.callback(signal.signal, signal.SIGINT, previous)
        started = time.monotonic()
        try:
            session = stack.enter_context(open_session(bus))
            link = stack.enter_context(
                AgentLink(session, args.agent, give_up_after=args.give_up_after * 60)
            )
            report = run_world(
                world,
                link,
                steps=args.steps,
                seed=args.seed,
                run=args.run,
                histories=histories,
                config={"strategy": args.strategy, "robot": config.source},
                stop=stop,
            )
        except LinkError as exc:
            raise UsageError(str(exc)) from None
        except (BrickError, MissingExtraError) as exc:
            raise UsageError(str(exc)) from None
        elapsed = time.monotonic() - started
    rate = report.steps / elapsed if elapsed > 0 else 0.0
    console.print(
        f"ev3 run {report.run}: {report.steps} steps ({rate:.1f}/s), {report.rewards} rewards, "
        f"{report.penalties} penalties, modes {report.modes}, reconnects {world.reconnects}"
        + (", stopped by Ctrl-C" if stop.is_set() else "")
    )
    return 0


def check(args: argparse.Namespace) -> int:
    config = _robot(args)
    console = Console()
    with contextlib.ExitStack() as stack:
        if args.fake:
            config = _fake(stack, config, args).robot_config("tcp")
        try:
            report = check_robot(config, say=console.print)
        except MissingExtraError as exc:
            raise UsageError(str(exc)) from None
    if report.ok:
        console.print("all as the robot file says")
        return 0
    console.print(f"{len(report.problems)} problem(s): {'; '.join(report.problems)}")
    return 1


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", type=Path, metavar="FILE", help="the robot file (TOML)")
    p.add_argument(
        "--fake",
        action="store_true",
        help="start a fake brick in this process (the simulated pusher) instead of a robot",
    )
    p.add_argument(
        "--fake-time-scale",
        type=float,
        default=None,
        metavar="X",
        help="with --fake: brick seconds per second (default: the robot file's [fake])",
    )


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("ev3", help="the pusher on a LEGO Mindstorms EV3 robot (run, check)")
    ev3 = p.add_subparsers(dest="ev3_command", metavar="COMMAND", required=True)

    r = ev3.add_parser("run", help="run the robot as an adapter on the bus")
    _common(r)
    add_run_arguments(r, agent="ev3", seed_help="decision seed")
    r.add_argument(
        "--object", default=None, help="the object in front of the robot (for the reward rules)"
    )
    r.set_defaults(func=run)

    c = ev3.add_parser("check", help="move each motor a little and read the sensor")
    _common(c)
    c.set_defaults(func=check)

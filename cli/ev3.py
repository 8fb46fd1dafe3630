"""``sct ev3 init|check|run|replay``: the pusher on a LEGO Mindstorms EV3 robot.

``sct ev3 init`` writes a commented robot file for a transport; ``sct ev3 check`` walks through a
first contact (ports, battery, sonar, each motor, each arm's blocked stop) and says what to fix;
``sct ev3 run --robot robot.toml`` speaks the same wire protocol as ``sct sim`` (the bus brain of
:mod:`sensorimotor.services.bridge` over an :class:`~sensorimotor.services.link.AgentLink`), and
``--trace FILE`` records every frame and reply; ``sct ev3 replay FILE`` replays such a trace without
a brick. ``--fake`` starts a fake brick in this process (the simulated pusher's physics behind the
real protocol): a demo without a robot. Ctrl-C stops the motors at the next sample, ends the step
and the run, and closes the brick.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from pathlib import Path
from typing import TYPE_CHECKING

from sensorimotor.adapters.ev3.config import (
    TRANSPORTS,
    RobotConfig,
    RobotConfigError,
    load_robot,
    robot_file_text,
)
from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.interrupt import CtrlC, ran, stopped
from sensorimotor.cli.numbers import number_in
from sensorimotor.cli.runargs import add_run_arguments, run_options

if TYPE_CHECKING:
    from collections.abc import Callable

    from sensorimotor.adapters.ev3.fake import FakeBrick

__all__ = ["check", "init", "register", "replay_trace", "run"]


def _robot(args: argparse.Namespace) -> RobotConfig:
    if args.robot is not None:
        if args.robot.is_dir():
            raise UsageError(
                f"--robot {args.robot} is a folder; allowed: a robot file (TOML), as "
                "`sct ev3 init --out FILE` writes one"
            )
        return load_robot(args.robot)
    if args.fake:
        return RobotConfig(source="built-in defaults")
    raise UsageError("--robot FILE is required (or --fake, for a demo without a robot)")


def _fake(
    stack: contextlib.ExitStack, config: RobotConfig, args: argparse.Namespace, place: bool = True
) -> FakeBrick:
    # the fake brick is the simulator's physics: imported only when asked for
    from sensorimotor.adapters.ev3.fake import FakeBrick

    brick = FakeBrick(config, time_scale=args.fake_time_scale, place=place)
    return stack.enter_context(brick)


def run(args: argparse.Namespace) -> int:
    # the robot, the bus and rich only when it runs: ``sct ev3 run --help`` is quick
    from rich.console import Console

    from sensorimotor.adapters.ev3.robot import EV3PusherWorld
    from sensorimotor.adapters.ev3.trace import TraceError, TraceRecorder
    from sensorimotor.adapters.ev3.transport import BrickError, MissingExtraError
    from sensorimotor.cli.busargs import settings_from_args
    from sensorimotor.services.bridge import run_world
    from sensorimotor.services.bus import DEFAULT_ENDPOINT, open_session
    from sensorimotor.services.link import AgentLink, LinkError

    histories = run_options(args).histories
    config = _robot(args)
    bus = settings_from_args(args).with_defaults(connect=(DEFAULT_ENDPOINT,))
    console = Console(stderr=True, soft_wrap=True)
    with contextlib.ExitStack() as stack:
        brick = _fake(stack, config, args) if args.fake else None
        if brick is not None:
            config = brick.robot_config("tcp")
        recorder = None
        if args.trace is not None:
            try:
                recorder = stack.enter_context(
                    TraceRecorder(args.trace, config, note=f"sct ev3 run, {config.source}")
                )
            except TraceError as exc:
                raise UsageError(str(exc)) from None
        world = EV3PusherWorld(config, trace=recorder)
        stack.callback(world.close)  # stops the motors, whatever happens below
        if brick is not None:
            with brick.state() as body:
                body.on_place = world.place
                world.place(body.object_label)
        if args.object is not None:
            world.place(args.object)

        # only flags: the motors are stopped by the sampling loop, never from the handler
        ctrl_c = stack.enter_context(CtrlC(also=world.request_stop))
        stop = ctrl_c.stop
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
            if stop.is_set():  # Ctrl-C while it waited for the service
                return stopped("ev3 run", "no run was started (no service answered)")
            raise UsageError(str(exc)) from None
        except (BrickError, MissingExtraError) as exc:
            raise UsageError(str(exc)) from None
        elapsed = time.monotonic() - started
    rate = report.steps / elapsed if elapsed > 0 else 0.0
    if stop.is_set():
        trace = f"; trace {args.trace} ({recorder.frames} frames)" if recorder is not None else ""
        return stopped(
            "ev3 run", f"the motors are stopped; {ran(report)}, {rate:.1f} steps/s{trace}"
        )
    console.print(
        f"ev3 run {report.run}: {report.steps} steps ({rate:.1f}/s), {report.rewards} rewards, "
        f"{report.penalties} penalties, modes {report.modes}, reconnects {world.reconnects}"
        + (f", trace {args.trace} ({recorder.frames} frames)" if recorder is not None else ""),
        markup=False,
    )
    return 0


def check(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.markup import escape

    from sensorimotor.adapters.ev3.check import check_robot
    from sensorimotor.adapters.ev3.transport import MissingExtraError

    config = _robot(args)
    console = Console(highlight=False, soft_wrap=True)
    put_under: Callable[[str], None] | None = None
    with contextlib.ExitStack() as stack:
        if args.fake:
            brick = _fake(stack, config, args, place=False)
            with brick.state() as body:  # a can straight ahead, clear of both arms
                body.place_object("can", dx=0.0)
            offset = body.geometry.arm_offset_cm

            def box_under(side: str) -> None:
                with brick.state() as body:
                    body.place_object("box", dx=-offset if side == "left" else offset)

            put_under = box_under
            config = brick.robot_config("tcp")
        try:
            report = check_robot(
                config,
                blocked=args.blocked,
                put_under=put_under,
                say=lambda line: console.print(escape(line)),
            )
        except MissingExtraError as exc:
            raise UsageError(str(exc)) from None
    if report.ok:
        console.print("all as the robot file says")
        return 0
    n = len(report.problems)
    console.print(f"{n} problem{'s' if n > 1 else ''}: see the lines marked ✗ above")
    return 1


def init(args: argparse.Namespace) -> int:
    from rich.console import Console

    path: Path = args.out
    if path.exists() and not args.force:
        raise UsageError(f"{path} exists; give another --out FILE, or --force to overwrite it")
    text = robot_file_text(args.transport, host=args.host, address=args.address)
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"cannot write {path}: {exc}") from None
    console = Console(highlight=False, soft_wrap=True)
    console.print(f"wrote {path} (transport {args.transport})", markup=False)
    try:
        load_robot(path)
    except RobotConfigError as exc:
        console.print(f"edit it before use: {exc}", markup=False)
    console.print(f"next: sct ev3 check --robot {path}", markup=False)
    return 0


def replay_trace(args: argparse.Namespace) -> int:
    from rich.console import Console

    from sensorimotor.adapters.ev3.trace import Trace, TraceError, replay, shipped_trace

    if args.trace is not None and args.trace.is_dir():
        raise UsageError(
            f"FILE {args.trace} is a folder; allowed: a brick trace (JSON lines), as "
            "`sct ev3 run --trace FILE` records one"
        )
    try:
        trace = Trace.load(args.trace) if args.trace is not None else shipped_trace()
        report = replay(trace)
    except (TraceError, RobotConfigError) as exc:
        raise UsageError(str(exc)) from None
    console = Console(highlight=False, soft_wrap=True)
    console.print(
        f"{trace.source}: {report.steps} steps, {report.frames} of {report.total_frames} "
        "frames replayed",
        markup=False,
    )
    if report.ok:
        console.print("the adapter sends the same frames and sees the same as recorded")
        return 0
    console.print(f"differs: {report.difference}", markup=False)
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
        type=number_in("brick seconds per second", 0.0, 1000.0, lo_open=True),
        default=None,
        metavar="X",
        help="with --fake: brick seconds per second (default: the robot file's [fake])",
    )


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "ev3",
        help="the pusher on a LEGO Mindstorms EV3 robot (init, check, run, replay)",
        description="The pusher on a LEGO Mindstorms EV3 robot: write a robot file, check "
        "the robot, run it as an adapter on the bus, replay a recorded brick trace.",
    )
    ev3 = p.add_subparsers(dest="ev3_command", metavar="COMMAND", required=True)

    i = ev3.add_parser(
        "init",
        help="write a commented robot file for a transport",
        description="Write a commented robot file (every key, with its default) for the "
        "chosen transport; then check it with `sct ev3 check --robot FILE`.",
    )
    i.add_argument("--transport", choices=TRANSPORTS, default="usb", help="(default: usb)")
    i.add_argument("--host", default=None, help="the brick's serial number (its Bluetooth MAC)")
    i.add_argument("--address", default=None, help="tcp only: HOST:PORT of the brick")
    i.add_argument(
        "--out", type=Path, default=Path("robot.toml"), help="where (default: robot.toml)"
    )
    i.add_argument("--force", action="store_true", help="overwrite an existing file")
    i.set_defaults(func=init)

    c = ev3.add_parser(
        "check",
        help="a first contact: ports, battery, sonar, motors, arms; says what to fix",
        description="Walk through a first contact with the robot: the ports found, the "
        "battery, the sonar, each motor turned a little and read back, each arm lowered and "
        "raised (its blocked stop); every problem comes with what to fix.",
    )
    _common(c)
    c.add_argument(
        "--blocked",
        choices=("left", "right"),
        default=None,
        help="the arm with something under it: expect its blocked stop (with --fake, the "
        "fake puts a box there)",
    )
    c.set_defaults(func=check)

    r = ev3.add_parser(
        "run",
        help="run the robot as an adapter on the bus",
        description="Run the robot as an adapter on the bus, like `sct sim`.",
    )
    _common(r)
    add_run_arguments(r, agent="ev3", seed_help="decision seed")
    r.add_argument(
        "--object", default=None, help="the object in front of the robot (for the reward rules)"
    )
    r.add_argument(
        "--trace",
        type=Path,
        default=None,
        metavar="FILE",
        help="record every frame sent to the brick and every reply (JSON lines)",
    )
    r.set_defaults(func=run)

    t = ev3.add_parser(
        "replay",
        help="replay a brick trace (from `run --trace`) without a brick",
        description="Replay a brick trace without a brick: the adapter must send the same "
        "frames and make the same observations, feedback and blocked stops as recorded.",
    )
    t.add_argument(
        "trace",
        type=Path,
        nargs="?",
        default=None,
        metavar="FILE",
        help="the trace (JSON lines; default: the synthetic trace shipped with sct)",
    )
    t.set_defaults(func=replay_trace)

"""``sct render pusher|arena``: film a simulated world as it runs, to an animated GIF.

In process (the default) the SMC model learns in the world as in ``sct experiment`` and
:func:`sensorimotor.experiments.training.train_pusher` (the same seeding: the same seed gives the
same run); with ``--live`` the world is an adapter on the bus, driven by the actions of a running
``sct serve``, like ``sct sim``. Either way the steps in the ``--window`` ranges (every
``--every``-th of them) are drawn (:mod:`sensorimotor.adapters.sim.draw`) and written as one GIF.
"""

from __future__ import annotations

import argparse
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.interrupt import CtrlC, stopped
from sensorimotor.cli.names import SIM_WORLD_NAMES
from sensorimotor.cli.numbers import integer_in, number_in
from sensorimotor.cli.paths import output_file
from sensorimotor.cli.runargs import add_run_arguments, run_options

if (
    TYPE_CHECKING
):  # the worlds, the drawing, the film and the driver are imported when a film is made
    from sensorimotor.adapters.sim.film import Film
    from sensorimotor.adapters.world import World
    from sensorimotor.services.driver import Hook, RunReport, Step

__all__ = ["Filming", "main", "parse_window", "register"]


def parse_window(text: str) -> tuple[int, int]:
    """``"1-200"`` as (1, 200): the first and last step to film, inclusive."""
    lo_text, sep, hi_text = text.partition("-")
    try:
        lo, hi = int(lo_text), int(hi_text)
    except ValueError:
        lo = hi = -1
    if not sep or lo < 1 or hi < lo:
        raise UsageError(f"--window {text!r}; allowed: FIRST-LAST steps, 1 <= FIRST <= LAST")
    return lo, hi


@dataclass(frozen=True)
class Filming:
    """Which steps to draw: those in ``windows``, every ``every``-th from each start."""

    windows: tuple[tuple[int, int], ...] = ((1, 200),)
    every: int = 1

    def wants(self, t: int) -> bool:
        return any(lo <= t <= hi and (t - lo) % self.every == 0 for lo, hi in self.windows)

    @property
    def last(self) -> int:
        return max(hi for _, hi in self.windows)


def _filming(world: World, film: Film, filming: Filming, *, modes: bool) -> Hook:
    """A hook that draws the world after the steps ``filming`` wants (with the decision's
    mode, if ``modes``: the service's is not shown live)."""
    from sensorimotor.adapters.sim.draw import Caption, draw_world
    from sensorimotor.services.driver import OnStep

    def film_step(step: Step) -> None:
        if filming.wants(step.t):
            label = world.action_labels[step.decision.action]
            mode = step.decision.mode if modes else None
            caption = Caption(step.t, label, mode, step.feedback)
            film.add(draw_world(world, step.info, caption))

    return OnStep(film_step)


def _saved(film: Film, out: str | Path, world: str, report: RunReport) -> dict[str, Any]:
    """Save ``film`` to ``out``; what was filmed and written."""
    path = film.save(out)
    return {
        "world": world,
        "steps": report.steps,
        "frames": len(film),
        "rewards": report.rewards,
        "penalties": report.penalties,
        "out": str(path),
        "bytes": path.stat().st_size,
    }


def main(
    world_name: str,
    out: str | Path,
    *,
    steps: int,
    seed: int = 0,
    histories: Sequence[int] = (1, 2, 3),
    strategy: str | None = None,
    filming: Filming | None = None,
    fps: float = 10.0,
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """Run the model in ``world_name`` for ``steps`` steps from ``seed``, filming
    ``filming``'s steps to the GIF ``out``; what was done."""
    from sct_model.selection import strategy as make_strategy
    from sensorimotor.experiments.common import AGENT, EventLog
    from sensorimotor.services.driver import drive, run_event
    from sensorimotor.services.inprocess import InProcessBrain

    filming = filming or Filming()
    from sensorimotor.adapters.sim import make_sim_world
    from sensorimotor.adapters.sim.film import Film

    film = Film(fps)
    world = make_sim_world(world_name)
    chosen = make_strategy(strategy) if strategy is not None else None
    # the agent of the experiments: decisions from the fold, seeded as the service seeds
    # them; the events stay in memory
    event = run_event(
        world,
        run=f"render-s{seed}",
        agent=AGENT,
        seed=seed,
        histories=histories,
        config={"strategy": "schema" if chosen is None else chosen.name, "phase": "learn"},
    )
    agent = InProcessBrain(EventLog().add, event, strategy=chosen)

    try:
        report = drive(
            world,
            agent,
            min(steps, filming.last),
            [_filming(world, film, filming, modes=True)],
            seed=seed,
            raw=False,
            stop=stop,
        )
    finally:
        world.close()
    return _saved(film, out, world_name, report)


def live(
    args: argparse.Namespace, filming: Filming, stop: threading.Event | None = None
) -> dict[str, Any]:
    """Film the world as an adapter on the bus (``--live``)."""
    from sensorimotor.cli.busargs import settings_from_args
    from sensorimotor.services.bridge import run_world
    from sensorimotor.services.bus import DEFAULT_ENDPOINT, open_session
    from sensorimotor.services.link import AgentLink, LinkError

    options = run_options(args)
    bus = settings_from_args(args).with_defaults(connect=(DEFAULT_ENDPOINT,))
    from sensorimotor.adapters.sim import make_sim_world
    from sensorimotor.adapters.sim.film import Film

    film = Film(args.fps)
    world = make_sim_world(args.world)
    try:
        with open_session(bus) as session, AgentLink(session, args.agent) as link:
            report = run_world(
                world,
                link,
                steps=min(options.steps, filming.last),
                seed=args.seed,
                run=args.run,
                histories=options.histories,
                config={"strategy": args.strategy},
                stop=stop,
                hooks=[_filming(world, film, filming, modes=False)],
            )
    except LinkError as exc:
        raise UsageError(str(exc)) from None
    finally:
        world.close()
    return _saved(film, args.out, args.world, report)


def run(args: argparse.Namespace) -> int:
    options = run_options(args)
    bus_flags = [
        flag
        for flag, value in (
            ("--mode", args.mode),
            ("--listen", args.listen),
            ("--connect", args.connect),
            ("--config", args.zenoh_config),
            ("--settings", args.settings),
        )
        if value
    ]
    if bus_flags and not args.live:
        raise UsageError(f"{', '.join(bus_flags)}: bus flags need --live (in process, no bus)")
    if args.every < 1:
        raise UsageError(f"--every {args.every}; allowed: an integer >= 1")
    if not 0 < args.fps <= 50:
        raise UsageError(f"--fps {args.fps}; allowed: a number in (0, 50]")
    windows = tuple(parse_window(w) for w in (args.window or ["1-200"]))
    filming = Filming(windows, args.every)
    frames = sum(len(range(lo, hi + 1, args.every)) for lo, hi in windows)
    from sensorimotor.adapters.sim.film import MAX_FRAMES

    if frames > MAX_FRAMES:
        raise UsageError(
            f"--window/--every film {frames} frames; allowed: at most {MAX_FRAMES} "
            "(a larger --every or shorter windows)"
        )
    if args.steps < min(lo for lo, _ in windows):
        raise UsageError(f"--steps {args.steps} ends before the first --window starts")
    out = Path(args.out)
    if out.suffix.lower() != ".gif":
        raise UsageError(f"--out {args.out}; allowed: a file name ending in .gif")
    output_file("--out", out)
    with CtrlC() as ctrl_c:
        spans = ", ".join(f"{lo}-{hi}" for lo, hi in windows)
        print(
            f"render {args.world}: {frames} frames of steps {spans} to {out} "
            "(Ctrl-C stops, keeping the frames so far)",
            file=sys.stderr,
            flush=True,
        )
        try:
            if args.live:
                result = live(args, filming, ctrl_c.stop)
            else:
                result = main(
                    args.world,
                    out,
                    steps=options.steps,
                    seed=args.seed,
                    histories=options.histories,
                    strategy=args.strategy,
                    filming=filming,
                    fps=args.fps,
                    stop=ctrl_c.stop,
                )
        except ValueError as exc:
            if ctrl_c.pressed:  # before the first filmed step
                return stopped("render", f"no frame was filmed yet; {out} was not written")
            raise UsageError(str(exc)) from None
    if ctrl_c.pressed:
        return stopped(
            "render",
            f"{result['steps']:,} steps run; the {result['frames']} frames filmed so far are in "
            f"{result['out']} ({result['bytes'] / 1024:,.0f} KiB)",
        )
    print(
        f"{result['world']}: {result['steps']:,} steps, {result['rewards']:,} rewards, "
        f"{result['penalties']:,} penalties; {result['frames']} frames in {result['out']} "
        f"({result['bytes'] / 1024:,.0f} KiB)",
        file=sys.stderr,
    )
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "render",
        help="film a simulated world (pusher or arena) as it runs, to an animated GIF",
        description=(
            "Run a simulated world with the SMC model learning in it (or, with --live, as an "
            "adapter driven by a running sct serve) and draw the steps of the --window ranges "
            "into an animated GIF: the robot, its arms, the object, the sonar beam, rewards "
            "(green) and penalties (red)."
        ),
    )
    p.add_argument("world", choices=SIM_WORLD_NAMES, help="which world")
    add_run_arguments(p, agent="render", seed_help="world and decision seed")
    p.add_argument("--out", default="world.gif", help="the GIF to write (world.gif)")
    p.add_argument(
        "--window",
        action="append",
        metavar="FIRST-LAST",
        help="steps to film, inclusive; repeat for several (default 1-200)",
    )
    p.add_argument(
        "--every",
        type=integer_in("steps", 1),
        default=1,
        help="film every N-th step of a window (1)",
    )
    p.add_argument(
        "--fps",
        type=number_in("frames per second", 0.0, 50.0, lo_open=True),
        default=10.0,
        help="frames per second of the GIF (10)",
    )
    p.add_argument(
        "--live",
        action="store_true",
        help="be an adapter on the bus: a running sct serve decides (bus flags as sct sim)",
    )
    p.set_defaults(func=run)

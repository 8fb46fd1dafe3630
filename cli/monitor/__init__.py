"""``sct monitor``: a live terminal dashboard of the agents over zenoh, or a recorded log replayed.

Modules: :mod:`sensorimotor.cli.monitor.state` (the pure :class:`MonitorState`),
:mod:`sensorimotor.cli.monitor.render` (rich renderables from it, laid out for the terminal's size),
:mod:`sensorimotor.cli.monitor.lines` (lines built to a width, parts folded into a height),
:mod:`sensorimotor.cli.monitor.live` (the zenoh side), :mod:`sensorimotor.cli.monitor.replay`
(``--log DB``), :mod:`sensorimotor.cli.monitor.labels` (the paper's words for actions and sensor
values), :mod:`sensorimotor.cli.monitor.keys` (single keys from a terminal). docs/monitor.md
describes the panels.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

from sensorimotor.cli.busargs import add_bus_arguments, settings_from_args
from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.eventfilter import filter_from_args
from sensorimotor.cli.names import EVENT_KINDS as KINDS
from sensorimotor.cli.numbers import add_duration_argument, number_in
from sensorimotor.cli.paths import output_file
from sensorimotor.services.bus import DEFAULT_ENDPOINT, BusSettings, load_toml


def monitor_settings(args: argparse.Namespace) -> BusSettings:
    """The bus flags, with two defaults of the monitor's own: it connects to
    DEFAULT_ENDPOINT, and as a zenoh *client* unless a mode is given.  A peer connected to
    ``sct serve`` (itself a peer) receives only what the service publishes, not what the
    adapters send it; a client gets everything routed to it by the peer it connects to."""
    bus = settings_from_args(args)
    table = load_toml(args.settings).get("bus", {})
    if args.mode is None and bus.zenoh_config is None and "mode" not in table:
        bus = replace(bus, mode="client")
    return bus.with_defaults(connect=(DEFAULT_ENDPOINT,))


def run(args: argparse.Namespace) -> int:
    if args.foxglove is not None:
        return _foxglove(args)
    if args.refresh <= 0 or args.refresh > 30:
        raise UsageError(f"--refresh {args.refresh}; allowed: 0 < Hz <= 30")
    if args.log is None:
        for flag, value in (
            ("--once", args.once),
            ("--svg", args.svg),
            ("--rate", args.rate),
            ("--start-offset", args.start_offset),
            ("--loop", args.loop),
            ("--run", args.run),
            ("--kind", args.kind),
        ):
            if value:
                raise UsageError(f"{flag} plays a recorded log: give it with --log DB")
        if args.duration is not None and args.duration <= 0:
            raise UsageError(f"--duration {args.duration}; allowed: seconds > 0")
        from sensorimotor.cli.monitor import live

        return live.main(
            monitor_settings(args),
            agent=args.agent,
            refresh=args.refresh,
            duration=args.duration,
            screen=False if args.inline else None,
        )
    from sensorimotor.cli.monitor import replay

    if args.svg is not None:
        output_file("--svg", args.svg)
    if args.once or args.svg:
        for flag, value in (
            ("--rate", args.rate),
            ("--start-offset", args.start_offset),
            ("--loop", args.loop),
        ):
            if value:
                raise UsageError(f"{flag} paces a playback; --once and --svg show the final screen")
    if args.rate is not None and args.rate <= 0:
        raise UsageError(f"--rate {args.rate}; allowed: a multiple of the recorded time > 0")
    if args.start_offset is not None and args.start_offset < 0:
        raise UsageError(f"--start-offset {args.start_offset}; allowed: seconds >= 0")
    return replay.main(
        args.log,
        rate=1.0 if args.rate is None else args.rate,
        once=args.once,
        wanted=filter_from_args(args),
        start_offset=args.start_offset or 0.0,
        loop=args.loop,
        svg=args.svg,
        refresh=args.refresh,
    )


def _foxglove(args: argparse.Namespace) -> int:
    """``--foxglove [PORT]``: serve the live bus to Foxglove instead of drawing it."""
    if args.log is not None:
        raise UsageError(
            "--foxglove serves the live bus; a recorded log opens in Foxglove as "
            "an export: sct log export --db DB --out FILE.mcap"
        )
    if not 0 <= args.foxglove <= 65535:
        raise UsageError(f"--foxglove {args.foxglove}; allowed: a TCP port 0..65535 (0: any)")
    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration {args.duration}; allowed: seconds > 0")
    from sensorimotor.cli.monitor import foxglove

    return foxglove.main(monitor_settings(args), args.foxglove, duration=args.duration)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "monitor",
        help="live terminal dashboard of the agents (read-only), or replay a recorded log",
        description=(
            "A live dashboard over zenoh, read-only: per agent the run, phase and strategy, "
            "steps and steps/s, the last actions and observations in the paper's words, "
            "rewards and penalties, the longest streaks of consecutive rewarded steps, SMCs "
            "per history length and the belief per object (Fig. 5); the service's health "
            "(liveliness, log size, rejected messages) and the adapters'. With --log it plays "
            "a recorded log into the same screen, like ros2 bag play: at a multiple of the "
            "recorded pace, from an offset, seeking forward and back, looping, filtered by "
            "run, agent and kind. The screen fits the terminal, from 80x24 up. Keys: q quits "
            "(on a terminal); playing a log: space pause, arrows seek and change the rate, "
            "n one event, s one step, l loop."
        ),
    )
    p.add_argument("--agent", default=None, help="show only this agent")
    p.add_argument(
        "--refresh",
        type=number_in("redraws per second", 0.0, 30.0, symbol="Hz", lo_open=True),
        default=4.0,
        metavar="HZ",
        help="redraws per second (4)",
    )
    add_duration_argument(p)
    p.add_argument(
        "--inline", action="store_true", help="draw in place, not on the alternate screen"
    )
    p.add_argument(
        "--foxglove",
        type=int,
        nargs="?",
        const=8765,
        default=None,
        metavar="PORT",
        help="serve the live bus to Foxglove on ws://127.0.0.1:PORT (8765) instead of drawing it",
    )
    replay = p.add_argument_group("replay a recorded log")
    replay.add_argument(
        "--log",
        metavar="PATH|URL",
        default=None,
        help="play this log (a SQLite file path or a SQLAlchemy URL) instead of the bus",
    )
    replay.add_argument(
        "--rate",
        type=number_in("times the recorded pace", 0.0, 1e6, lo_open=True),
        default=None,
        metavar="X",
        help=(
            "play X times as fast as recorded (default 1; 0.5 half as fast); frames are skipped "
            "to keep the pace, and the status line says the rate reached where it falls short"
        ),
    )
    replay.add_argument(
        "--start-offset",
        type=number_in("seconds", 0.0, symbol="s"),
        default=None,
        metavar="S",
        help="start S recorded seconds after the log's first event",
    )
    replay.add_argument(
        "--loop",
        action="store_true",
        help="start again at the end of the log (without it the playback ends there, printing "
        "the final screen)",
    )
    replay.add_argument("--run", default=None, help="play only this run")
    replay.add_argument(
        "--kind",
        default=None,
        metavar="KIND,...",
        help=f"show only events of these kinds ({', '.join(KINDS)}); the model folds them all",
    )
    replay.add_argument(
        "--once", action="store_true", help="print the final screen of the log and exit"
    )
    replay.add_argument(
        "--svg", metavar="FILE", default=None, help="also save the final screen as SVG"
    )
    add_bus_arguments(p, mode="client")
    p.epilog = (
        f"Without endpoints or a zenoh config it connects to {DEFAULT_ENDPOINT}, where "
        "`sct serve` listens, as a zenoh client (so the service's peer routes the adapters' "
        "messages to it), waiting until the service is up. Without a terminal, --log prints "
        "the final screen only."
    )
    p.set_defaults(func=run)

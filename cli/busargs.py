"""The bus flags every command that talks zenoh takes: ``--mode``, ``--listen``,
``--connect``, ``--config`` and ``--settings``, layered into
:class:`sensorimotor.services.bus.BusSettings` by :func:`sensorimotor.services.bus.settings_from`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sensorimotor.services.bus import MODES, BusSettings, settings_from


def add_bus_arguments(parser: argparse.ArgumentParser, mode: str = "peer") -> None:
    """The bus flags, with the short forms zenoh's own tools give them (``-m``, ``-l``,
    ``-e``, ``-c``); ``mode``: the program's default mode, as its help says it."""
    group = parser.add_argument_group("bus (zenoh)")
    group.add_argument(
        "-m",
        "--mode",
        choices=MODES,
        help=f"zenoh mode (default: {mode}, or what the zenoh config file says)",
    )
    group.add_argument(
        "-l",
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    group.add_argument(
        "-e",
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    group.add_argument(
        "-c",
        "--config",
        "--zenoh-config",
        dest="zenoh_config",
        type=Path,
        metavar="FILE",
        help="a zenoh JSON5 config file, as zenoh's own tools take it (TLS, auth, routers)",
    )
    group.add_argument(
        "--settings",
        type=Path,
        metavar="FILE",
        help="an sct TOML settings file (its [bus] table: mode, listen, connect, zenoh_config)",
    )


def settings_from_args(args: argparse.Namespace) -> BusSettings:
    """Bus settings from the TOML file's ``[bus]`` table overridden by the flags."""
    return settings_from(
        settings=getattr(args, "settings", None),
        mode=getattr(args, "mode", None),
        listen=getattr(args, "listen", None),
        connect=getattr(args, "connect", None),
        zenoh_config=getattr(args, "zenoh_config", None),
    )

"""Entry point of the ``sct`` command.

Each subcommand lives in its own module of this package with a ``register(subparsers)``
function that adds its parser and sets ``func`` (called with the parsed namespace, returning an
exit code).  User mistakes raise :class:`cli.errors.UsageError` (or ``ValueError`` from the model
and the store) and are printed as one line on stderr with a non-zero exit, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from sensorimotor.cli.dbarg import db_value
from sensorimotor.cli.errors import describe_failure

SUBCOMMANDS: tuple[str, ...] = (
    "sensorimotor.cli.demo",
    "sensorimotor.cli.serve",
    "sensorimotor.cli.sim",
    "sensorimotor.cli.ev3",
    "sensorimotor.cli.monitor",
    "sensorimotor.cli.observe",
    "sensorimotor.cli.experiment",
    "sensorimotor.cli.replay",
    "sensorimotor.cli.log",
)
"""Modules that register a subcommand, in the order ``sct --help`` lists them."""


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("sensorimotor")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "0+unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sct",
        description=(
            "Sensorimotor-contingency agents (Maye & Engel, ICRA 2011): learn SMCs from "
            "actions, recognise objects by the SMCs they exercise, as an event-sourced service."
        ),
    )
    parser.add_argument("--version", action="version", version=f"sct {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 0
    try:
        code = args.func(args)
    except KeyboardInterrupt:
        print(f"sct {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (``sct replay --json | head``)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except Exception as exc:  # never a traceback: one line saying what went wrong
        message, code = describe_failure(exc, db_value(args) if hasattr(args, "db") else None)
        print(f"sct {args.command}: error: {message}", file=sys.stderr)
        return code
    return int(code or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

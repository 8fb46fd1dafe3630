"""How a command's module adds its command (:mod:`sensorimotor.cli.main` calls each module's
``register``): one call names it, gives its line in ``sct --help`` and its ``--help`` text, and
says what runs it."""

from __future__ import annotations

import argparse
from collections.abc import Callable


def add_command(
    sub: argparse._SubParsersAction[argparse.ArgumentParser],
    name: str,
    *,
    summary: str,
    description: str,
    run: Callable[[argparse.Namespace], int],
) -> argparse.ArgumentParser:
    """Add command ``name``: ``summary`` its line in ``sct --help``, ``description`` the text
    of ``sct NAME --help``, ``run`` called with the parsed flags (it returns the exit status).
    Its flags are added to the parser returned."""
    parser = sub.add_parser(name, help=summary, description=description)
    parser.set_defaults(func=run)
    return parser

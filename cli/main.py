"""Entry point of the ``sct`` command.

Each subcommand lives in its own module of this package with a ``register(subparsers)`` function
that adds its parser and sets ``func`` (called with the parsed namespace, returning an exit code).
User mistakes raise :class:`sensorimotor.cli.errors.UsageError` (or ``ValueError`` from the model
and the store) and are printed as one line on stderr with exit status 2, never a traceback; so is
every mistake argparse finds, and a bare ``sct`` (its help goes to stderr).  Options are never
abbreviated (``--step`` is not ``--steps``), and Ctrl-C ends any command quietly with status 130.
With the ``completion`` extra installed (argcomplete), ``sct completion bash`` prints a script that
completes the commands and options in the shell.
"""

# PYTHON_ARGCOMPLETE_OK

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from collections.abc import Iterator, Sequence
from typing import Any, NoReturn

from sensorimotor.cli.dbarg import db_value
from sensorimotor.cli.errors import describe_failure

SUBCOMMANDS: tuple[str, ...] = (
    "sensorimotor.cli.demoflags",
    "sensorimotor.cli.serve",
    "sensorimotor.cli.router",
    "sensorimotor.cli.sim",
    "sensorimotor.cli.ev3",
    "sensorimotor.cli.monitor",
    "sensorimotor.cli.observe",
    "sensorimotor.cli.experiment",
    "sensorimotor.cli.replay",
    "sensorimotor.cli.log",
    "sensorimotor.cli.render",
    "sensorimotor.cli.tail",
    "sensorimotor.cli.completion",
)
"""Modules that register a subcommand, in the order ``sct --help`` lists them (``sct demo``'s
flags live apart from the demo, in ``demoflags``)."""
COMMAND_MODULES: dict[str, str] = {
    module.rsplit(".", 1)[1].removesuffix("flags"): module for module in SUBCOMMANDS
}
"""Each command's module."""

INTERRUPTED = 130
"""Exit status after Ctrl-C (128 + SIGINT), as shells report it."""


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("sensorimotor")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "0+unknown"


class _Version(argparse.Action):
    """``--version``: the installed version, read only when asked for (reading package
    metadata at every start would cost a tenth of a second)."""

    def __call__(self, parser: argparse.ArgumentParser, *_args: Any, **_kwargs: Any) -> None:
        print(f"sct {version()}")
        parser.exit()


class SctParser(argparse.ArgumentParser):
    """An argument parser that never takes an abbreviation for an option and prints its help
    as plain text (the reST markup of the docstrings it shows taken out).  Subparsers made
    from it are of this class too."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs["allow_abbrev"] = False
        kwargs["formatter_class"] = ParagraphFormatter
        super().__init__(*args, **kwargs)

    def format_help(self) -> str:
        return plain(super().format_help())

    def format_usage(self) -> str:
        return plain(super().format_usage())

    def error(self, message: str) -> NoReturn:
        """A usage error: one line naming the command, what was wrong and where help is."""
        self.exit(2, f"{self.prog}: error: {plain(message)} (see {self.prog} --help)\n")


class ParagraphFormatter(argparse.HelpFormatter):
    """Descriptions and epilogs filled to the terminal's width paragraph by paragraph (a
    blank line between them), their reST markup taken out first; an indented line is kept
    as it is (a table, an example)."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        paragraphs = []
        for block in re.split(r"\n\s*\n", plain(text).strip("\n")):
            lines = block.splitlines()
            if any(line.startswith((" ", "\t")) for line in lines):
                paragraphs.append("\n".join(indent + line for line in lines))
            else:
                paragraphs.append(super()._fill_text(block, width, indent))
        return "\n\n".join(paragraphs)


def plain(text: str) -> str:
    """Help text without reST markup: ``x``, `x` and :role:`x` become x."""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"\1", text)
    text = text.replace("``", "")
    return re.sub(r"`([^`\n]+)`", r"\1", text)


def subparsers(parser: argparse.ArgumentParser) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    """Every (name, parser) below ``parser``, depth first, with its full command name."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield f"{parser.prog} {name}", child
                yield from subparsers(child)


def _describe(parser: argparse.ArgumentParser) -> None:
    """Give every subcommand whose module set none its one-line help as description."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for name, child in action.choices.items():
                if not child.description and helps.get(name):
                    text = str(helps[name])
                    child.description = text[0].upper() + text[1:] + "."
                child.set_defaults(_sct_parser=child)  # the deepest one wins: whose error it is
                _describe(child)


def build_parser(
    command: str | None = None, names_only: bool = False, top_only: bool = False
) -> argparse.ArgumentParser:
    """The ``sct`` parser with every subcommand, or with ``command``'s alone where a module
    of that name registers it (a run of one command does not import the others: ``sct
    replay`` starts without zenoh, pymunk or the monitor).  ``names_only``: the commands'
    names and nothing below them (what completing a command's name needs); ``top_only``:
    every command, but those with a ``register_top`` without what lies below them (``sct
    --help`` lists the commands and needs no more)."""
    parser = SctParser(
        prog="sct",
        description=(
            "Sensorimotor-contingency agents (Maye & Engel, ICRA 2011): learn SMCs from "
            "actions, recognise objects by the SMCs they exercise, as an event-sourced service."
        ),
        epilog="sct COMMAND --help describes a command. Exit status: 0 done, 1 failed, "
        "2 usage error, 130 interrupted (Ctrl-C).",
    )
    parser.add_argument(
        "--version", action=_Version, nargs=0, help="show the version of sct and exit"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    module = COMMAND_MODULES.get(command or "")
    if names_only and module is None:
        for name in COMMAND_MODULES:
            sub.add_parser(name)
        return parser
    if module is not None:
        importlib.import_module(module).register(sub)
        if command not in sub.choices:  # pragma: no cover - every module names its command
            return build_parser()
    else:
        for name in SUBCOMMANDS:
            registers = importlib.import_module(name)
            register = getattr(registers, "register_top", None) if top_only else None
            (register or registers.register)(sub)
    _describe(parser)
    return parser


def _command(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` names first, if it comes before any option; None otherwise.
    During shell completion (argcomplete sets _ARGCOMPLETE and COMP_LINE), the command the
    line names, once its word is complete: completing its options needs its parser alone."""
    if "_ARGCOMPLETE" in os.environ:
        line = os.environ.get("COMP_LINE", "")[: int(os.environ.get("COMP_POINT", "0") or 0)]
        words = line.split()
        if len(words) >= 2 and (len(words) > 2 or line.endswith(" ")):
            return words[1] if words[1] in COMMAND_MODULES else None
        return None
    if not argv or argv[0].startswith("-"):
        return None
    return argv[0]


def _complete(parser: argparse.ArgumentParser) -> None:
    """Answer the shell's completion request, if this run is one (argcomplete sets
    _ARGCOMPLETE); argcomplete is imported only then."""
    if "_ARGCOMPLETE" not in os.environ:
        return
    try:
        import argcomplete
    except ImportError:  # pragma: no cover - the completion extra is not installed
        return
    argcomplete.autocomplete(parser)


def main(argv: Sequence[str] | None = None) -> int:
    command = _command(sys.argv[1:] if argv is None else argv)
    if "_ARGCOMPLETE" in os.environ:
        _complete(build_parser(command, names_only=True))
    # with no command named (``sct``, ``sct --help``, ``sct --version``, a misspelt command)
    # only the commands' own lines are shown: what lies below them is not built
    parser = build_parser(command, top_only=command not in COMMAND_MODULES)
    args, extra = parser.parse_known_args(argv)  # a usage error exits 2 here
    if extra:  # told by the command they were given to, not by bare sct
        getattr(args, "_sct_parser", parser).error(f"unrecognized arguments: {' '.join(extra)}")
    if getattr(args, "func", None) is None:
        parser.print_help(sys.stderr)
        print("sct: error: give a COMMAND", file=sys.stderr)
        return 2
    try:
        code = args.func(args)
    except KeyboardInterrupt:  # Ctrl-C: quiet, no traceback
        return INTERRUPTED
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

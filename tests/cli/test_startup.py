"""A run of one subcommand imports that subcommand alone (``sct replay`` starts fast)."""

from __future__ import annotations

import json
import subprocess
import sys

from sensorimotor.cli.main import SUBCOMMANDS, build_parser, subparsers

HEAVY = ("rich", "pymunk", "sensorimotor.services.service", "sensorimotor.cli.monitor")


def test_replay_starts_without_the_other_commands_modules() -> None:
    code = (
        "import json, sys\n"
        "from sensorimotor.cli.main import build_parser\n"
        "build_parser('replay')\n"
        f"print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(done.stdout) == []


def test_every_command_alone_parses_as_in_the_full_parser() -> None:
    full = {name: p.format_help() for name, p in subparsers(build_parser())}
    for module in SUBCOMMANDS:
        command = module.rsplit(".", 1)[1]
        alone = dict(subparsers(build_parser(command)))
        assert alone, command
        for name, parser in alone.items():
            assert parser.format_help() == full[name], name


def test_an_unknown_command_gets_the_full_parser() -> None:
    assert len(dict(subparsers(build_parser("bogus")))) == len(dict(subparsers(build_parser())))

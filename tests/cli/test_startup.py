"""A run of one subcommand imports that subcommand alone (``sct replay`` starts fast)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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


def test_a_json_replay_imports_neither_the_bus_nor_rich(tmp_path: Path) -> None:
    """``sct replay --json`` folds and prints without zenoh (the bus), the services or rich:
    its start is part of the time a replay takes."""
    from sensorimotor.store.log import SqlLog
    from tests.synthetic import walk_events

    db = str(tmp_path / "log.db")
    with SqlLog.open(db) as log:
        log.append(list(walk_events(300, episode=100)))
    code = (
        "import json, sys\n"
        "from sensorimotor.cli.main import main\n"
        f"code = main(['replay', '--db', {db!r}, '--json'])\n"
        "heavy = ('zenoh', 'sensorimotor.services', 'rich', *sys.argv[1:])\n"
        "print(json.dumps([m for m in heavy if m in sys.modules]), file=sys.stderr)\n"
        "sys.exit(code)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, *HEAVY], capture_output=True, text=True, check=True
    )
    assert json.loads(done.stdout)["agents"][0]["steps"] == 300
    assert json.loads(done.stderr.strip().splitlines()[-1]) == []

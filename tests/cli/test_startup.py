"""A run of one subcommand imports that subcommand alone (``sct replay`` starts fast)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sensorimotor.cli.main import COMMAND_MODULES, build_parser, subparsers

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
    for command in COMMAND_MODULES:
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


LIGHT = ("numpy", "sqlalchemy", "pymunk", "PIL", "msgspec", "sensorimotor.services.service")
"""What a command's --help (and shell completion) must not import: each costs tenths of a
second (numpy and SQLAlchemy together were most of the 1.3-2.9 s every --help took)."""


def test_help_and_completion_import_neither_the_model_nor_the_store() -> None:
    commands = [c for c in COMMAND_MODULES if c != "experiment"]  # its settings are the model's
    code = (
        "import json, sys\n"
        "from sensorimotor.cli.main import build_parser, subparsers\n"
        f"for command in {commands!r}:\n"
        "    for _name, p in subparsers(build_parser(command)):\n"
        "        p.format_help()\n"
        "build_parser(None, names_only=True).format_help()\n"
        "build_parser(None, top_only=True).format_help()  # sct --help\n"
        f"print(json.dumps([m for m in {LIGHT!r} if m in sys.modules]))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(done.stdout) == []


def test_the_names_help_offers_are_the_registries() -> None:
    from sct_model.events import KINDS
    from sct_model.selection import STRATEGIES
    from sensorimotor.adapters.sim import SIM_WORLDS
    from sensorimotor.cli import names, runargs, serve
    from sensorimotor.experiments import NAMES, experiment
    from sensorimotor.services import link, ownership, service

    assert names.EVENT_KINDS == KINDS
    assert tuple(names.EXPERIMENTS) == NAMES
    assert all(names.EXPERIMENTS[n] == experiment(n).summary for n in NAMES)
    assert tuple(sorted(STRATEGIES)) == names.STRATEGY_NAMES
    assert tuple(sorted(SIM_WORLDS)) == names.SIM_WORLD_NAMES
    assert serve.SPIN_S == service.SPIN_S
    assert serve.OWNER_TIMEOUT_S == ownership.OWNER_TIMEOUT_S
    assert runargs.GIVE_UP_AFTER_S == link.GIVE_UP_AFTER_S


def test_completion_of_a_command_builds_that_command_alone(tmp_path: Path) -> None:
    """argcomplete's protocol: the words on fd 8, then os._exit; what was imported by then,
    on stderr."""
    import os

    pytest.importorskip("argcomplete")
    line = "sct serve --snap"
    code = (
        "import json, os, sys\n"
        "os.dup2(int(sys.argv[1]), 8)\n"
        "exit_now = os._exit\n"
        "def report(code):\n"
        f"    print(json.dumps([m for m in {LIGHT!r} if m in sys.modules]), file=sys.stderr)\n"
        "    sys.stderr.flush()\n"
        "    exit_now(code)\n"
        "os._exit = report\n"
        "from sensorimotor.cli.main import main\n"
        "main()\n"
    )
    out = tmp_path / "words"
    with out.open("w") as words:
        env = {**os.environ, "_ARGCOMPLETE": "1", "_ARGCOMPLETE_IFS": " "}
        env |= {"COMP_LINE": line, "COMP_POINT": str(len(line))}
        done = subprocess.run(
            [sys.executable, "-c", code, str(words.fileno())],
            env=env,
            stderr=subprocess.PIPE,
            text=True,
            pass_fds=(words.fileno(),),
            timeout=60,
        )
    assert "--snapshot-every" in out.read_text(), done.stderr
    assert json.loads(done.stderr.strip().splitlines()[-1]) == []

"""ev3-dc (GPL, an optional extra) is imported by the transport only; the EV3 world knows
nothing of the bus, and the package imports without ev3-dc."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

from tests.adapters.test_imports import top_level_imports

EV3 = Path(__file__).resolve().parents[2] / "adapters" / "ev3"


def test_only_the_transport_imports_ev3_dc() -> None:
    files = sorted(EV3.glob("*.py"))
    assert len(files) >= 8
    importers = {path.name for path in files if "ev3_dc" in top_level_imports(path)}
    text = {path.name for path in files if "import ev3_dc" in path.read_text()}
    assert importers | text == {"transport.py"}
    for path in files:
        assert not top_level_imports(path) & {"sct_model", "services", "zenoh", "store"}, path


def test_without_ev3_dc_the_transport_says_how_to_install_it() -> None:
    script = (
        "import sys; sys.modules['ev3_dc'] = None\n"
        "import sensorimotor.adapters.ev3.robot, sensorimotor.adapters.ev3.fake\n"
        "from sensorimotor.adapters.ev3.config import RobotConfig\n"
        "from sensorimotor.adapters.ev3.transport import BrickTransport, MissingExtraError\n"
        "try:\n    BrickTransport(RobotConfig())\n"
        "except MissingExtraError as exc:\n    print(exc)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=60
    )
    assert "install the ev3 extra: pip install 'sensorimotor[ev3]'" in done.stdout


SIM = "sensorimotor.adapters.sim"


def imported_modules(path: Path) -> set[str]:
    """Every module a file imports, by its full name."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


ADAPTER_SIDE = ("robot", "transport", "config", "check", "trace")
"""The adapter's modules (the fake brick, physics.py and fake.py, is the simulator's side)."""


def test_the_adapter_does_not_import_the_simulator() -> None:
    """The pusher task (actions, arm states, mask, rules) is shared through
    adapters/pusher_task.py; the robot never pulls in the simulator or pymunk."""
    for name in ADAPTER_SIDE:
        path = EV3 / f"{name}.py"
        assert path.exists(), path
        assert not {m for m in imported_modules(path) if m.startswith(SIM)}, path
    modules = ", ".join(f"sensorimotor.adapters.ev3.{n}" for n in ADAPTER_SIDE)
    script = (
        f"import sys, {modules}\n"
        "import sensorimotor.adapters.pusher_task\n"
        "bad = sorted(m for m in sys.modules if m.startswith('sensorimotor.adapters.sim')"
        " or m.split('.')[0] == 'pymunk')\n"
        "print(bad)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=60
    )
    assert done.stdout.strip() == "[]"


def test_the_task_module_has_no_physics() -> None:
    imported = top_level_imports(EV3.parent / "pusher_task.py")
    assert {m for m in imported if m not in sys.stdlib_module_names} <= {"__future__"}

"""ev3-dc (GPL, an optional extra) is imported by the transport only; the EV3 world knows
nothing of the bus, and the package imports without ev3-dc."""

from __future__ import annotations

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

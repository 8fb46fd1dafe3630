"""The wheel as a user installs it: one namespace of its own, nothing generic at the top level."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
         "--wheel-dir", str(out), str(ROOT)],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    (built,) = out.glob("sensorimotor-*.whl")
    return built


def test_the_wheel_installs_only_its_own_top_level_names(wheel: Path) -> None:
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
    top = {name.split("/")[0] for name in names}
    dist_info = {t for t in top if t.endswith(".dist-info")}
    assert len(dist_info) == 1
    assert top - dist_info == {"sensorimotor", "sct_model"}
    for package in ("store", "services", "adapters", "cli", "experiments"):
        assert f"sensorimotor/{package}/__init__.py" in names, package
    assert "sensorimotor/adapters/ev3/robot.example.toml" in names
    assert "sensorimotor/py.typed" in names and "sct_model/py.typed" in names


def test_the_wheel_declares_the_command_and_its_name(wheel: Path) -> None:
    with zipfile.ZipFile(wheel) as z:
        (info,) = [n for n in z.namelist() if n.endswith(".dist-info/entry_points.txt")]
        entry_points = z.read(info).decode()
        (meta,) = [n for n in z.namelist() if n.endswith(".dist-info/METADATA")]
        metadata = z.read(meta).decode()
    assert "sct = sensorimotor.cli.main:main" in entry_points
    assert "sensorimotor = sensorimotor.cli.main:main" in entry_points
    assert "Name: sensorimotor" in metadata
    assert "Provides-Extra: ev3" in metadata


def test_the_repository_folders_are_the_namespace() -> None:
    """The folders stay at the top level; ``sensorimotor/`` links each one into the namespace."""
    for package in ("store", "services", "adapters", "cli", "experiments"):
        link = ROOT / "sensorimotor" / package
        assert link.is_symlink() and link.resolve() == (ROOT / package).resolve(), package

"""Layering of adapters/: the classifier stays pure, the worlds know nothing of the bus."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ADAPTERS = Path(__file__).resolve().parents[2] / "adapters"


def top_level_imports(path: Path) -> set[str]:
    """The packages a file imports, by their repository folder: ``sensorimotor.store.log`` is
    ``store`` (installed, the folders live under the ``sensorimotor`` namespace)."""
    names: set[str] = set()

    def add(module: str) -> None:
        parts = module.split(".")
        names.add(parts[1] if parts[0] == "sensorimotor" and len(parts) > 1 else parts[0])

    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            add(node.module)
    return names


def test_profile_classifier_uses_only_stdlib_and_numpy() -> None:
    imported = top_level_imports(ADAPTERS / "profile.py")
    assert "numpy" in imported
    assert {m for m in imported if m not in sys.stdlib_module_names} == {"numpy"}


EXPERIMENTS = ADAPTERS.parent / "experiments"

HARNESSES = {
    EXPERIMENTS / "training.py",
    # the experiments (sct experiment) are harnesses too: a world and the model in one loop;
    # they hand their events to a sink the caller gives, so they never import the store.
    # These are the ones that import sct_model; the others reach it only through them.
    *(EXPERIMENTS / name for name in ("common.py", "pusher.py", "fig3.py", "beyond.py")),
}
"""Experiment harnesses: where a world meets the model, in process (never the bus)."""

SERVICES = ADAPTERS.parent / "services"
IN_PROCESS = {"sensorimotor.services.driver", "sensorimotor.services.inprocess"}
"""The modules of services/ an experiment may use: the driver and the agent in this process."""


def imported_modules(path: Path) -> set[str]:
    """The modules a file imports by name (``from a.b import c``: ``a.b``)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def test_worlds_know_nothing_of_the_model_or_the_bus() -> None:
    """The worlds are plain reset/step programs; only the bridge speaks the protocol."""
    files = [*sorted((ADAPTERS / "sim").rglob("*.py")), ADAPTERS / "world.py"]
    files = [path for path in files if path not in HARNESSES]
    assert len(files) >= 8
    for path in files:
        assert not top_level_imports(path) & {"sct_model", "services", "zenoh", "store"}, path


def test_no_adapter_imports_the_bus() -> None:
    """Every world, the robot included, is a plain program: the bus brain lives in services."""
    files = sorted(ADAPTERS.rglob("*.py"))
    assert len(files) >= 20
    for path in files:
        assert not top_level_imports(path) & {"services", "zenoh", "store"}, path


def test_harnesses_use_the_model_and_the_driver_but_not_the_bus() -> None:
    experiments = sorted(EXPERIMENTS.glob("*.py"))
    for path in HARNESSES:
        assert "sct_model" in top_level_imports(path), path
    for path in experiments:
        imported = top_level_imports(path)
        assert not imported & {"zenoh", "store"}, path
        services = {m for m in imported_modules(path) if m.startswith("sensorimotor.services")}
        assert services <= IN_PROCESS, (path, services - IN_PROCESS)
    for name in IN_PROCESS:  # and what they import is no bus either
        path = SERVICES / f"{name.rsplit('.', 1)[1]}.py"
        assert top_level_imports(path) <= {
            "__future__",
            "collections",
            "dataclasses",
            "threading",
            "typing",
            "sct_model",
            "services",
        }, path

"""Each experiment once at its ``--quick`` size (shared by the tests of this folder)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from sensorimotor.cli.experiment import main
from sensorimotor.experiments import experiment

Run = Callable[..., dict[str, Any]]


@pytest.fixture(scope="session")
def quick(tmp_path_factory: pytest.TempPathFactory) -> Run:
    """``quick(name, **overrides)``: the results of experiment ``name`` at its quick size
    (run once per distinct call), written to a folder of its own."""
    done: dict[tuple[str, tuple[tuple[str, Any], ...]], dict[str, Any]] = {}

    def run(name: str, **overrides: Any) -> dict[str, Any]:
        key = (name, tuple(sorted(overrides.items())))
        if key not in done:
            settings = dataclasses.replace(experiment(name).settings.quick(), **overrides)
            out = Path(tmp_path_factory.mktemp(name))
            done[key] = main(name, out, settings, figures=name == "fig3", progress=False)
        return done[key]

    return run

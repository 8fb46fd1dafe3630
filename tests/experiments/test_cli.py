"""``sct experiment``: options from the settings, the quick preset, replotting."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from sensorimotor.cli import experiment as cli_experiment
from sensorimotor.cli.experiment import parse_values


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sct")
    cli_experiment.register(parser.add_subparsers(dest="command"))
    return parser


def test_values_and_ranges() -> None:
    assert parse_values("0-3,7", int) == (0, 1, 2, 3, 7)
    assert parse_values("0,1.5", float) == (0.0, 1.5)
    with pytest.raises(ValueError):
        parse_values(",", int)


def test_every_setting_is_an_option_and_quick_is_overridden(tmp_path: Path) -> None:
    args = _parser().parse_args(
        ["experiment", "fig6", "--out", str(tmp_path), "--quick", "--steps", "600",
         "--window", "300", "--no-verify", "--no-figures"]
    )  # fmt: skip
    assert args.func(args) == 0
    res = json.loads((tmp_path / "fig6.json").read_text())
    assert res["settings"]["steps"] == 600 and res["settings"]["verify"] is False
    assert res["settings"]["seeds"] == [0]  # from the quick preset
    assert "--steps 600" in res["command"] and "--no-verify" in res["command"]
    assert res["figures"] == []
    replot = _parser().parse_args(["experiment", "fig6", "--out", str(tmp_path), "--replot"])
    assert replot.func(replot) == 0
    assert (tmp_path / "fig6.png").exists()


def test_a_missing_result_cannot_be_replotted(tmp_path: Path) -> None:
    from sensorimotor.cli.errors import UsageError

    args = _parser().parse_args(["experiment", "fig5", "--out", str(tmp_path), "--replot"])
    with pytest.raises(UsageError):
        args.func(args)

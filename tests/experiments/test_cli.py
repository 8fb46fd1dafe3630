"""``sct experiment``: options from the settings, the quick preset, replotting."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from sensorimotor.cli import experiment as cli_experiment
from sensorimotor.cli.errors import UsageError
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
    with pytest.raises(ValueError, match="empty item"):
        parse_values("1,,2", int)


ARGS = ["experiment", "fig6", "--quick", "--steps", "600", "--window", "300", "--no-verify",
        "--no-figures", "--out"]  # fmt: skip


def test_every_setting_is_an_option_and_quick_is_overridden(tmp_path: Path) -> None:
    args = _parser().parse_args([*ARGS, str(tmp_path)])
    assert args.func(args) == 0
    res = json.loads((tmp_path / "fig6.json").read_text())
    assert res["settings"]["steps"] == 600 and res["settings"]["verify"] is False
    assert res["settings"]["seeds"] == [0]  # from the quick preset
    assert "--steps 600" in res["command"] and "--no-verify" in res["command"]
    assert res["figures"] == []
    replot = _parser().parse_args(["experiment", "fig6", "--out", str(tmp_path), "--replot"])
    assert replot.func(replot) == 0
    assert (tmp_path / "fig6.png").exists()
    # running it again over the same folder keeps the old log unless told to replace it
    before = (tmp_path / "fig6.db").stat().st_size
    with pytest.raises(UsageError, match="--overwrite"):
        args.func(args)
    assert (tmp_path / "fig6.db").stat().st_size == before
    again = _parser().parse_args([*ARGS, str(tmp_path), "--overwrite"])
    assert again.func(again) == 0


def test_quick_headline_says_what_was_not_reached(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = _parser().parse_args(
        ["experiment", "fig6", "--out", str(tmp_path), "--quick", "--steps", "300",
         "--window", "100", "--no-verify", "--no-figures"]
    )  # fmt: skip
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "missing)" not in out
    assert "not reached" in out and "300 steps" in out


def test_a_missing_result_cannot_be_replotted(tmp_path: Path) -> None:
    args = _parser().parse_args(["experiment", "fig5", "--out", str(tmp_path), "--replot"])
    with pytest.raises(UsageError):
        args.func(args)

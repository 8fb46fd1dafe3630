"""The reading-only readers beside the SMC belief: at chance in the contingency-only variant of
the twins, clearly above it in the twins (the ball pair), while the belief names the object."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest

from sensorimotor.cli.experiment import main as run_experiment
from sensorimotor.experiments.twins import TwinsSettings
from tests.experiments.conftest import Run
from tests.services.test_verify_logs import verified

SIZE: dict[str, Any] = {"seeds": (0, 1), "learn_steps": 3_000, "presentations": 30}
READERS = ("ngram1", "ngram2", "ngram3", "hmm")
MEASURES = (("all", 0.25), ("pair", 0.5))
ALPHA = 0.01 / (len(READERS) * len(MEASURES))
"""One-sided level per reader and measure: 1 % for the family of them (Bonferroni)."""


def _above_chance(res: dict[str, Any], method: str, among: str, chance: float) -> float:
    """The exact one-sided binomial p-value of the presentations ``method`` named at the score
    step, pooled over seeds, against ``chance`` (pooling overstates the evidence, seeds being
    the unit: a test stricter than a per-seed one)."""
    n = sum(r["presentations"] for r in res["runs"])
    k = sum(r["named"][method]["score"][among] for r in res["runs"])
    return sum(math.comb(n, i) * chance**i * (1 - chance) ** (n - i) for i in range(k, n + 1))


def test_in_the_contingent_twins_the_readers_are_at_chance_and_the_belief_is_not(
    quick: Run,
) -> None:
    res = quick("twins", variant="contingent", **SIZE)
    assert res["summary"]["chance"] == {"all": 0.25, "pair": 0.5}
    acc = res["summary"]["accuracy"]
    assert list(acc) == ["sensor", "action", *READERS, "smc1", "smc2", "smc3", "belief_mix"]
    for reader in READERS:
        for among, chance in MEASURES:
            p = _above_chance(res, reader, among, chance)
            assert p > ALPHA, (reader, among, acc[reader]["score"][among]["mean"], p)
    # the SMC belief names the object among the four in at least 90 % of the presentations
    for method in ("smc1", "belief_mix"):
        named = sum(r["named"][method]["score"]["all"] for r in res["runs"])
        assert named >= 0.9 * sum(r["presentations"] for r in res["runs"]), method
    # the belief is recognised soon (Kaplan-Meier median), the readers mostly never
    latency = res["summary"]["latency"]
    assert latency["belief_mix"]["median"] is not None and latency["belief_mix"]["median"] <= 10
    assert all(latency[r]["censored"] > latency["belief_mix"]["censored"] for r in READERS)


def test_the_same_test_finds_the_readers_above_chance_in_the_twins(quick: Run) -> None:
    # the test above can fail: in the twins the heavy ball's readings stay put more often than
    # the ball's, and every reader names the object among four clearly above chance
    res = quick("twins", **SIZE)
    for reader in READERS:
        assert _above_chance(res, reader, "all", 0.25) < ALPHA, reader


def test_the_twins_study_pairs_the_belief_with_every_reader_and_counts_the_censored(
    quick: Run,
) -> None:
    res = quick("twins", variant="contingent", **SIZE)
    paired = res["paired_readers"]
    assert set(paired) == {f"belief_mix-{m}" for m in ("sensor", "action", *READERS)}
    per_seed = [
        r["accuracy"]["belief_mix"]["score"]["all"] - r["accuracy"]["hmm"]["score"]["all"]
        for r in res["runs"]
    ]
    assert paired["belief_mix-hmm"]["score"]["all"]["mean"] == pytest.approx(sum(per_seed) / 2)
    for m, lat in res["summary"]["latency"].items():
        assert lat["n"] == 58 and lat["events"] + lat["censored"] == 58, m
        assert 0 < lat["restricted_mean"] <= 30
    assert res["paired_latency"]["belief_mix-hmm"]["mean"] < 0  # recognised sooner
    wilson = res["summary"]["pooled_wilson"]["belief_mix"]["score"]["all"]
    assert wilson is not None and wilson[0] > 0.8


def test_the_log_of_the_contingent_variant_verifies(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    settings = dataclasses.replace(
        TwinsSettings.quick(), variant="contingent", seeds=(0,), learn_steps=400, presentations=3
    )
    results = run_experiment("twins", tmp_path, settings, figures=False, progress=False)
    assert results["settings"]["variant"] == "contingent"
    assert verified(results["log"], capsys)["share"] == 1.0


def test_a_bad_variant_is_refused_with_what_is_allowed() -> None:
    with pytest.raises(ValueError, match="allowed: twins, contingent"):
        dataclasses.replace(TwinsSettings(), variant="triplets").total_steps()

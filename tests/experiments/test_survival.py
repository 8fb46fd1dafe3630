"""Kaplan-Meier latency: censored presentations count, paired ratios over shared seeds."""

from __future__ import annotations

import math

import pytest

from sensorimotor.experiments.survival import (
    Durations,
    kaplan_meier,
    paired_median_ratio,
    paired_restricted_mean,
)


def test_a_censored_presentation_is_counted_not_dropped() -> None:
    # Three recognised at 2, 4, 6 steps, three never recognised within 10: the median over
    # survivors only would be 4; with the censored counted the curve falls to 0.5 at 6.
    d = Durations.of([(2, True), (4, True), (6, True), (10, False), (10, False), (10, False)])
    fit = kaplan_meier(d)
    assert (fit.n, fit.events, fit.censored) == (6, 3, 3)
    assert fit.median == 6.0
    # The area under S up to 10: 1*2 + 5/6*2 + 4/6*2 + 3/6*4 = 7.0, above the survivors' mean.
    assert fit.restricted_mean == pytest.approx(7.0)
    assert fit.curve[0] == (0.0, 1.0)


def test_a_curve_that_never_reaches_half_has_no_median() -> None:
    d = Durations.of([(3, True), (10, False), (10, False)])
    fit = kaplan_meier(d)
    assert fit.median is None
    assert fit.median_ci95[1] is None


def test_paired_median_ratio_over_shared_seeds() -> None:
    fast = {s: Durations.of([(2 + s, True)] * 5) for s in range(4)}
    slow = {s: Durations.of([(2 * (2 + s), True)] * 5) for s in range(4)}
    out = paired_median_ratio(fast, slow, horizon=100)
    assert out["seeds"] == [0, 1, 2, 3]
    assert out["ratio"] == pytest.approx(0.5)
    assert out["unreached"] == {"mine": 0, "other": 0}
    never = {s: Durations.of([(50, False)] * 5) for s in range(4)}
    out = paired_median_ratio(fast, never, horizon=50)
    assert out["unreached"]["other"] == 4
    assert out["ratio"] < 0.2
    rm = paired_restricted_mean(fast, slow, horizon=100)
    assert rm["mean"] == pytest.approx(-(2 + 1.5), abs=1e-9)


def test_bad_durations_are_refused() -> None:
    with pytest.raises(ValueError, match="allowed"):
        Durations.of([(math.nan, True)])
    with pytest.raises(ValueError, match="no presentations"):
        kaplan_meier(Durations((), ()))
    with pytest.raises(ValueError, match="share no seed"):
        paired_median_ratio(
            {0: Durations.of([(1, True)])}, {1: Durations.of([(1, True)])}, horizon=5
        )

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


def test_times_of_runs_censor_the_runs_without_the_event() -> None:
    from sensorimotor.experiments.survival import describe, event_times, time_to_event

    d = event_times([100.0, None, 300.0], 1000)
    assert d.steps == (100.0, 1000.0, 300.0) and d.observed == (True, False, True)
    assert event_times([None, 5.0], [7.0, 9.0]).steps == (7.0, 5.0)
    with pytest.raises(ValueError, match="limits"):
        event_times([1.0, 2.0], [3.0])
    # two of four never mastered: the mean of the mastered (200) hides them; the curve falls
    # to one half at 300 (3/4 x 2/3), and the restricted mean counts each censored run whole
    fit = time_to_event([100.0, None, 300.0, None], 1000, horizon=1000)
    assert (fit["events"], fit["censored"], fit["median"]) == (2, 2, 300.0)
    assert fit["restricted_mean"] == pytest.approx((100 + 300 + 1000 + 1000) / 4)
    # three of five never: the median is not reached
    fit = time_to_event([100.0, None, 300.0, None, None], 1000, horizon=1000)
    assert (fit["censored"], fit["median"]) == (3, None)
    assert fit["restricted_mean"] == pytest.approx((100 + 300 + 3000) / 5)
    line = describe(fit, "never mastered")
    assert "median not reached" in line and "3 of 5 never mastered (censored)" in line
    assert time_to_event([], 10, horizon=10)["n"] == 0


def test_paired_event_times_compare_seed_by_seed() -> None:
    from sensorimotor.experiments.survival import paired_event_times

    fast = {0: 100.0, 1: 200.0, 2: None}
    slow = {0: 400.0, 1: 800.0, 2: None, 3: 50.0}  # seed 3 is not shared
    out = paired_event_times(fast, slow, limit=1000)
    assert out["seeds"] == [0, 1, 2]
    assert out["censored"] == {"mine": 1, "other": 1}
    # ratios 1/4, 1/4 and 1000/1000: the geometric mean
    assert out["ratio"] == pytest.approx((0.25 * 0.25 * 1.0) ** (1 / 3))
    assert out["difference"]["mean"] == pytest.approx((-300 - 600 + 0) / 3)

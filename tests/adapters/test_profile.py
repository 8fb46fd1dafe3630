"""Footnote 1's profile classes on constructed distance profiles (section III-B-1)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sensorimotor.adapters.profile import (
    PROFILE_LABELS,
    ProfileClass,
    classify_profile,
    profile_variance,
)

INF = math.inf
FLAT = [20.0, 20.1, 19.9, 20.0, 20.05, 19.95, 20.0, 20.1, 19.9, 20.0]
CURVED = [23.0, 21.5, 20.5, 20.0, 19.8, 19.8, 20.0, 20.5, 21.5, 23.0]


def test_labels_match_the_paper_order() -> None:
    assert PROFILE_LABELS[ProfileClass.NOTHING_IN_SIGHT] == "nothing in sight"
    assert PROFILE_LABELS[ProfileClass.EVEN_SURFACE] == "even surface"
    assert len(PROFILE_LABELS) == 5


@pytest.mark.parametrize(
    ("samples", "expected"),
    [
        ([INF] * 10, ProfileClass.NOTHING_IN_SIGHT),
        ([None] * 4, ProfileClass.NOTHING_IN_SIGHT),
        ([INF, INF, INF, *FLAT[3:]], ProfileClass.GETTING_SIGHT),
        ([*FLAT[:7], INF, INF, INF], ProfileClass.LOSING_SIGHT),
        (CURVED, ProfileClass.UNEVEN_SURFACE),
        (FLAT, ProfileClass.EVEN_SURFACE),
    ],
)
def test_each_of_the_five_values(samples: list[float | None], expected: ProfileClass) -> None:
    assert classify_profile(samples) == expected
    assert type(classify_profile(samples)) is int


def test_the_threshold_is_on_the_variance_and_inclusive_for_even() -> None:
    ramp = [0.0, 1.0]  # population variance 0.25
    assert profile_variance(ramp) == pytest.approx(0.25)
    assert classify_profile(ramp, variance_threshold=0.2) == ProfileClass.UNEVEN_SURFACE
    assert classify_profile(ramp, variance_threshold=0.25) == ProfileClass.EVEN_SURFACE


def test_long_leading_run_is_still_getting_sight() -> None:
    assert classify_profile([INF] * 9 + [20.0]) == ProfileClass.GETTING_SIGHT
    assert classify_profile([20.0] + [INF] * 9) == ProfileClass.LOSING_SIGHT


def test_missing_at_both_ends_is_classified_by_the_surface_between() -> None:
    assert classify_profile([INF, *FLAT[1:9], INF]) == ProfileClass.EVEN_SURFACE
    assert classify_profile([INF, *CURVED[1:9], INF]) == ProfileClass.UNEVEN_SURFACE


def test_missing_samples_in_the_middle_are_dropouts() -> None:
    with_dropouts = [*FLAT[:4], INF, math.nan, None, *FLAT[7:]]
    assert classify_profile(with_dropouts) == ProfileClass.EVEN_SURFACE


def test_edge_sets_the_shortest_run_that_counts_at_an_end() -> None:
    one_dropout = [INF, *FLAT[1:]]
    assert classify_profile(one_dropout, edge=1) == ProfileClass.GETTING_SIGHT
    assert classify_profile(one_dropout, edge=2) == ProfileClass.EVEN_SURFACE
    assert classify_profile([INF, INF, *FLAT[2:]], edge=2) == ProfileClass.GETTING_SIGHT


@pytest.mark.parametrize("bad", [[], [1.0, -0.5]])
def test_bad_profiles_raise(bad: list[float]) -> None:
    with pytest.raises(ValueError):
        classify_profile(bad)


def test_bad_settings_raise() -> None:
    with pytest.raises(ValueError, match="edge"):
        classify_profile(FLAT, edge=0)
    with pytest.raises(ValueError, match="variance_threshold"):
        classify_profile(FLAT, variance_threshold=-1.0)


profiles = st.lists(
    st.one_of(st.none(), st.just(INF), st.floats(min_value=0.0, max_value=300.0)),
    min_size=1,
    max_size=30,
)


@given(profiles)
def test_any_profile_gets_one_of_the_five_values(samples: list[float | None]) -> None:
    value = classify_profile(samples)
    assert 0 <= value <= 4
    seen = [s for s in samples if s is not None and math.isfinite(s)]
    assert (value == ProfileClass.NOTHING_IN_SIGHT) == (not seen)


@given(st.lists(st.floats(min_value=0.0, max_value=300.0), min_size=1, max_size=30))
def test_fully_seen_profiles_are_a_surface_and_reversal_does_not_matter(
    samples: list[float],
) -> None:
    value = classify_profile(samples)
    assert value in (ProfileClass.UNEVEN_SURFACE, ProfileClass.EVEN_SURFACE)
    assert classify_profile(samples[::-1]) == value

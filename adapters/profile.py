"""Classify a distance profile into footnote 1's five sensor values.

Maye & Engel (ICRA 2011), section III-B-1 and footnote 1: the ultrasound distance profile
recorded during one movement is classified into one of 5 values (the paper's 1..5 are 0..4 here):

====  =================  ====================================================================
0     nothing in sight   all raw measurements are infinity
1     getting sight      only the first few measurements are infinity
2     losing sight       only the last few measurements are infinity
3     uneven surface     the variance of the measurements is larger than 0.2
4     even surface       the variance is at most 0.2
====  =================  ====================================================================

Units. The variance threshold is in the square of the profile's unit. The simulated pusher
(:mod:`sensorimotor.adapters.sim.pusher`) reports **centimetres** (as the LEGO ultrasound sensors
do; an EV3 adapter should pass centimetres too), so the default threshold is 0.2 cm²: a flat face
seen square-on reads even; a profile that ramps evenly over ten samples reads uneven once its range
is more than about 1.4 cm (the variance of such a ramp is about range² / 10).

Missing samples. ``None``, ``math.inf`` and NaN all mean "no echo". The rules, in order:

1. An empty profile is an error (ValueError); a negative distance is an error.
2. All samples missing: *nothing in sight*.
3. A run of at least ``edge`` missing samples at the start, and none (or fewer than ``edge``) at
   the end: *getting sight*. Mirrored: *losing sight*. The run may be long: a profile whose only
   echo is its last sample is still "getting sight".
4. Runs of at least ``edge`` missing samples at *both* ends (the whole object was crossed within
   one movement): the surface seen in between decides, by rule 5.
5. Otherwise the variance of the finite samples decides: uneven if it is larger than
   ``variance_threshold``, else even. Missing samples inside the profile, and runs at the ends
   shorter than ``edge``, are treated as sensor dropouts and left out of the variance.

The variance is the population variance (``ddof=0``); one finite sample has variance 0.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from enum import IntEnum

import numpy as np

__all__ = ["PROFILE_LABELS", "ProfileClass", "classify_profile", "profile_variance"]


class ProfileClass(IntEnum):
    """Footnote 1's sensor values (the paper's k is k-1 here)."""

    NOTHING_IN_SIGHT = 0
    GETTING_SIGHT = 1
    LOSING_SIGHT = 2
    UNEVEN_SURFACE = 3
    EVEN_SURFACE = 4


PROFILE_LABELS: tuple[str, ...] = (
    "nothing in sight",
    "getting sight",
    "losing sight",
    "uneven surface",
    "even surface",
)
"""The paper's words for each value of :class:`ProfileClass`, indexed by value."""


def _as_array(samples: Iterable[float | None]) -> np.ndarray:
    values = [math.inf if s is None else float(s) for s in samples]
    if not values:
        raise ValueError("an empty distance profile cannot be classified")
    array = np.asarray(values, dtype=float)
    array[np.isnan(array)] = math.inf
    if np.any(array < 0):
        raise ValueError(f"distances must be >= 0, got {values!r}")
    return array


def _run_length(missing: np.ndarray) -> int:
    """Length of the run of True at the start of ``missing``."""
    if not missing[0]:
        return 0
    found = np.flatnonzero(~missing)
    return int(found[0]) if found.size else int(missing.size)


def profile_variance(samples: Iterable[float | None]) -> float:
    """Population variance of the finite samples (NaN if there are none)."""
    array = _as_array(samples)
    finite = array[np.isfinite(array)]
    return float(np.var(finite)) if finite.size else math.nan


def classify_profile(
    samples: Iterable[float | None],
    variance_threshold: float = 0.2,
    edge: int = 1,
) -> int:
    """Classify one movement's distance profile into a value 0..4 (see the module docstring).

    ``samples`` are distances in the profile's unit (cm in this project), in the order they
    were measured; ``None``/``inf``/NaN mean no echo. ``variance_threshold`` is in that unit
    squared. ``edge`` is the shortest run of missing samples at the start (end) that counts as
    getting (losing) sight; shorter runs there count as dropouts.
    """
    if edge < 1:
        raise ValueError(f"edge must be >= 1, got {edge}")
    if variance_threshold < 0:
        raise ValueError(f"variance_threshold must be >= 0, got {variance_threshold}")
    array = _as_array(samples)
    missing = ~np.isfinite(array)
    if missing.all():
        return int(ProfileClass.NOTHING_IN_SIGHT)
    leading = _run_length(missing) >= edge
    trailing = _run_length(missing[::-1]) >= edge
    if leading and not trailing:
        return int(ProfileClass.GETTING_SIGHT)
    if trailing and not leading:
        return int(ProfileClass.LOSING_SIGHT)
    variance = float(np.var(array[~missing]))
    if variance > variance_threshold:
        return int(ProfileClass.UNEVEN_SURFACE)
    return int(ProfileClass.EVEN_SURFACE)

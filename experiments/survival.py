"""Latency as survival: Kaplan-Meier curves of "time until recognised" (or mastered), with the
never-recognised counted as censored, never dropped.

A presentation (an object shown until the next swap, or a run until its end) gives one duration
and whether the event was seen in it: recognised after ``d`` steps (``observed``), or not by the
end of its ``d`` steps (censored at ``d``). :func:`kaplan_meier` fits lifelines' estimator to
them; :func:`paired_median_ratio` compares two methods that share seeds, seed by seed. lifelines
is the ``survival`` extra, imported here when a curve is fitted.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from sensorimotor.experiments.common import spread

__all__ = [
    "Durations",
    "Survival",
    "describe",
    "event_times",
    "kaplan_meier",
    "paired_event_times",
    "paired_median_ratio",
    "paired_restricted_mean",
    "time_to_event",
]

INSTALL = "survival curves need lifelines: pip install 'sensorimotor[survival]'"


@dataclass(frozen=True)
class Durations:
    """The presentations of one method on one seed: steps until the event (or until the
    presentation ended, for the censored) and whether the event was seen."""

    steps: tuple[float, ...]
    observed: tuple[bool, ...]

    def __post_init__(self) -> None:
        if len(self.steps) != len(self.observed):
            raise ValueError(f"{len(self.steps)} durations but {len(self.observed)} flags")
        for d in self.steps:
            if not (math.isfinite(d) and d >= 0):
                raise ValueError(f"duration {d}; allowed: finite and >= 0")

    @classmethod
    def of(cls, pairs: Sequence[tuple[float, bool]]) -> Durations:
        """From ``(steps, observed)`` pairs."""
        return cls(tuple(float(d) for d, _ in pairs), tuple(bool(o) for _, o in pairs))

    def __add__(self, other: Durations) -> Durations:
        return Durations(self.steps + other.steps, self.observed + other.observed)


@dataclass(frozen=True)
class Survival:
    """A Kaplan-Meier fit: the share not yet recognised after t steps, S(t).

    ``median`` is the first t with S(t) <= 0.5, None when the curve never gets there (more than
    half censored); ``median_ci95`` its 95 % interval (None for an unbounded end);
    ``restricted_mean`` the mean latency up to ``horizon`` (the area under S from 0 to it), which
    counts each censored presentation as at least its exposure; ``curve`` the steps of S."""

    n: int
    events: int
    censored: int
    median: float | None
    median_ci95: tuple[float | None, float | None]
    restricted_mean: float
    horizon: float
    curve: tuple[tuple[float, float], ...]

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "n": self.n,
            "events": self.events,
            "censored": self.censored,
            "median": self.median,
            "median_ci95": list(self.median_ci95),
            "restricted_mean": self.restricted_mean,
            "horizon": self.horizon,
            "curve": [list(p) for p in self.curve],
        }


_HALF = 0.5 + 1e-9  # S(t) of exactly one half, less the rounding of its product


def _first_at_half(times: Sequence[float], s: Sequence[float]) -> float | None:
    """The first time at which the step function ``s`` is at or below one half."""
    return next((float(t) for t, v in zip(times, s, strict=True) if v <= _HALF), None)


def kaplan_meier(durations: Durations, *, horizon: float | None = None) -> Survival:
    """The Kaplan-Meier fit of ``durations``; ``horizon`` (default: the longest duration) bounds
    the restricted mean."""
    if not durations.steps:
        raise ValueError("no presentations to fit a survival curve to")
    try:
        from lifelines import KaplanMeierFitter
        from lifelines.utils import restricted_mean_survival_time
    except ImportError as exc:  # pragma: no cover - the extra is in dev
        raise RuntimeError(INSTALL) from exc
    tau = float(max(durations.steps) if horizon is None else horizon)
    if not (math.isfinite(tau) and tau > 0):
        raise ValueError(f"horizon {horizon}; allowed: finite and > 0")
    fit = KaplanMeierFitter().fit(list(durations.steps), list(durations.observed), label="S")
    times = [float(t) for t in fit.survival_function_.index]
    band = fit.confidence_interval_survival_function_
    lower, upper = (list(band[c]) for c in band.columns)
    curve = tuple(
        (float(t), float(s))
        for t, s in zip(fit.survival_function_.index, fit.survival_function_["S"], strict=True)
    )
    events = sum(durations.observed)
    return Survival(
        n=len(durations.steps),
        events=events,
        censored=len(durations.steps) - events,
        median=_first_at_half(times, list(fit.survival_function_["S"])),
        median_ci95=(_first_at_half(times, lower), _first_at_half(times, upper)),
        restricted_mean=float(restricted_mean_survival_time(fit, t=tau)),
        horizon=tau,
        curve=curve,
    )


def paired_median_ratio(
    mine: Mapping[int, Durations], other: Mapping[int, Durations], *, horizon: float
) -> dict[str, Any]:
    """The median latency of ``mine`` over that of ``other``, seed by seed (the seeds both share):
    the geometric mean of the per-seed ratios and its 95 % t interval, from the spread of the log
    ratios. A seed whose curve never reaches 0.5 takes ``horizon`` as its median (which favours
    that method: its true median is later) and is counted under ``unreached``."""
    seeds = sorted(set(mine) & set(other))
    if not seeds:
        raise ValueError("the two methods share no seed")
    logs: list[float] = []
    unreached = {"mine": 0, "other": 0}
    for seed in seeds:
        medians = []
        for side, runs in (("mine", mine), ("other", other)):
            m = kaplan_meier(runs[seed], horizon=horizon).median
            if m is None:
                unreached[side] += 1
                m = horizon
            medians.append(max(m, 1.0))
        logs.append(math.log(medians[0] / medians[1]))
    s = spread(logs)
    ci = None if s["ci95"] is None else [math.exp(s["ci95"][0]), math.exp(s["ci95"][1])]
    return {"seeds": seeds, "ratio": math.exp(s["mean"]), "ci95": ci, "unreached": unreached}


def paired_restricted_mean(
    mine: Mapping[int, Durations], other: Mapping[int, Durations], *, horizon: float
) -> dict[str, Any]:
    """``mine`` less ``other`` in restricted mean latency up to ``horizon``, seed by seed: the
    :func:`~sensorimotor.experiments.common.spread` of the differences (a paired t interval)."""
    seeds = sorted(set(mine) & set(other))
    if not seeds:
        raise ValueError("the two methods share no seed")
    diffs = [
        kaplan_meier(mine[s], horizon=horizon).restricted_mean
        - kaplan_meier(other[s], horizon=horizon).restricted_mean
        for s in seeds
    ]
    return {"seeds": seeds, **spread(diffs)}


def event_times(values: Sequence[float | None], limits: float | Sequence[float]) -> Durations:
    """One duration per run: the step of the event where ``values`` has one, else (None: not
    within the run) censored at the run's ``limits`` (one for all, or one per run)."""
    ends = [float(limits)] * len(values) if isinstance(limits, int | float) else list(limits)
    if len(ends) != len(values):
        raise ValueError(f"{len(values)} values but {len(ends)} limits")
    return Durations(
        tuple(end if v is None else float(v) for v, end in zip(values, ends, strict=True)),
        tuple(v is not None for v in values),
    )


def time_to_event(
    values: Sequence[float | None], limits: float | Sequence[float], *, horizon: float
) -> dict[str, Any]:
    """The Kaplan-Meier summary of one time per run (steps to mastery, say), the runs without
    the event censored at their end (:func:`event_times`), not dropped: ``n``, ``events``,
    ``censored``, ``median`` (None: half or more never got there), ``median_ci95``,
    ``restricted_mean`` up to ``horizon`` and the ``curve``."""
    if not values:
        return {"n": 0, "events": 0, "censored": 0, "median": None, "median_ci95": [None, None],
                "restricted_mean": None, "horizon": horizon, "curve": []}  # fmt: skip
    return kaplan_meier(event_times(values, limits), horizon=horizon).as_dict()


def paired_event_times(
    mine: Mapping[int, float | None],
    other: Mapping[int, float | None],
    *,
    limit: float,
) -> dict[str, Any]:
    """Two methods that share seeds, one time per run (None: censored at ``limit``, the run's
    length): the per-seed ratio ``mine`` / ``other`` (:func:`paired_median_ratio`: a censored
    run counts as ``limit``, which favours it, and is counted under ``unreached``) and the
    per-seed difference of the times capped at ``limit`` (:func:`paired_restricted_mean`)."""
    a = {s: event_times([v], limit) for s, v in mine.items()}
    b = {s: event_times([v], limit) for s, v in other.items()}
    ratio = paired_median_ratio(a, b, horizon=limit)
    diff = paired_restricted_mean(a, b, horizon=limit)
    return {
        "seeds": ratio["seeds"],
        "ratio": ratio["ratio"],
        "ratio_ci95": ratio["ci95"],
        "censored": ratio["unreached"],
        "difference": {k: v for k, v in diff.items() if k != "seeds"},
    }


def describe(fit: Mapping[str, Any], what: str = "never got there") -> str:
    """One line of a fit (:meth:`Survival.as_dict`): the median with its interval, the
    restricted mean and how many were censored."""

    def at(x: float | None) -> str:
        return "not reached" if x is None else f"{x:,.4g}" if x < 1000 else f"{x:,.0f}"

    if not fit.get("n"):
        return "no runs"
    lo, hi = fit["median_ci95"]
    interval = "" if fit["median"] is None else f" [{at(lo)}, {at(hi)}]"
    return (
        f"median {at(fit['median'])}{interval}, restricted mean "
        f"{at(fit['restricted_mean'])} of {at(fit['horizon'])}; {fit['censored']} of "
        f"{fit['n']} {what} (censored)"
    )

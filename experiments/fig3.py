"""Fig. 3: the simulated agent in the arena (Maye & Engel, ICRA 2011, section III-A).

One run per seed, one log, four phases (phase events ``explore``, ``learn``, ``follow``,
``baseline``):

1. **explore** (``explore_steps``, 10,000 as in Fig. 3b): random actions, no reward, the pole
   standing at -pi.
2. **learn** (``learn_steps``): random actions, the observer rewards every step that ends with
   the agent facing the pole (III-A-1).
3. **follow**: a new episode at a random heading (t0) with the strategy of III-A-3
   (``hierarchical``: maximise p^3, then p^2, then p^1). The pole stands still until the agent
   first has it in view (t1, at most ``search_steps`` steps), then moves counter-clockwise at
   ``pole_speed_deg`` per step for ``follow_steps`` steps, passing in front of the wall.
4. **baseline**: the same protocol with random actions, for comparison.

**Which object a step belongs to.** The arena's ``info["object"]`` is what the sensor's ray
hits. A step (c(t), a(t), s(t+1)) is logged (the ``object`` of obs t+1) as the object in view
at t+1, else the one in view at t, else none: "observed while the pole (the wall) is in view".
Steps with neither in view (background to background) belong to no object.

**Fig. 3b** (``figure.panels``): the h=1 counts after the exploration, per action a, over
(s(t), s(t+1)). The model's c^1(t) is s(t), s(t-1), a(t-1) (the design's contract), so "p(s(t+1)
| s(t), a(t))" is the h=1 histogram marginalised over s(t-1) and a(t-1):
``p = sum N(s(t+1), a, c) / sum N(a, c)`` over the contexts c with that s(t). Each cell is
coloured by where it was observed: only with the pole, only with the wall, with both, or with
neither (background only).

**Fig. 3c** (``specificity``): the share of object-specific SMCs per history length: of the
distinct SMCs (c^h, a, s(t+1)) observed with an object, those observed with exactly one of the
two. The exploration's events are refolded with histories ``specificity_histories`` (1..6):
the log is the data, so any history lengths can be read from it (``sct replay --history``).

**Fig. 3d** (``following``): per seed, t1 (steps to find the pole), the share of steps after
t1 with the pole in view, and for each pass of the pole in front of the wall (its centre within
the wall's angular span widened by half the pole's width): the longest stretch without the
pole in view that began during the pass (the steps to re-acquire it; None if it was not
re-acquired before the run ended).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sct_model import Fold, HierarchicalReward, RandomExploration, SMCModel, strategy
from sensorimotor.adapters.sim.arena import ArenaGeometry, ArenaWorld
from sensorimotor.adapters.world import Info
from sensorimotor.experiments.common import (
    NO_PROGRESS,
    EventLog,
    Experiment,
    Progress,
    Results,
    fmt,
    make_agent,
    settings_dict,
    spread,
    stream_rng,
    sub_seed,
)
from sensorimotor.experiments.parallel import Job, Runner, serial
from sensorimotor.services.driver import Hook, Step, drive
from sensorimotor.services.inprocess import InProcessBrain

__all__ = ["Fig3Settings", "object_in_view", "run_fig3"]

NAME = "fig3"
OBJECTS = ("pole", "wall")


@dataclass(frozen=True)
class Fig3Settings:
    """Settings of the arena experiment (module docstring)."""

    seeds: tuple[int, ...] = tuple(range(10))
    explore_steps: int = 10_000
    learn_steps: int = 10_000
    search_steps: int = 1_000
    follow_steps: int = 720
    pole_speed_deg: float = 1.0
    turn_noise_deg: float = 1.0
    histories: tuple[int, ...] = (1, 2, 3)
    specificity_histories: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    wall_near: float = 48.0
    """Distance of the wall's near end (the pole stands at 50; below 52 it reads as close as
    the pole, so the near end looks like the pole from the background side)."""
    figure_seed: int | None = None
    """The seed whose run the figures show (default: the run with the median share of steps
    with the pole in view, so the figure is a typical run, not the best)."""
    learn_strategy: str = RandomExploration.name
    """The strategy of the learning phase (III-A-1: random actions; ``schema``: the decision
    schema of Fig. 2, learning by what it does)."""
    follow_strategy: str = HierarchicalReward.name
    """The strategy while following (III-A-3: maximise p^3, p^2, p^1; ``schema``: Fig. 2's,
    which goes on learning: the observer rewards facing the pole throughout)."""

    @classmethod
    def quick(cls) -> Fig3Settings:
        return cls(seeds=(0, 1), explore_steps=3_000, learn_steps=3_000, follow_steps=360)

    def total_steps(self) -> int:
        for name in (self.learn_strategy, self.follow_strategy):
            strategy(name)  # an unknown one is refused before anything runs
        per = self.explore_steps + self.learn_steps + 2 * (self.search_steps + self.follow_steps)
        return len(self.seeds) * per


def object_in_view(before: Info | None, after: Info) -> str | None:
    """The object of a step: in view at its end, else at its start (module docstring)."""
    obj = after.get("object")
    if obj is None and before is not None:
        obj = before.get("object")
    return None if obj is None else str(obj)


class _Once(Hook):
    """Calls ``fn`` once, before a(``at``) is decided (or when :meth:`now` is called)."""

    def __init__(self, at: int, fn: Callable[[], None]) -> None:
        self.at, self.fn, self.done = at, fn, False

    def deciding(self, t: int) -> None:
        if t == self.at:
            self.now()

    def now(self) -> None:
        if not self.done:
            self.done = True
            self.fn()


# -- Fig. 3b and 3c -----------------------------------------------------------------------
def _smc_keys(model: SMCModel, h: int, obj: str) -> set[int]:
    table = model.smc_table(h, obj)
    keys = (table["context"] * model.n_actions + table["a"]) * model.n_sensors + table["s_next"]
    return set(keys.tolist())


def specificity(model: SMCModel, h: int) -> dict[str, Any]:
    """Object-specific SMCs of history length ``h`` (module docstring, Fig. 3c)."""
    pole, wall = (_smc_keys(model, h, o) for o in OBJECTS)
    union = pole | wall
    only_pole, only_wall = len(pole - wall), len(wall - pole)
    return {
        "h": h,
        "pole": len(pole),
        "wall": len(wall),
        "both": len(pole & wall),
        "only_pole": only_pole,
        "only_wall": only_wall,
        "share": (only_pole + only_wall) / len(union) if union else None,
        "share_pole": only_pole / len(pole) if pole else None,
        "share_wall": only_wall / len(wall) if wall else None,
    }


def panels(model: SMCModel) -> dict[str, Any]:
    """Fig. 3b: p(s(t+1) | s(t), a) per action and the cell's object class (module docs).

    ``p[a][s][s']``; ``where[a][s][s']``: "pole", "wall", "both", "none" (only with no object
    in view) or "" (never observed).
    """
    S, A = model.n_sensors, model.n_actions

    def marginal(obj: str | None) -> np.ndarray[Any, np.dtype[np.int64]]:
        table = model.smc_table(1, obj)
        counts = np.zeros((A, S, S), dtype=np.int64)
        s_t = table["context"] % S  # the lowest digit of c^1 is s(t)
        np.add.at(counts, (table["a"], s_t, table["s_next"]), table["n"])
        return counts

    union, pole, wall = marginal(None), marginal("pole"), marginal("wall")
    totals = union.sum(axis=2, keepdims=True)
    p = np.divide(union, totals, out=np.zeros(union.shape), where=totals > 0)
    where = np.full(union.shape, "", dtype=object)
    where[union > 0] = "none"
    where[(pole > 0) & (wall == 0)] = "pole"
    where[(wall > 0) & (pole == 0)] = "wall"
    where[(pole > 0) & (wall > 0)] = "both"
    cells = {k: int((where == k).sum()) for k in ("pole", "wall", "both", "none")}
    return {"p": p.round(4).tolist(), "where": where.tolist(), "cells": cells}


# -- Fig. 3d --------------------------------------------------------------------------------
def _wall_span(world: ArenaWorld) -> tuple[float, float]:
    geo = world.geometry
    half = geo.wall_width_deg / 2 + geo.pole_width_deg / 2
    return (math.radians(geo.wall_center_deg - half), math.radians(geo.wall_center_deg + half))


def _in_span(angle: float, span: tuple[float, float]) -> bool:
    lo, hi = span
    return lo <= angle <= hi


def following_figures(
    in_view: list[bool], pole_angles: list[float], t1: int | None, span: tuple[float, float]
) -> dict[str, Any]:
    """Share in view after t1 and the re-acquisitions after each pass (module docstring)."""
    if t1 is None:
        return {
            "t1": None,
            "in_view_share": None,
            "in_view_share_clear": None,
            "in_view_share_over_wall": None,
            "passes": [],
            "reacquire_steps": [],
        }
    view = in_view[t1:]
    over = [_in_span(a, span) for a in pole_angles[t1:]]
    passes: list[tuple[int, int]] = []
    start = None
    for k, inside in enumerate([*over, False]):
        if inside and start is None:
            start = k
        elif not inside and start is not None:
            passes.append((start, k))
            start = None
    reacquire: list[int | None] = []
    for lo, hi in passes:
        longest: int | None = 0
        k = lo
        while k < hi:
            if view[k]:
                k += 1
                continue
            end = k
            while end < len(view) and not view[end]:
                end += 1
            gap = None if end == len(view) else end - k
            longest = None if gap is None or longest is None else max(longest, gap)
            k = end
        reacquire.append(longest)
    clear = [v for v, o in zip(view, over, strict=True) if not o]
    during = [v for v, o in zip(view, over, strict=True) if o]
    return {
        "t1": t1,
        "in_view_share": sum(view) / len(view) if view else None,
        "in_view_share_clear": sum(clear) / len(clear) if clear else None,
        "in_view_share_over_wall": sum(during) / len(during) if during else None,
        "passes": [[t1 + lo, t1 + hi] for lo, hi in passes],
        "reacquire_steps": reacquire,
    }


class _Following(Hook):
    """Fig. 3d's protocol and time series: the pole starts moving once it is first in view
    (t1), and the episode ends ``follow_steps`` steps later (or after ``search_steps``)."""

    def __init__(self, world: ArenaWorld, settings: Fig3Settings) -> None:
        self.world, self.settings = world, settings
        self.headings: list[float] = []
        self.poles: list[float] = []
        self.views: list[bool] = []
        self.t1: int | None = None
        self.limit = settings.search_steps

    def started(self, s: int, info: Info) -> None:
        self._record(info)
        if self.views[0]:
            self.t1, self.limit = 0, self.settings.follow_steps
            self.world.pole_speed_deg = self.settings.pole_speed_deg

    def deciding(self, t: int) -> bool:
        return t >= self.limit

    def observed(self, step: Step) -> None:
        self._record(step.info)
        if self.t1 is None and self.views[-1]:
            self.t1, self.limit = step.t, step.t + self.settings.follow_steps
            self.world.pole_speed_deg = self.settings.pole_speed_deg  # the pole starts moving

    def _record(self, info: Info) -> None:
        self.headings.append(info["heading"])
        self.poles.append(info["pole_angle"])
        self.views.append(info["object"] == "pole")


def _follow(
    agent: InProcessBrain,
    world: ArenaWorld,
    settings: Fig3Settings,
    seed: int,
    stream: int,
    progress: Progress,
) -> dict[str, Any]:
    """One following episode (t0 = 0): search, then the pole moves; the time series."""
    heading = float(stream_rng(seed, stream).uniform(-math.pi, math.pi))
    world.pole_speed_deg = 0.0
    following = _Following(world, settings)
    drive(
        world,
        agent,
        settings.search_steps + settings.follow_steps,
        [following],
        seed=sub_seed(seed, stream),
        options={"heading": heading},
        label=object_in_view,
        raw=False,
    )
    progress(settings.search_steps + settings.follow_steps)
    world.pole_speed_deg = 0.0
    figures = following_figures(following.views, following.poles, following.t1, _wall_span(world))
    figures["series"] = {
        "heading": [round(x, 4) for x in following.headings],
        "pole_angle": [round(x, 4) for x in following.poles],
        "in_view": [int(v) for v in following.views],
    }
    return figures


def _one_seed(
    log: EventLog, settings: Fig3Settings, seed: int, progress: Progress
) -> dict[str, Any]:
    world = ArenaWorld(
        geometry=ArenaGeometry(wall_near=settings.wall_near),
        turn_noise_deg=settings.turn_noise_deg,
        rewarded=None,
    )
    log.keep = True  # the exploration is refolded from its events
    first = len(log.events)  # this run's events are kept for the refold and the check
    agent = make_agent(
        log,
        world,
        run=f"{NAME}-s{seed}",
        seed=seed,
        histories=settings.histories,
        config={"strategy": RandomExploration.name, "phase": "explore", "experiment": NAME},
    )
    explored: dict[str, Any] = {}

    def learn() -> None:
        """The exploration is done: Fig. 3b and 3c from it, then the learning phase."""
        progress(settings.explore_steps)
        explored["upto"] = log.seq()
        # Fig. 3c from the exploration's own events, refolded with other history lengths
        refold = Fold(histories=settings.specificity_histories, belief=None)
        refold.apply_all(log.events[first:])
        explored["model"] = refold.state(agent.run_id, agent.agent_id).model
        explored["panels"] = panels(agent.model)
        if settings.learn_strategy == RandomExploration.name:
            agent.phase("learn")  # the run's strategy goes on (the log as it always was)
        else:
            agent.phase("learn", settings.learn_strategy)
        world.rewarded = "pole"

    switch = _Once(settings.explore_steps, learn)
    steps = settings.explore_steps + settings.learn_steps
    drive(world, agent, steps, [switch], seed=seed, label=object_in_view, raw=False)
    switch.now()  # where there are no learning steps
    progress(settings.learn_steps)
    explored_upto, explored_model = explored["upto"], explored["model"]
    spec = [specificity(explored_model, h) for h in settings.specificity_histories]
    fig3b = explored["panels"]
    learned_rewards = agent.state.rewards
    agent.phase("follow", settings.follow_strategy)
    follow = _follow(agent, world, settings, seed, 2, progress)
    agent.phase("baseline", RandomExploration.name)
    baseline = _follow(agent, world, settings, seed, 3, progress)
    agent.end()
    verify = agent.verify_share(log.events)
    del log.events[first:]
    return {
        "seed": seed,
        "run": agent.run_id,
        "explore_upto_seq": explored_upto,
        "smcs_after_explore": {
            str(h): {o: explored_model.n_smcs(h, o) for o in (None, *OBJECTS)}
            for h in settings.specificity_histories
        },
        "specificity": spec,
        "panels": fig3b,
        "learn_rewards": learned_rewards,
        "follow": follow,
        "baseline": baseline,
        "verify_share": verify,
        "smcs": {str(h): agent.model.n_smcs(h) for h in agent.model.histories},
    }


def run_fig3(
    settings: Fig3Settings,
    log: EventLog,
    progress: Progress = NO_PROGRESS,
    runner: Runner | None = None,
) -> Results:
    """Run the arena experiment for every seed; the numbers and the figure data."""
    jobs = [Job(f"{NAME}-s{seed}", _one_seed, (settings, seed)) for seed in settings.seeds]
    runs = []
    for done in serial(runner).run(jobs, log, progress):
        done.value["explore_upto_seq"] += done.seq  # counted in the run's own log
        runs.append(done.value)
    for run in runs:
        run["smcs_after_explore"] = {
            h: {("all" if k is None else k): v for k, v in row.items()}
            for h, row in run["smcs_after_explore"].items()
        }
    if settings.figure_seed is not None:
        shown = settings.figure_seed
    else:
        ranked = sorted(runs, key=lambda r: r["follow"]["in_view_share"] or 0.0)
        shown = ranked[(len(ranked) - 1) // 2]["seed"]
    fig = next(r for r in runs if r["seed"] == shown)

    def share_of(run: dict[str, Any], which: str) -> Any:
        return run[which]["in_view_share"]

    reacq = [x for r in runs for x in r["follow"]["reacquire_steps"] if x is not None]
    lost = sum(x is None for r in runs for x in r["follow"]["reacquire_steps"])
    summary: dict[str, Any] = {
        "specificity_share": {
            str(h): spread([r["specificity"][i]["share"] for r in runs])
            for i, h in enumerate(settings.specificity_histories)
        },
        "specificity_share_pole": {
            str(h): spread([r["specificity"][i]["share_pole"] for r in runs])
            for i, h in enumerate(settings.specificity_histories)
        },
        "specificity_share_wall": {
            str(h): spread([r["specificity"][i]["share_wall"] for r in runs])
            for i, h in enumerate(settings.specificity_histories)
        },
        "specificity_grows_with_h": [
            all(
                a["share"] is not None and b["share"] is not None and b["share"] >= a["share"]
                for a, b in zip(r["specificity"], r["specificity"][1:], strict=False)
            )
            for r in runs
        ],
        "t1": spread([r["follow"]["t1"] for r in runs]),
        "in_view_share": spread([share_of(r, "follow") for r in runs]),
        "in_view_share_clear": spread([r["follow"]["in_view_share_clear"] for r in runs]),
        "in_view_share_over_wall": spread([r["follow"]["in_view_share_over_wall"] for r in runs]),
        "baseline_in_view_share": spread([share_of(r, "baseline") for r in runs]),
        "reacquire_steps": spread(reacq),
        "reacquire_steps_median": float(np.median(reacq)) if reacq else None,
        "passes": sum(len(r["follow"]["passes"]) for r in runs),
        "passes_not_reacquired": lost,
        "verify_share": spread([r["verify_share"] for r in runs]),
    }
    for r in runs:  # the figures' data of the shown seed only
        if r is not fig:
            r.pop("panels")
            r["follow"].pop("series")
            r["baseline"].pop("series")
        else:
            r["baseline"].pop("series")
    return {
        "experiment": NAME,
        "settings": settings_dict(settings),
        "summary": summary,
        "runs": runs,
        "figure": {
            "seed": shown,
            "panels": fig["panels"],
            "specificity": [
                summary["specificity_share"][str(h)] for h in settings.specificity_histories
            ],
            "histories": list(settings.specificity_histories),
            "follow": fig["follow"],
            "wall_span": list(
                _wall_span(ArenaWorld(geometry=ArenaGeometry(wall_near=settings.wall_near)))
            ),
        },
    }


def headline(res: Results) -> list[tuple[str, str]]:
    s = res["summary"]
    rows = [
        (
            f"object-specific SMCs, h={h}",
            f"{fmt(v, scale=100, unit=' %')}; pole's: "
            f"{fmt(s['specificity_share_pole'][h], scale=100, unit=' %')}",
        )
        for h, v in s["specificity_share"].items()
    ]
    rows += [
        (
            f"pole in view after t1 ({res['settings'].get('follow_strategy', 'hierarchical')})",
            fmt(s["in_view_share"], scale=100, unit=" %"),
        ),
        ("  same, random actions", fmt(s["baseline_in_view_share"], scale=100, unit=" %")),
        ("steps to find the pole (t1)", fmt(s["t1"], digits=0)),
        ("steps to re-acquire after the wall", fmt(s["reacquire_steps"], digits=0)),
        ("  passes not re-acquired", f"{s['passes_not_reacquired']} of {s['passes']}"),
        ("replay --verify share", fmt(s["verify_share"], scale=100, unit=" %")),
    ]
    return rows


EXPERIMENT = Experiment(
    NAME, Fig3Settings, run_fig3, headline, "the arena: SMC panels, object-specific SMCs, following"
)

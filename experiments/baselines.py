"""Behaviour baselines (issue 16, item 1): does the SMC method sort better than plain learners?

Every strategy decides through the fold (:meth:`sct_model.Fold.act`) on the same pusher, the same
contexts c^h(t) of the same model (histories 1-3), the same reward rules (the paper's can right and
box left; with 4 classes :mod:`sensorimotor.experiments.pusher`'s alternating sides), seeded by
``DecisionRNG(seed)``. The strategies:

* ``random``: uniform among the possible actions;
* ``schema``: the decision schema of Fig. 2 (the paper's);
* ``count``: the count-based exploration of :mod:`sct_model.exploration` (its defaults);
* ``mixture`` (only when named in ``strategies``): the schema with the reward and penalty
  probabilities mixed over h by shrinkage instead of max over h
  (:class:`sct_model.selection.MixtureSchema`);
* ``ucb``: UCB1 per context c^h, ``qlearning`` and ``sarsa``: tabular, epsilon-greedy on c^h
  (:mod:`sct_model.baselines`), each with the setting chosen on the tuning grid.

**Tuning.** Each of ``ucb``, ``qlearning`` and ``sarsa`` is run with every setting of its
grid (``ucb_grid``: c; ``td_grid``: alpha/epsilon pairs, gamma ``gamma``, context ``h``) on
the tuning seeds ``tune_seeds`` (disjoint from ``seeds``), 2 classes, ``tune_steps`` steps;
the setting with the best mean accuracy over the last ``eval_share`` of its steps is kept
(the first in grid order on a tie). The schema and the count strategy are not tuned (the
count strategy's settings were chosen when it was written, on seeds 0-4 of ``beyond``: an
advantage the baselines get here through their grid).

**Measured** per run, over ``seeds``: ``accuracy``, the share of the pushes in the last
``eval_steps`` steps that went to the correct side (chance: 50 %); ``mastery_step``, the first
step at which ``mastery_share`` of the last ``mastery_window`` pushes were correct (None:
not within ``steps``); pushes per 1,000 steps in the evaluation window. Per condition
``mastery`` is the Kaplan-Meier summary of the steps to mastery over seeds, a run that never
got there censored at ``steps`` (counted, not dropped: :mod:`sensorimotor.experiments.survival`);
``paired`` compares each strategy with the schema seed by seed (the seeds are shared): the
difference in accuracy and the ratio and difference of the steps to mastery (a censored run
counts as ``steps``, which favours it). Every run, the tuning runs too, is in the log, and
``sct replay --verify`` recomputes its decisions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

from sct_model import Strategy, strategy
from sensorimotor.experiments.common import (
    NO_PROGRESS,
    EventLog,
    Experiment,
    Progress,
    Results,
    fmt,
    settings_dict,
    spread,
    wilson,
)
from sensorimotor.experiments.parallel import Job, Runner, serial
from sensorimotor.experiments.pusher import (
    CLASS_ORDER,
    PusherSetup,
    PushTally,
    accuracy,
    logged_pusher,
    make_world,
    mastery_step,
)
from sensorimotor.experiments.survival import describe, paired_event_times, time_to_event
from sensorimotor.experiments.training import correct_sides, train_pusher

__all__ = [
    "BaselineSettings",
    "SortingJob",
    "paired_line",
    "paired_with",
    "run_baselines",
    "run_part",
    "run_sorting_jobs",
    "sorting_summary",
    "tune_sorting",
]

NAME = "baselines"
FIXED = ("random", "schema", "count")
TUNED = ("ucb", "qlearning", "sarsa")
EXTRA = ("mixture",)
"""Untuned strategies run only when named (``--strategies schema,mixture``)."""


@dataclass(frozen=True)
class BaselineSettings:
    """Settings of the behaviour baselines (module docstring)."""

    seeds: tuple[int, ...] = tuple(range(10))
    steps: int = 20_000
    eval_steps: int = 5_000
    classes: tuple[int, ...] = (2, 4)
    strategies: tuple[str, ...] = (*FIXED, *TUNED)
    tune_seeds: tuple[int, ...] = (100, 101, 102)
    tune_steps: int = 6_000
    eval_share: float = 0.33
    ucb_grid: tuple[float, ...] = (0.1, 0.5, 1.0)
    td_grid: tuple[str, ...] = ("0.1/0.02", "0.1/0.1", "0.3/0.02", "0.3/0.1")
    gamma: float = 0.9
    h: int = 2
    mastery_window: int = 50
    mastery_share: float = 0.9

    @classmethod
    def quick(cls) -> BaselineSettings:
        return cls(
            seeds=(0, 1),
            steps=1_000,
            eval_steps=400,
            classes=(2,),
            tune_seeds=(100,),
            tune_steps=400,
            ucb_grid=(0.5,),
            td_grid=("0.2/0.1", "0.3/0.02"),
            mastery_window=20,
        )

    def grid(self, name: str) -> list[str]:
        """The strategy names of the tuning grid of ``name`` (one for an untuned one)."""
        if name in FIXED or name in EXTRA:
            return [name]
        if name == "ucb":
            return [strategy(f"ucb:c={c:g},h={self.h}").name for c in self.ucb_grid]
        if name in ("qlearning", "sarsa"):
            out = []
            for pair in self.td_grid:
                alpha, _, epsilon = pair.partition("/")
                spec = f"{name}:alpha={alpha},epsilon={epsilon},gamma={self.gamma:g},h={self.h}"
                out.append(strategy(spec).name)  # as the strategy names itself
            return out
        allowed = ", ".join((*FIXED, *TUNED, *EXTRA))
        raise ValueError(f"strategy {name!r}; allowed: {allowed}")

    def total_steps(self) -> int:
        if self.steps < 1 or not 0 < self.eval_steps <= self.steps:
            raise ValueError("steps must be >= 1 and eval_steps in 1..steps")
        if not 0 < self.eval_share <= 1:
            raise ValueError("eval_share must be in (0, 1]")
        for k in self.classes:
            if not 2 <= k <= len(CLASS_ORDER):
                raise ValueError(f"classes {k}; allowed: 2..{len(CLASS_ORDER)}")
        tuning = sum(len(self.grid(s)) for s in self.strategies if s in TUNED)
        for s in self.strategies:
            for name in self.grid(s):
                strategy(name)  # a bad grid value is refused before anything runs
        return (
            tuning * len(self.tune_seeds) * self.tune_steps
            + len(self.strategies) * len(self.classes) * len(self.seeds) * self.steps
        )


@dataclass(frozen=True)
class SortingJob:
    """One sorting run of the behaviour baselines' protocol (also the planning study's)."""

    run: str
    name: str
    classes: int
    seed: int
    steps: int
    eval_steps: int
    mastery_window: int
    mastery_share: float
    experiment: str = NAME
    """The experiment named in the run event's config."""


def _sorting_run(log: EventLog, job: SortingJob, progress: Progress) -> dict[str, Any]:
    """One run of ``job``, its events to ``log``."""
    setup = PusherSetup(CLASS_ORDER[: job.classes])
    world = make_world(setup)
    chosen: Strategy = strategy(job.name)
    agent = logged_pusher(
        log,
        world,
        run=job.run,
        seed=job.seed,
        histories=(1, 2, 3),
        strategy=chosen,
        config={"experiment": job.experiment, "classes": list(setup.classes)},
    )
    tally = PushTally(correct_sides(world))
    train_pusher(job.steps, job.seed, world=world, agent=agent, on_step=tally)
    agent.end()
    progress(job.steps)
    acc = accuracy(tally.pushes, job.steps - job.eval_steps)
    return {
        "seed": job.seed,
        "run": job.run,
        "strategy": chosen.name,
        "accuracy": acc["share"],
        "pushes": acc["pushes"],
        "correct": acc["correct"],
        "pushes_per_1000": 1000 * acc["pushes"] / job.eval_steps,
        "mastery_step": mastery_step(tally.pushes, job.mastery_window, job.mastery_share),
    }


def run_sorting_jobs(
    jobs: list[SortingJob], log: EventLog, progress: Progress, runner: Runner | None
) -> list[dict[str, Any]]:
    """Every job by ``runner``; their events go to ``log`` in job order."""
    return serial(runner).values([Job(j.run, _sorting_run, (j,)) for j in jobs], log, progress)


def tune_sorting(
    grid: list[str],
    template: SortingJob,
    log: EventLog,
    progress: Progress,
    runner: Runner | None,
    seeds: Sequence[int],
) -> tuple[list[dict[str, Any]], str]:
    """The tuning of one strategy: every setting of ``grid`` on every seed of ``seeds``, as
    ``template`` runs (run ``{experiment}-tune-{setting}-s{seed}``); each setting's summary, and
    the setting of the best mean accuracy (the first on a tie)."""
    jobs = [
        replace(
            template,
            run=f"{template.experiment}-tune-{run_part(name)}-s{seed}",
            name=name,
            seed=seed,
        )
        for name in grid
        for seed in seeds
    ]
    rows = run_sorting_jobs(jobs, log, progress, runner)
    table = [
        {
            "strategy": name,
            **sorting_summary([r for r in rows if r["strategy"] == name], template.steps),
        }
        for name in grid
    ]
    best = max(table, key=lambda r: r["accuracy"]["mean"] or 0.0)
    return table, str(best["strategy"])


def run_part(name: str) -> str:
    """A run-id part for a strategy name (``qlearning:alpha=0.1,...`` -> ``qlearning-a0.1...``)."""
    return name.replace(":", "-").replace(",", "-").replace("=", "")


def sorting_summary(rows: list[dict[str, Any]], steps: int) -> dict[str, Any]:
    """Accuracy, pooled pushes, mastery (censored at ``steps``) and pushes per 1,000 steps."""
    pushes = sum(r["pushes"] for r in rows)
    correct = sum(r["correct"] for r in rows)
    return {
        "accuracy": spread([r["accuracy"] for r in rows]),
        "pooled": {"pushes": pushes, "correct": correct, "wilson95": wilson(correct, pushes)},
        "mastery_step": spread([r["mastery_step"] for r in rows]),
        "mastery": time_to_event(
            [r["mastery_step"] for r in rows], float(steps), horizon=float(steps)
        ),
        "pushes_per_1000": spread([r["pushes_per_1000"] for r in rows]),
    }


def paired_with(
    mine: list[dict[str, Any]], other: list[dict[str, Any]], steps: int
) -> dict[str, Any]:
    """``mine`` against ``other`` over the seeds both ran: the per-seed difference in accuracy
    (a :func:`spread`, its t interval paired) and the steps to mastery compared seed by seed
    (:func:`~sensorimotor.experiments.survival.paired_event_times`, censored at ``steps``)."""
    a = {r["seed"]: r for r in mine}
    b = {r["seed"]: r for r in other}
    seeds = sorted(set(a) & set(b))
    diffs = [
        None
        if a[s]["accuracy"] is None or b[s]["accuracy"] is None
        else a[s]["accuracy"] - b[s]["accuracy"]
        for s in seeds
    ]
    return {
        "seeds": seeds,
        "accuracy": spread(diffs),
        "mastery": paired_event_times(
            {s: a[s]["mastery_step"] for s in seeds},
            {s: b[s]["mastery_step"] for s in seeds},
            limit=float(steps),
        ),
    }


def paired_line(p: dict[str, Any]) -> str:
    """One line of :func:`paired_with`: the accuracy difference and the mastery ratio."""
    m = p["mastery"]
    ci = m["ratio_ci95"]
    return (
        f"accuracy {fmt(p['accuracy'], scale=100, unit=' points')}; steps to mastery "
        f"x{m['ratio']:.3g}"
        + (f" [{ci[0]:.3g}, {ci[1]:.3g}]" if ci else "")
        + f" (never mastered: {m['censored']['mine']} and {m['censored']['other']} of "
        f"{len(m['seeds'])})"
    )


def run_baselines(
    settings: BaselineSettings,
    log: EventLog,
    progress: Progress = NO_PROGRESS,
    runner: Runner | None = None,
) -> Results:
    """Tune the tuned strategies, then run every strategy x classes x seed (module docstring)."""
    tuning: dict[str, list[dict[str, Any]]] = {}
    chosen: dict[str, str] = {}
    for s in settings.strategies:
        grid = settings.grid(s)
        if s not in TUNED:
            chosen[s] = grid[0]
            continue
        template = SortingJob(
            "",
            "",
            2,
            0,
            settings.tune_steps,
            max(1, round(settings.eval_share * settings.tune_steps)),
            settings.mastery_window,
            settings.mastery_share,
        )
        tuning[s], chosen[s] = tune_sorting(
            grid, template, log, progress, runner, settings.tune_seeds
        )
    jobs = [
        SortingJob(
            f"{NAME}-{s}-k{k}-s{seed}",
            chosen[s],
            k,
            seed,
            settings.steps,
            settings.eval_steps,
            settings.mastery_window,
            settings.mastery_share,
        )
        for s in settings.strategies
        for k in settings.classes
        for seed in settings.seeds
    ]
    rows = run_sorting_jobs(jobs, log, progress, runner)
    runs: dict[str, list[dict[str, Any]]] = {}
    table = []
    for s in settings.strategies:
        for k in settings.classes:
            key = f"{s}-k{k}"
            runs[key] = [
                r for r, j in zip(rows, jobs, strict=True) if j.run.startswith(f"{NAME}-{key}-s")
            ]
            table.append(
                {
                    "key": key,
                    "strategy": s,
                    "setting": chosen[s],
                    "classes": k,
                    **sorting_summary(runs[key], settings.steps),
                }
            )
    paired = {
        f"{s}-k{k}": paired_with(runs[f"{s}-k{k}"], runs[f"schema-k{k}"], settings.steps)
        for s in settings.strategies
        if s != "schema" and "schema" in settings.strategies
        for k in settings.classes
    }
    return {
        "experiment": NAME,
        "settings": settings_dict(settings),
        "summary": {"conditions": table, "paired": paired, "chosen": chosen, "tuning": tuning},
        "runs": runs,
        "figure": {"conditions": table},
    }


def headline(res: Results) -> list[tuple[str, str]]:
    rows = []
    for c in res["summary"]["conditions"]:
        rows.append(
            (
                f"{c['strategy']}, {c['classes']} classes",
                f"sorted {fmt(c['accuracy'], scale=100, unit=' %')}; mastery "
                f"{describe(c['mastery'], 'never mastered')}",
            )
        )
    rows += [
        (f"{key} against the schema (paired)", paired_line(p))
        for key, p in res["summary"].get("paired", {}).items()
    ]
    for s, name in res["summary"]["chosen"].items():
        if s in TUNED:
            rows.append((f"{s}: chosen on the grid", name))
    return rows


EXPERIMENT = Experiment(
    NAME,
    BaselineSettings,
    run_baselines,
    headline,
    "behaviour baselines: random, Q-learning, SARSA, UCB against the schema and count",
)

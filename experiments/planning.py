"""Planning on the contingencies (issue 25, item 4): does a planner on the SMC counts beat the
schema and Q-learning with arm state at sorting?

The pusher with 2 (or more) classes, the behaviour baselines' protocol
(:mod:`sensorimotor.experiments.baselines`: the same runs, the same reward rules, histories 1-3,
every decision through the fold, accuracy over the last ``eval_steps`` steps, mastery the first
step at which ``mastery_share`` of the last ``mastery_window`` pushes were correct). The
strategies (``strategies``):

* ``schema``: the decision schema of Fig. 2 (the paper's), untuned;
* ``qlearning`` (only when named): tabular Q-learning on c^2 alone, the behaviour baselines'
  chosen setting (``q_plain``; chosen there on seeds 100-102), untuned here;
* ``qlearning_arm``: Q-learning on (c^h, the action mask), which in the pusher is the arm state
  (``qlearning:...,arm=1``), tuned on ``td_grid`` (alpha/epsilon, gamma ``gamma``);
* ``planner``: :class:`sct_model.planning.ContingencyPlanner`, prioritised sweeping on the
  contingency counts of (c^h, arm state) with the value system's rewards, tuned on
  ``planner_grid`` (gamma/optimism pairs: its discount and the value v0 of the untried, which
  drives its exploration; prior 1, ``sweeps`` backups a step);
* ``planner_deep`` (only when named; ``deep_gamma``, ``deep_optimism``, untuned): the same
  planner with a long horizon, to show what planning several steps ahead does on these counts
  on the reported seeds, whatever the tuning chose.

**Tuning.** The tuned strategies run every setting of their grid on ``tune_seeds`` (disjoint from
``seeds``), ``tune_steps`` steps; the best mean accuracy over the last ``eval_share`` of the steps
is kept (the first on a tie). The reported ``seeds`` are held out from every choice.

**Measured** per run and seed: the share sorted to the correct side; steps to mastery, as survival
(:mod:`sensorimotor.experiments.survival`): a run not mastered within ``steps`` is censored there,
a Kaplan-Meier fit over the seeds gives the median; paired by seed, the differences in accuracy
(:func:`~sensorimotor.experiments.common.paired_differences`) and in steps to mastery capped at
``steps`` (the restricted mean, censored runs counted at ``steps``), and the ratio of the capped
steps (geometric mean over seeds).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sct_model import strategy
from sensorimotor.experiments.baselines import (
    SortingJob,
    run_sorting_jobs,
    sorting_summary,
    tune_sorting,
)
from sensorimotor.experiments.common import (
    NO_PROGRESS,
    EventLog,
    Experiment,
    Progress,
    Results,
    fmt,
    paired_differences,
    settings_dict,
)
from sensorimotor.experiments.parallel import Runner
from sensorimotor.experiments.pusher import CLASS_ORDER
from sensorimotor.experiments.survival import (
    Durations,
    kaplan_meier,
    paired_median_ratio,
    paired_restricted_mean,
)

__all__ = ["PlanningSettings", "run_planning"]

NAME = "planning"
STRATEGIES = ("schema", "qlearning", "qlearning_arm", "planner", "planner_deep")
DEFAULT = ("schema", "qlearning_arm", "planner")
TUNED = ("qlearning_arm", "planner")


@dataclass(frozen=True)
class PlanningSettings:
    """Settings of the planning study (module docstring)."""

    seeds: tuple[int, ...] = tuple(range(10))
    steps: int = 20_000
    eval_steps: int = 5_000
    classes: int = 2
    strategies: tuple[str, ...] = DEFAULT
    tune_seeds: tuple[int, ...] = (100,)
    tune_steps: int = 6_000
    eval_share: float = 0.33
    h: int = 2
    q_plain: str = "qlearning:alpha=0.3,epsilon=0.02,gamma=0.9,h=2"
    td_grid: tuple[str, ...] = ("0.3/0.02", "0.3/0.1")
    gamma: float = 0.9
    planner_grid: tuple[str, ...] = ("0/0", "0.5/0", "0.9/0", "0.9/1", "0.9/10")
    deep_gamma: float = 0.9
    deep_optimism: float = 0.0
    sweeps: int = 10
    mastery_window: int = 50
    mastery_share: float = 0.9

    def grid(self, name: str) -> list[str]:
        """The strategy names of the grid of ``name`` (one for an untuned one)."""
        if name == "schema":
            return ["schema"]
        if name == "qlearning":
            return [strategy(self.q_plain).name]
        if name == "qlearning_arm":
            out = []
            for pair in self.td_grid:
                alpha, _, epsilon = pair.partition("/")
                spec = f"qlearning:alpha={alpha},epsilon={epsilon},gamma={self.gamma:g}"
                out.append(strategy(f"{spec},h={self.h},arm=1").name)
            return out
        if name in ("planner", "planner_deep"):
            deep = f"{self.deep_gamma:g}/{self.deep_optimism:g}"
            pairs = self.planner_grid if name == "planner" else (deep,)
            out = []
            for pair in pairs:
                gamma, _, optimism = pair.partition("/")
                spec = f"planner:arm=1,gamma={gamma},h={self.h},optimism={optimism or 0}"
                out.append(strategy(f"{spec},sweeps={self.sweeps}").name)
            return out
        raise ValueError(f"strategy {name!r}; allowed: {', '.join(STRATEGIES)}")

    @classmethod
    def quick(cls) -> PlanningSettings:
        return cls(
            seeds=(0, 1),
            steps=1_500,
            eval_steps=600,
            tune_seeds=(100,),
            tune_steps=400,
            td_grid=("0.3/0.02",),
            planner_grid=("0/0", "0.9/1"),
            mastery_window=20,
        )

    def total_steps(self) -> int:
        if self.steps < 1 or not 0 < self.eval_steps <= self.steps:
            raise ValueError("steps must be >= 1 and eval_steps in 1..steps")
        if not 0 < self.eval_share <= 1:
            raise ValueError("eval_share must be in (0, 1]")
        if not 2 <= self.classes <= len(CLASS_ORDER):
            raise ValueError(f"classes {self.classes}; allowed: 2..{len(CLASS_ORDER)}")
        if "schema" not in self.strategies:
            raise ValueError("strategies must include schema (the paired comparisons' anchor)")
        for s in self.strategies:
            self.grid(s)  # a bad name or grid value is refused before anything runs
        tuning = sum(len(self.grid(s)) for s in self.strategies if s in TUNED)
        return (
            tuning * len(self.tune_seeds) * self.tune_steps
            + len(self.strategies) * len(self.seeds) * self.steps
        )


def _job(
    run: str, name: str, classes: int, seed: int, steps: int, evals: int, s: Any
) -> SortingJob:
    return SortingJob(
        run, name, classes, seed, steps, evals, s.mastery_window, s.mastery_share, NAME
    )


def _durations(rows: list[dict[str, Any]], steps: int) -> dict[int, Durations]:
    """Per seed, its run's steps to mastery (censored at ``steps`` when never mastered)."""
    out = {}
    for r in rows:
        m = r["mastery_step"]
        out[r["seed"]] = Durations.of([(float(steps if m is None else m), m is not None)])
    return out


def run_planning(
    settings: PlanningSettings,
    log: EventLog,
    progress: Progress = NO_PROGRESS,
    runner: Runner | None = None,
) -> Results:
    """Tune, then run every strategy x seed; compare paired by seed (module docstring)."""
    tuning: dict[str, list[dict[str, Any]]] = {}
    chosen: dict[str, str] = {}
    s = settings
    for name in s.strategies:
        grid = s.grid(name)
        if name not in TUNED:
            chosen[name] = grid[0]
            continue
        evals = max(1, round(s.eval_share * s.tune_steps))
        template = _job("", "", s.classes, 0, s.tune_steps, evals, s)
        tuning[name], chosen[name] = tune_sorting(
            grid, template, log, progress, runner, s.tune_seeds
        )
    jobs = [
        _job(f"{NAME}-{name}-s{seed}", chosen[name], s.classes, seed, s.steps, s.eval_steps, s)
        for name in s.strategies
        for seed in s.seeds
    ]
    rows = run_sorting_jobs(jobs, log, progress, runner)
    runs = {
        name: [r for r, j in zip(rows, jobs, strict=True) if j.run.startswith(f"{NAME}-{name}-s")]
        for name in s.strategies
    }
    table = []
    for name in s.strategies:
        fit = kaplan_meier(_merged(_durations(runs[name], s.steps)), horizon=s.steps)
        table.append(
            {
                "strategy": name,
                "setting": chosen[name],
                **sorting_summary(runs[name], s.steps),
                "mastery": fit.as_dict(),
            }
        )
    accuracy = {name: [r["accuracy"] or 0.0 for r in runs[name]] for name in s.strategies}
    others = [n for n in s.strategies if n != "schema"]
    paired: dict[str, Any] = {}
    for mine in others:
        rest = [n for n in s.strategies if n != mine]
        diffs, best = paired_differences(accuracy, mine, rest)
        mastery = _durations(runs[mine], s.steps)
        paired[mine] = {
            "accuracy": diffs,
            "best_other": best,
            "mastery_difference": {
                o: paired_restricted_mean(mastery, _durations(runs[o], s.steps), horizon=s.steps)
                for o in rest
            },
            "mastery_ratio": {
                o: paired_median_ratio(mastery, _durations(runs[o], s.steps), horizon=s.steps)
                for o in rest
            },
        }
    by_mean = sorted(table, key=lambda r: -(r["accuracy"]["mean"] or 0.0))
    return {
        "experiment": NAME,
        "settings": settings_dict(settings),
        "summary": {
            "conditions": table,
            "chosen": chosen,
            "tuning": tuning,
            "paired": paired,
            "best": by_mean[0]["strategy"],
        },
        "runs": runs,
        "figure": {"conditions": table},
    }


def _merged(per_seed: dict[int, Durations]) -> Durations:
    out = Durations.of([])
    for seed in sorted(per_seed):
        out = out + per_seed[seed]
    return out


def headline(res: Results) -> list[tuple[str, str]]:
    rows = []
    for c in res["summary"]["conditions"]:
        m = c["mastery"]
        median = "not reached" if m["median"] is None else f"{m['median']:,.0f}"
        rows.append(
            (
                f"{c['strategy']} ({c['setting']})",
                f"sorted {fmt(c['accuracy'], scale=100, unit=' %')}; mastery median {median} "
                f"({m['censored']} of {m['n']} never)",
            )
        )
    for mine, p in res["summary"]["paired"].items():
        for other, d in p["accuracy"].items():
            if other != "best":
                rows.append((f"{mine} - {other}, paired", fmt(d, scale=100, unit=" points")))
    rows.append(("best by mean accuracy", res["summary"]["best"]))
    return rows


EXPERIMENT = Experiment(
    NAME,
    PlanningSettings,
    run_planning,
    headline,
    "planning on the contingencies: a planner on the SMC counts against Q-learning with arm state",
)

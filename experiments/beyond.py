"""Beyond the paper (IV-B): sorting accuracy, robustness, more classes, longer histories,
and an exploration strategy that need not try everything first.

Every condition is ``len(seeds)`` runs of the pusher for ``steps`` steps, each followed by the
recognition test of :mod:`sensorimotor.experiments.fig5` (``presentations`` presentations of
10 steps, every class of the run). A condition is a strategy (``schema``: the decision schema
of Fig. 2; ``count``: :class:`sct_model.exploration.CountBasedExploration`), a number of object
classes (the first k of :data:`~sensorimotor.experiments.pusher.CLASS_ORDER`, sides alternating,
see :mod:`sensorimotor.experiments.pusher`), history lengths, placement jitter and slip scale.
The studies:

* ``sorting``: every strategy x ``classes`` (2..5), histories 1-3, the default world.
* ``histories``: every strategy x ``long_classes`` with ``long_histories`` (1..6).
* ``jitter`` and ``slip``: ``sweep_strategies`` x ``sweep_classes`` classes over
  ``jitters`` (cm) and ``slips`` (x the default slip).

Measured per run: ``accuracy``, the share of the pushes in the last ``eval_steps`` steps that
went to the correct side (a pooled Wilson interval and the spread over seeds, a t interval,
are given per condition); ``mastery_step``, the first step at which ``mastery_share`` of the
last ``mastery_window`` pushes were correct (None: never within ``steps``); pushes per 1,000
steps in the evaluation window; recognition accuracy per h at the end of a presentation (chance
is 1/k). Per condition ``mastery`` is the Kaplan-Meier summary of the steps to mastery over the
seeds, a run that never got there censored at ``steps`` (counted, not dropped:
:mod:`sensorimotor.experiments.survival`); ``summary.paired`` compares every condition with the
schema's condition of the same classes, histories, jitter and slip, seed by seed (the seeds are
shared): the difference in accuracy and the ratio and difference of the steps to mastery.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from sct_model import Strategy
from sct_model.exploration import CountBasedExploration
from sensorimotor.experiments import pusher
from sensorimotor.experiments.baselines import paired_line, paired_with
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
from sensorimotor.experiments.fig5 import recognition_test, score_presentations
from sensorimotor.experiments.parallel import Job, Runner, serial
from sensorimotor.experiments.survival import describe, time_to_event
from sensorimotor.experiments.training import correct_sides, train_pusher

__all__ = ["BeyondSettings", "Condition", "run_beyond"]

NAME = "beyond"
STRATEGY_NAMES = ("schema", "count")


@dataclass(frozen=True)
class Condition:
    """One cell of a study: strategy, classes, histories, jitter (cm), slip scale."""

    study: str
    strategy: str
    classes: int
    histories: tuple[int, ...]
    jitter: float
    slip: float

    @property
    def key(self) -> str:
        hs = f"{min(self.histories)}-{max(self.histories)}"
        return f"{self.strategy}-k{self.classes}-h{hs}-j{self.jitter:g}-s{self.slip:g}"

    def setup(self) -> pusher.PusherSetup:
        return pusher.PusherSetup(pusher.CLASS_ORDER[: self.classes], self.jitter, self.slip)


@dataclass(frozen=True)
class BeyondSettings:
    """Settings of the studies beyond the paper (module docstring)."""

    seeds: tuple[int, ...] = tuple(range(10))
    steps: int = 40_000
    eval_steps: int = 10_000
    strategies: tuple[str, ...] = STRATEGY_NAMES
    classes: tuple[int, ...] = (2, 3, 4, 5)
    long_classes: tuple[int, ...] = (2, 4)
    long_histories: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    sweep_strategies: tuple[str, ...] = STRATEGY_NAMES
    sweep_classes: int = 2
    jitters: tuple[float, ...] = (0.0, 1.5, 3.0, 4.5)
    slips: tuple[float, ...] = (0.0, 1.0, 2.0, 4.0)
    presentations: int = 50
    mastery_window: int = 50
    mastery_share: float = 0.9
    bonus: float = 0.3
    prior: float = 2.0
    studies: tuple[str, ...] = ("sorting", "histories", "jitter", "slip")

    @classmethod
    def quick(cls) -> BeyondSettings:
        return cls(
            seeds=(0,),
            steps=3_000,
            eval_steps=1_500,
            strategies=("schema", "count"),
            classes=(2,),
            long_classes=(2,),
            long_histories=(1, 2, 3, 4),
            sweep_strategies=("count",),
            jitters=(0.0, 4.5),
            slips=(4.0,),
            presentations=10,
            mastery_window=20,
        )

    def conditions(self) -> list[Condition]:
        """Every distinct condition of the studies chosen, in study order."""
        base = (1, 2, 3)
        out: list[Condition] = []

        def add(cond: Condition) -> None:
            if all(cond.key != c.key for c in out):
                out.append(cond)

        for study in self.studies:
            for cond in self._study(study, base):
                add(cond)
        return out

    def study_keys(self) -> dict[str, list[str]]:
        """The condition keys of every study (a condition may belong to several)."""
        return {
            study: list(dict.fromkeys(c.key for c in self._study(study, (1, 2, 3))))
            for study in self.studies
        }

    def _study(self, study: str, base: tuple[int, ...]) -> Iterator[Condition]:
        if study == "sorting":
            for s in self.strategies:
                for k in self.classes:
                    yield Condition(study, s, k, base, 1.5, 1.0)
        elif study == "histories":
            for s in self.strategies:
                for k in self.long_classes:
                    yield Condition(study, s, k, self.long_histories, 1.5, 1.0)
        elif study == "jitter":
            for s in self.sweep_strategies:
                for j in self.jitters:
                    yield Condition(study, s, self.sweep_classes, base, j, 1.0)
        elif study == "slip":
            for s in self.sweep_strategies:
                for x in self.slips:
                    yield Condition(study, s, self.sweep_classes, base, 1.5, x)
        else:
            allowed = "sorting, histories, jitter, slip"
            raise ValueError(f"study {study!r}; allowed: {allowed}")

    def total_steps(self) -> int:
        per = self.steps + self.presentations * 10
        return len(self.conditions()) * len(self.seeds) * per


def _strategy(name: str, settings: BeyondSettings) -> Strategy | None:
    if name == "schema":
        return None
    if name == "count":
        return CountBasedExploration(settings.bonus, settings.prior)
    raise ValueError(f"strategy {name!r}; allowed: {', '.join(STRATEGY_NAMES)}")


def _one_run(
    log: EventLog, settings: BeyondSettings, cond: Condition, seed: int, progress: Progress
) -> dict[str, Any]:
    setup = cond.setup()
    world = pusher.make_world(setup)
    agent = pusher.logged_pusher(
        log,
        world,
        run=f"{NAME}-{cond.key}-s{seed}",
        seed=seed,
        histories=cond.histories,
        strategy=_strategy(cond.strategy, settings),
        config={"experiment": NAME, "condition": cond.key, "classes": list(setup.classes)},
    )
    tally = pusher.PushTally(correct_sides(world))
    step = pusher.counted(tally, progress)
    figures = train_pusher(settings.steps, seed, world=world, agent=agent, on_step=step)
    step.finish()
    since = settings.steps - settings.eval_steps
    acc = pusher.accuracy(tally.pushes, since)
    test = recognition_test(
        agent,
        world,
        seed=seed,
        presentations=settings.presentations,
        presentation_steps=10,
        classes=setup.classes,
        progress=progress,
    )
    agent.end()
    scores = score_presentations(test, cond.histories)
    return {
        "seed": seed,
        "run": agent.run_id,
        "accuracy": acc["share"],
        "pushes": acc["pushes"],
        "correct": acc["correct"],
        "per_class": acc["per_class"],
        "pushes_per_1000": 1000 * acc["pushes"] / settings.eval_steps,
        "mastery_step": pusher.mastery_step(
            tally.pushes, settings.mastery_window, settings.mastery_share
        ),
        "exploitation_start": figures["exploitation_start"],
        "recognition": {h: s["accuracy"] for h, s in scores.items()},
        "smcs": {str(h): agent.model.n_smcs(h) for h in agent.model.histories},
    }


def _condition_summary(cond: Condition, runs: list[dict[str, Any]], steps: int) -> dict[str, Any]:
    pushes = sum(r["pushes"] for r in runs)
    correct = sum(r["correct"] for r in runs)
    hs = [str(h) for h in cond.histories]
    return {
        "key": cond.key,
        "study": cond.study,
        "strategy": cond.strategy,
        "classes": cond.classes,
        "histories": list(cond.histories),
        "jitter_cm": cond.jitter,
        "slip_scale": cond.slip,
        "accuracy": spread([r["accuracy"] for r in runs]),
        "pooled": {
            "pushes": pushes,
            "correct": correct,
            "share": correct / pushes if pushes else None,
            "wilson95": wilson(correct, pushes),
        },
        "pushes_per_1000": spread([r["pushes_per_1000"] for r in runs]),
        "mastery_step": spread([r["mastery_step"] for r in runs]),
        "mastery": time_to_event(
            [r["mastery_step"] for r in runs], float(steps), horizon=float(steps)
        ),
        "recognition": {h: spread([r["recognition"][h] for r in runs]) for h in hs},
        "chance": 1.0 / cond.classes,
    }


def run_beyond(
    settings: BeyondSettings,
    log: EventLog,
    progress: Progress = NO_PROGRESS,
    runner: Runner | None = None,
) -> Results:
    """Run every condition for every seed; per condition the numbers with their spread."""
    conditions = settings.conditions()
    table = []
    runs: dict[str, list[dict[str, Any]]] = {}
    jobs = [
        Job(f"{NAME}-{cond.key}-s{s}", _one_run, (settings, cond, s))
        for cond in conditions
        for s in settings.seeds
    ]
    done = iter(serial(runner).values(jobs, log, progress))
    for cond in conditions:
        runs[cond.key] = [next(done) for _ in settings.seeds]
        table.append(_condition_summary(cond, runs[cond.key], settings.steps))
    studies = settings.study_keys()
    by_key = {c.key: c for c in conditions}
    paired = {}
    for cond in conditions:
        base = Condition(cond.study, "schema", cond.classes, cond.histories, cond.jitter, cond.slip)
        if cond.strategy != "schema" and base.key in by_key:
            paired[cond.key] = {
                "against": base.key,
                **paired_with(runs[cond.key], runs[base.key], settings.steps),
            }
    return {
        "experiment": NAME,
        "settings": settings_dict(settings),
        "summary": {"conditions": table, "studies": studies, "paired": paired},
        "runs": runs,
        "figure": {"conditions": table, "studies": studies},
    }


def headline(res: Results) -> list[tuple[str, str]]:
    rows = []
    for c in res["summary"]["conditions"]:
        best = max(c["recognition"], key=int)
        rows.append(
            (
                c["key"],
                f"sorted {fmt(c['accuracy'], scale=100, unit=' %')}; mastery "
                f"{describe(c['mastery'], 'never mastered')}; recognised (h={best}) "
                f"{fmt(c['recognition'][best], scale=100, unit=' %', digits=0)}",
            )
        )
    rows += [
        (f"{key} against {p['against']} (paired)", paired_line(p))
        for key, p in res["summary"].get("paired", {}).items()
    ]
    return rows


EXPERIMENT = Experiment(
    NAME, BeyondSettings, run_beyond, headline, "beyond the paper: accuracy, robustness, scaling"
)

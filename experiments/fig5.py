"""Fig. 5: recognising the object by the SMCs it exercises (Maye & Engel, ICRA 2011, III-B-2).

Per seed: a learning phase (the operant conditioning of Fig. 6 for ``learn_steps`` steps, every
step labelled with the object in front, so each object gets its own SMC set p_o^h), then a
test: a new episode in which the simulated experimenter presents the objects at random,
``presentations`` times ``presentation_steps`` steps (10 in the paper), each presentation an
object other than the one before (with two classes: swapped every 10 steps). The robot goes on
choosing by the decision schema. Its belief (``SMCModel.belief_values``: per h, the softmax over
objects of the log-likelihood of its last 10 steps under each p_o^h, :mod:`sct_model.belief`)
is read after every step.

**The truth is kept out of the SMC sets during the test**: the test's observations carry no
object label (they count into the union, which the robot evaluates, not into any p_o), so the
belief at a step rests on the learning phase and never on labels of the test itself. The
presented object is logged as a phase event ``present:<label>`` (the ground truth for
scoring). An object pushed away (or lost from sight) during a presentation is replaced by the
experimenter with one of the presented class.

**Numbers**, per h, over all presentations of all seeds: ``accuracy``, the share of
presentations whose presented object has the strictly largest belief at their last step;
``accuracy_by_step[k]``, the same k steps after the swap; ``belief_by_step[k]``, the mean
belief in the presented object k steps after the swap; ``latency``, the steps to recognition
as survival (:mod:`sensorimotor.experiments.survival`): a presentation is recognised at the
first step from which the presented object keeps the largest belief to its end, and one not
recognised at its end is censored at its length (counted under ``censored``, never dropped);
the Kaplan-Meier median with its 95 % interval and the restricted mean up to the presentation's
length, per seed and pooled, and ``paired``, each h against h = 1 over the seeds (the ratio of
the medians and the difference of the restricted means, seed by seed);
``decisive_share``, the share of steps at which one object has a belief of at least 0.95, and
``decisive_correct_share``, the share of the steps with the presented object ahead at which its
belief is at least 0.95 (how *sustained* a correct belief is: the paper's reading of Fig. 5).
The first presentation of each seed follows the episode's start (no context yet) and is left
out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sensorimotor.adapters.sim.pusher import PusherWorld
from sensorimotor.experiments.common import (
    NO_PROGRESS,
    EventLog,
    Experiment,
    KeptEvents,
    Progress,
    Results,
    TestPhase,
    fmt,
    settings_dict,
    spread,
)
from sensorimotor.experiments.parallel import Job, Runner, serial
from sensorimotor.experiments.pusher import PusherSetup, logged_pusher, make_world
from sensorimotor.experiments.survival import (
    Durations,
    describe,
    kaplan_meier,
    paired_median_ratio,
    paired_restricted_mean,
)
from sensorimotor.experiments.training import StepRecord, train_pusher
from sensorimotor.services.driver import Hook, Step
from sensorimotor.services.inprocess import InProcessBrain

__all__ = ["Fig5Settings", "recognition_test", "run_fig5", "score_presentations"]

NAME = "fig5"
TEST_STREAM = 5


@dataclass(frozen=True)
class Fig5Settings:
    """Settings of the recognition experiment (module docstring)."""

    seeds: tuple[int, ...] = tuple(range(10))
    learn_steps: int = 40_000
    presentations: int = 100
    presentation_steps: int = 10
    histories: tuple[int, ...] = (1, 2, 3)
    figure_seed: int | None = None
    figure_presentations: int = 6
    verify: bool = False

    @classmethod
    def quick(cls) -> Fig5Settings:
        return cls(seeds=(0,), learn_steps=4_000, presentations=20)

    def total_steps(self) -> int:
        return len(self.seeds) * (self.learn_steps + self.presentations * self.presentation_steps)


class _Presentations(Hook):
    """The experimenter of the test: a new object every ``steps`` steps (each another than
    the one before), kept in front; the belief per h after every step."""

    def __init__(
        self,
        agent: InProcessBrain,
        world: PusherWorld,
        rng: np.random.Generator,
        label: str,
        classes: Sequence[str],
        steps: int,
        progress: Progress,
    ) -> None:
        self.agent, self.world, self.rng, self.label = agent, world, rng, label
        self.classes, self.steps, self.progress = classes, steps, progress
        self.out: list[dict[str, Any]] = []

    def deciding(self, t: int) -> None:
        if t % self.steps:
            return
        if t > 0:
            others = [c for c in self.classes if c != self.label]
            self.label = str(others[int(self.rng.integers(len(others)))])
            self.world.place_object(self.label)
        self.agent.phase(f"present:{self.label}")
        histories = self.agent.model.histories
        self.out.append({"label": self.label, "belief": {str(h): [] for h in histories}})

    def observed(self, step: Step) -> None:
        placed = step.info["placed"]
        if placed is not None and placed != self.label:
            self.world.place_object(self.label)  # the experimenter keeps presenting this class
        model = self.agent.model
        beliefs = self.out[-1]["belief"]
        for h in model.histories:
            beliefs[str(h)].append(model.belief_values(h))
        if step.t % self.steps == 0:
            self.progress(self.steps)


def recognition_test(
    agent: InProcessBrain,
    world: PusherWorld,
    *,
    seed: int,
    presentations: int,
    presentation_steps: int,
    classes: Sequence[str],
    progress: Progress = NO_PROGRESS,
) -> list[dict[str, Any]]:
    """The test of the module docstring; per presentation its label and the belief per step
    (``belief[h]``: one dict per step, object -> belief)."""
    phase = TestPhase(agent, seed, TEST_STREAM, classes)
    test = _Presentations(
        agent, world, phase.rng, phase.label, classes, presentation_steps, progress
    )
    phase.drive(world, presentations * presentation_steps, test)
    return test.out


def _recognised(belief: dict[str, float], label: str) -> bool:
    mine = belief.get(label, 0.0)
    return all(mine > v for other, v in belief.items() if other != label)


def score_presentations(
    presentations: Sequence[dict[str, Any]], histories: Sequence[int], skip_first: bool = True
) -> dict[str, Any]:
    """Accuracy, accuracy by step and steps to recognition per h (module docstring)."""
    chosen = presentations[1:] if skip_first else presentations
    out: dict[str, Any] = {}
    for h in histories:
        key = str(h)
        hits = [[_recognised(b, p["label"]) for b in p["belief"][key]] for p in chosen]
        if not hits:
            out[key] = {"accuracy": None, "accuracy_by_step": [], "durations": []}
            continue
        by_step = np.mean(np.array(hits, dtype=np.float64), axis=0)
        mine = np.array([[b.get(p["label"], 0.0) for b in p["belief"][key]] for p in chosen])
        top = np.array([[max(b.values()) for b in p["belief"][key]] for p in chosen])
        durations: list[tuple[int, bool]] = []  # (steps, recognised); else censored there
        for row in hits:
            if not row[-1]:
                durations.append((len(row), False))
                continue
            k = len(row)
            while k > 0 and row[k - 1]:
                k -= 1
            durations.append((k + 1, True))
        out[key] = {
            "presentations": len(hits),
            "accuracy": float(by_step[-1]),
            "accuracy_by_step": [round(float(x), 4) for x in by_step],
            "belief_by_step": [round(float(x), 4) for x in mine.mean(axis=0)],
            "decisive_share": float((top >= 0.95).mean()),
            "decisive_correct_share": float(
                ((mine >= 0.95) & np.array(hits, dtype=bool)).sum() / max(1, np.sum(hits))
            ),
            "not_recognised": sum(not seen for _, seen in durations),
            "durations": durations,
        }
    return out


def _one_seed(
    log: EventLog, settings: Fig5Settings, seed: int, progress: Progress
) -> dict[str, Any]:
    setup = PusherSetup()
    world = make_world(setup)
    kept = KeptEvents(log, settings.verify)
    agent = logged_pusher(
        log, world, run=f"{NAME}-s{seed}", seed=seed, histories=settings.histories,
        config={"experiment": NAME},
    )  # fmt: skip
    done = 0

    def step(_record: StepRecord) -> None:
        nonlocal done
        done += 1
        if done % 1000 == 0:
            progress(1000)

    train_pusher(settings.learn_steps, seed, world=world, agent=agent, on_step=step)
    progress(done % 1000)
    test = recognition_test(
        agent,
        world,
        seed=seed,
        presentations=settings.presentations,
        presentation_steps=settings.presentation_steps,
        classes=setup.classes,
        progress=progress,
    )
    agent.end()
    verify = kept.verify_share(agent)
    scores = score_presentations(test, settings.histories)
    return {
        "seed": seed,
        "run": agent.run_id,
        "scores": scores,
        "presentations": test,
        "smcs_per_object": {
            label: {str(h): agent.model.n_smcs(h, label) for h in agent.model.histories}
            for label in agent.model.object_labels
        },
        "verify_share": verify,
    }


def _durations(score: dict[str, Any]) -> Durations:
    return Durations.of(score["durations"])


def summarize_recognition(
    runs: Sequence[dict[str, Any]], histories: Sequence[int], presentation_steps: int
) -> dict[str, Any]:
    """Pooled over the runs' presentations, the spread of the per-seed accuracies, the latency
    per seed and pooled (Kaplan-Meier, the never-recognised censored), and each h against the
    first, paired by seed."""
    pooled = score_presentations(
        [p for r in runs for p in r["presentations"][1:]], histories, skip_first=False
    )
    horizon = float(presentation_steps)
    for h in histories:
        key = str(h)
        pooled[key]["accuracy_per_seed"] = spread([r["scores"][key]["accuracy"] for r in runs])
        for r in runs:
            fit = kaplan_meier(_durations(r["scores"][key]), horizon=horizon)
            r["scores"][key]["latency"] = {k: v for k, v in fit.as_dict().items() if k != "curve"}
        pooled[key]["latency"] = kaplan_meier(_durations(pooled[key]), horizon=horizon).as_dict()
        pooled[key]["latency_per_seed"] = {
            "median": spread([r["scores"][key]["latency"]["median"] for r in runs]),
            "restricted_mean": spread(
                [r["scores"][key]["latency"]["restricted_mean"] for r in runs]
            ),
            "censored_share": spread(
                [r["scores"][key]["not_recognised"] / r["scores"][key]["presentations"]
                 for r in runs]
            ),
        }  # fmt: skip
        pooled[key].pop("durations", None)
    first = str(histories[0])
    by_seed = {
        key: {r["seed"]: _durations(r["scores"][key]) for r in runs} for key in map(str, histories)
    }
    pooled["paired"] = {
        f"{key}-{first}": {
            "median_ratio": paired_median_ratio(by_seed[key], by_seed[first], horizon=horizon),
            "restricted_mean_difference": paired_restricted_mean(
                by_seed[key], by_seed[first], horizon=horizon
            ),
        }
        for key in map(str, histories[1:])
    }
    return pooled


def run_fig5(
    settings: Fig5Settings,
    log: EventLog,
    progress: Progress = NO_PROGRESS,
    runner: Runner | None = None,
) -> Results:
    """Run the recognition experiment for every seed; the numbers and the figure data."""
    jobs = [Job(f"{NAME}-s{seed}", _one_seed, (settings, seed)) for seed in settings.seeds]
    runs = serial(runner).values(jobs, log, progress)
    summary = summarize_recognition(runs, settings.histories, settings.presentation_steps)
    shown = settings.figure_seed if settings.figure_seed is not None else settings.seeds[0]
    fig = next(r for r in runs if r["seed"] == shown)
    n_fig = settings.figure_presentations
    figure = {
        "seed": shown,
        "presentation_steps": settings.presentation_steps,
        "labels": sorted({p["label"] for p in fig["presentations"]}),
        "presentations": fig["presentations"][1 : 1 + n_fig],
        "accuracy_by_step": {
            str(h): summary[str(h)]["accuracy_by_step"] for h in settings.histories
        },
    }
    for r in runs:
        r.pop("presentations")
        for score in r["scores"].values():
            score.pop("durations", None)
    summary["verify_share"] = spread([r["verify_share"] for r in runs])
    return {
        "experiment": NAME,
        "settings": settings_dict(settings),
        "summary": summary,
        "runs": runs,
        "figure": figure,
    }


def headline(res: Results) -> list[tuple[str, str]]:
    s = res["summary"]
    rows = []
    for h in res["settings"]["histories"]:
        v = s[str(h)]
        rows += [
            (
                f"h={h}: recognised after 10 steps",
                fmt(v["accuracy_per_seed"], scale=100, unit=" %"),
            ),
            (
                f"h={h}: steps to recognition (Kaplan-Meier)",
                describe(v["latency"], "never recognised"),
            ),
            (
                f"h={h}: correct and sure (belief >= 0.95)",
                f"{100 * v['decisive_correct_share']:.1f} % of the steps it is ahead",
            ),
        ]
    return rows


EXPERIMENT = Experiment(
    NAME, Fig5Settings, run_fig5, headline, "recognition: belief per object after swaps"
)

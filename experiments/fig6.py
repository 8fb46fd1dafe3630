"""Fig. 6: operant conditioning of the pusher (Maye & Engel, ICRA 2011, section III-B-3).

One run per seed (the paper's can and box, the decision schema of Fig. 2, histories 1-3,
``steps`` steps) through :func:`~sensorimotor.experiments.training.train_pusher`, every step logged.

* **Fig. 6** (``figure.runs``): per class and window of ``window`` steps, the most rewards in
  a row with that class in front ("maximum number of consecutive episodes of pushing the
  current object in a specific direction"; a run is broken by any unrewarded step or a change
  of class).
* **The exploration phase per class** (``summary.class_steps_to_exploitation``): the steps with
  that class in front until at least half of the last 1,000 decisions with it were taken for
  reward (the schema's switch from exploring to exploiting, II-C); the paper: about 3,000
  for the box and 11,000 for the can. ``exploitation_start``: the same moment in steps of
  the run.
* **Runs of rewards** before and after that moment (``summary.reward_runs``): the median over
  windows of the longest run, per class (the paper: "about 5 times in sequence" while
  learning, "increases drastically" once exploiting).
* **The share of possible SMCs** (``summary.smc_share``): distinct h=3 SMCs observed at the end,
  over two counts of the possible ones: the paper's 5^4 x 8^3 (= 320,000, the number of
  possible h=3 contexts c^3 = s(t..t-3), a(t-1..t-3)) and the model's 5^5 x 8^4 (=
  12,800,000, contexts times a(t) times s(t+1)); and the distinct h=3 contexts over 5^4 x 8^3.
  The paper: about 0.05 %.
* **Times as survival** (``summary.survival``, ``summary.mastery``): the same times with the
  runs that never got there censored at their end (Kaplan-Meier,
  :mod:`sensorimotor.experiments.survival`), not left out; ``mastery`` is the first step at
  which 90 % of the last 50 pushes were correct.
* **The can/box ratio** (``summary.can_box_ratio``): per seed the can's steps until exploiting
  over the box's, the mean over ``held_out`` seeds (those not in ``tuned_on``, the seeds on
  which a setting of the run was chosen) apart from the mean over the ``tuning`` seeds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sensorimotor.experiments.common import (
    NO_PROGRESS,
    EventLog,
    Experiment,
    KeptEvents,
    Progress,
    Results,
    fmt,
    settings_dict,
    spread,
)
from sensorimotor.experiments.parallel import Job, Runner, serial
from sensorimotor.experiments.pusher import (
    PusherSetup,
    PushTally,
    accuracy,
    counted,
    logged_pusher,
    make_world,
    mastery_step,
)
from sensorimotor.experiments.survival import describe, time_to_event
from sensorimotor.experiments.training import correct_sides, train_pusher

__all__ = ["Fig6Settings", "held_out", "run_fig6"]

NAME = "fig6"
PAPER_POSSIBLE = 5**4 * 8**3
"""The paper's count of possible h=3 SMCs (IV-B)."""


@dataclass(frozen=True)
class Fig6Settings:
    """Settings of the operant-conditioning experiment (module docstring)."""

    seeds: tuple[int, ...] = tuple(range(10))
    steps: int = 60_000
    window: int = 500
    histories: tuple[int, ...] = (1, 2, 3)
    verify: bool = True
    """Refold each run with decision checking (``sct replay --verify`` in process)."""
    tuned_on: tuple[int, ...] = ()
    """Seeds on which a setting of the run was chosen: reported apart from the held-out ones."""

    @classmethod
    def quick(cls) -> Fig6Settings:
        return cls(seeds=(0,), steps=4_000, window=500)

    def total_steps(self) -> int:
        return len(self.seeds) * self.steps


def _runs_by_class(windows: list[dict[str, Any]], labels: list[str]) -> dict[str, list[int]]:
    return {
        label: [int(w["longest_reward_run_by_class"].get(label, 0)) for w in windows]
        for label in labels
    }


def _phase_runs(
    windows: list[dict[str, Any]], series: list[int], start: int | None
) -> dict[str, float | None]:
    ends = [w["end"] for w in windows]
    before = [n for n, end in zip(series, ends, strict=True) if start is None or end <= start]
    after = [n for n, end in zip(series, ends, strict=True) if start is not None and end > start]
    return {
        "before": float(np.median(before)) if before else None,
        "after": float(np.median(after)) if after else None,
        "max_before": float(max(before)) if before else None,
        "max_after": float(max(after)) if after else None,
    }


def _one_seed(
    log: EventLog, settings: Fig6Settings, seed: int, progress: Progress
) -> dict[str, Any]:
    world = make_world(PusherSetup())
    kept = KeptEvents(log, settings.verify)
    agent = logged_pusher(
        log, world, run=f"{NAME}-s{seed}", seed=seed, histories=settings.histories,
        config={"experiment": NAME},
    )  # fmt: skip
    tally = PushTally(correct_sides(world))
    step = counted(tally, progress)
    figures = train_pusher(
        settings.steps, seed, world=world, agent=agent, window=settings.window, on_step=step
    )
    step.finish()
    agent.end()
    verify = kept.verify_share(agent)
    model = agent.model
    labels = list(figures["correct_side"])
    series = _runs_by_class(figures["windows"], labels)
    starts = figures["exploitation_start"]
    h3 = 3 if 3 in model.histories else max(model.histories)
    smcs = model.n_smcs(h3)
    contexts = model.n_contexts(h3)
    exploit = figures["exploitation"]["start"]
    return {
        "seed": seed,
        "run": agent.run_id,
        "exploitation_start": starts,
        "class_steps_to_exploitation": figures["class_steps_to_exploitation"],
        "class_steps": figures["class_steps"],
        "steps": figures["steps"],
        "exploitation": figures["exploitation"],
        "reward_runs": {
            label: _phase_runs(figures["windows"], series[label], starts.get(label))
            for label in labels
        },
        "longest_reward_run_by_class": series,
        "window_ends": [w["end"] for w in figures["windows"]],
        "accuracy_last_10000": accuracy(tally.pushes, settings.steps - 10_000),
        "accuracy_after_exploitation": accuracy(tally.pushes, exploit) if exploit else None,
        "mastery_step": mastery_step(tally.pushes),
        "smcs": {str(h): model.n_smcs(h) for h in model.histories},
        "smcs_per_object": {
            label: {str(h): model.n_smcs(h, label) for h in model.histories}
            for label in model.object_labels
        },
        "smc_share": {
            "h": h3,
            "smcs": smcs,
            "contexts": contexts,
            "of_paper_count": smcs / PAPER_POSSIBLE,
            "of_model_count": smcs / model.possible_smcs(h3),
            "contexts_of_paper_count": contexts / PAPER_POSSIBLE,
            "paper_count": PAPER_POSSIBLE,
            "model_count": model.possible_smcs(h3),
        },
        "rewards": figures["rewards"],
        "penalties": figures["penalties"],
        "verify_share": verify,
    }


def held_out(values: dict[int, float | None], tuned_on: Sequence[int]) -> dict[str, Any]:
    """The :func:`spread` of per-seed ``values`` over the ``held_out`` seeds (not in
    ``tuned_on``) and over the ``tuning`` seeds apart, each with its seeds; ``all`` over both."""
    tuned = set(tuned_on)
    out: dict[str, Any] = {"all": {"seeds": sorted(values), **spread(list(values.values()))}}
    for part, keep in (("held_out", False), ("tuning", True)):
        seeds = sorted(s for s in values if (s in tuned) == keep)
        out[part] = {"seeds": seeds, **spread([values[s] for s in seeds])}
    return out


def _ratio(run: dict[str, Any]) -> float | None:
    steps = run["class_steps_to_exploitation"]
    can, box = steps.get("can"), steps.get("box")
    return None if can is None or box is None or box == 0 else can / box


def run_fig6(
    settings: Fig6Settings,
    log: EventLog,
    progress: Progress = NO_PROGRESS,
    runner: Runner | None = None,
) -> Results:
    """Run the operant conditioning for every seed; the numbers and the figure data."""
    jobs = [Job(f"{NAME}-s{seed}", _one_seed, (settings, seed)) for seed in settings.seeds]
    runs = serial(runner).values(jobs, log, progress)
    labels = sorted({label for r in runs for label in r["exploitation_start"]})

    def per_class(key: str) -> dict[str, Any]:
        return {label: spread([r[key].get(label) for r in runs]) for label in labels}

    ends = [float(r["steps"]) for r in runs]
    summary = {
        "class_steps_to_exploitation": per_class("class_steps_to_exploitation"),
        "survival": {
            label: time_to_event(
                [r["class_steps_to_exploitation"].get(label) for r in runs],
                [float(r["class_steps"].get(label, 0)) for r in runs],
                horizon=max(1.0, min(float(r["class_steps"].get(label, 0)) for r in runs)),
            )
            for label in labels
        },
        "mastery": time_to_event([r["mastery_step"] for r in runs], ends, horizon=min(ends)),
        "can_box_ratio": held_out({r["seed"]: _ratio(r) for r in runs}, settings.tuned_on),
        "exploitation_start": per_class("exploitation_start"),
        "exploitation_share": spread([r["exploitation"]["share"] for r in runs]),
        "accuracy_last_10000": spread([r["accuracy_last_10000"]["share"] for r in runs]),
        "mastery_step": spread([r["mastery_step"] for r in runs]),
        "reward_runs": {
            label: {
                phase: spread([r["reward_runs"][label][phase] for r in runs])
                for phase in ("before", "after", "max_before", "max_after")
            }
            for label in labels
        },
        "smc_share": {
            key: spread([r["smc_share"][key] for r in runs])
            for key in (
                "smcs",
                "contexts",
                "of_paper_count",
                "of_model_count",
                "contexts_of_paper_count",
            )
        },
        "verify_share": spread([r["verify_share"] for r in runs]),
    }
    return {
        "experiment": NAME,
        "settings": settings_dict(settings),
        "summary": summary,
        "runs": runs,
        "figure": {
            "labels": labels,
            "runs": [
                {
                    "seed": r["seed"],
                    "window_ends": r["window_ends"],
                    "longest": r["longest_reward_run_by_class"],
                    "exploitation_start": r["exploitation_start"],
                }
                for r in runs
            ],
        },
    }


def headline(res: Results) -> list[tuple[str, str]]:
    s = res["summary"]
    steps = int(res.get("settings", {}).get("steps", 0))

    def phase(values: dict[str, Any] | None, digits: int = 1) -> str:
        """A spread, or, where no run got there, what that means."""
        if values and values.get("mean") is None and values.get("missing"):
            runs = values["missing"]
            return (
                f"not reached: no exploiting in {runs} run{'s' if runs != 1 else ''} of "
                f"{steps:,} steps (more --steps)"
            )
        return fmt(values, digits=digits)

    rows = [
        (
            f"{label}: steps with it in front until exploiting",
            describe(s["survival"][label], "never exploiting")
            if "survival" in s
            else phase(v, digits=0),
        )
        for label, v in s["class_steps_to_exploitation"].items()
    ]
    ratio = s.get("can_box_ratio")
    for part in ("held_out", "tuning") if ratio is not None else ():
        if ratio[part]["seeds"]:
            rows.append((f"can/box, {part.replace('_', '-')} seeds", phase(ratio[part], 2)))
    if "mastery" in s:
        rows.append(("steps to mastery", describe(s["mastery"], "never mastered")))
    rows += [
        (
            f"{label}: most rewards in a row, before / after",
            f"{fmt(v['before'])} / "
            + ("no exploiting phase" if v["after"].get("mean") is None else fmt(v["after"])),
        )
        for label, v in s["reward_runs"].items()
    ]
    rows += [
        (
            "correct side once exploiting",
            phase(s["exploitation_share"])
            if s["exploitation_share"].get("mean") is None
            else fmt(s["exploitation_share"], scale=100, unit=" %"),
        ),
        (
            "h=3 SMCs of 5^4 x 8^3",
            fmt(s["smc_share"]["of_paper_count"], scale=100, unit=" %", digits=2),
        ),
        (
            "h=3 SMCs of 5^5 x 8^4",
            fmt(s["smc_share"]["of_model_count"], scale=100, unit=" %", digits=3),
        ),
        (
            "replay --verify share",
            "not checked (--no-verify)"
            if s["verify_share"].get("mean") is None
            else fmt(s["verify_share"], scale=100, unit=" %"),
        ),
    ]
    return rows


EXPERIMENT = Experiment(
    NAME, Fig6Settings, run_fig6, headline, "operant conditioning: consecutive pushes, exploration"
)

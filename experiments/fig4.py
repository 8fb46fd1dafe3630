"""Fig. 4: the pusher's h=1 SMCs of a can and a box (Maye & Engel, ICRA 2011, III-B-2).

One run per seed: the operant conditioning of Fig. 6 (the paper's can and box, the decision
schema, ``steps`` steps), every step logged. The figure's panels are p_o^1(s(t+1) | s(t), a)
per object o, per arm state (rows: both up, left down, right down, both down) and action
(columns: the 8 actions).

**What a panel is.** The model's c^1(t) is s(t), s(t-1), a(t-1) and holds no arm state, so the
panels are tallied from the run's steps: for each step with object o in front, the arm state
before the action (``info["arm_state"]``, which the log also fixes: the arms start up, an arm
moves on its up/down action unless the lowering is penalised), a(t), s(t) and s(t+1);
``p = N(o, arm, a, s, s') / N(o, arm, a, s)``, i.e. p_o^1 marginalised over s(t-1), a(t-1)
and split by arm state. Impossible actions (raising an arm that is up, lowering one that is
down) are never taken: their panels stay empty, as in the paper.

**Numbers** (``summary``), per object: ``p_even_repeat``, the probability of reading "even
surface" again after "even surface" (pooled over the locomotion actions and arm states; the
paper: the box's flat face "generates a high probability of repeatedly observing" one value);
``cells``, the occupied (arm, a, s, s') cells; the distinct contexts and SMCs per h (the
paper: "the can generates several different contexts"); ``asymmetry``, the total-variation
distance between the panels of little left and little right (and hard left and hard right),
averaged over the (arm, s) rows both have: the symmetry of inverse actions "is broken in the
robot" by slip and the arm geometry.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from sensorimotor.adapters.profile import ProfileClass
from sensorimotor.adapters.sim.pusher import ARM_STATES, PUSHER_ACTIONS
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
from sensorimotor.experiments.pusher import PusherSetup, counted, logged_pusher, make_world
from sensorimotor.experiments.training import StepRecord, train_pusher

__all__ = ["Fig4Settings", "run_fig4"]

NAME = "fig4"
LABELS = ("can", "box")
EVEN = int(ProfileClass.EVEN_SURFACE)

Counts = npt.NDArray[np.int64]


@dataclass(frozen=True)
class Fig4Settings:
    """Settings of the Fig. 4 experiment (module docstring)."""

    seeds: tuple[int, ...] = tuple(range(10))
    steps: int = 30_000
    histories: tuple[int, ...] = (1, 2, 3)
    figure_seed: int | None = None
    verify: bool = True

    @classmethod
    def quick(cls) -> Fig4Settings:
        return cls(seeds=(0,), steps=3_000)

    def total_steps(self) -> int:
        return len(self.seeds) * self.steps


class ArmTally:
    """N(o, arm state, a, s(t), s(t+1)) over the steps of a run."""

    def __init__(self, labels: tuple[str, ...] = LABELS) -> None:
        self.labels = labels
        self.counts = np.zeros((len(labels), 4, 8, 5, 5), dtype=np.int64)

    def __call__(self, step: StepRecord) -> None:
        label = step.info.get("object")
        if label not in self.labels or not step.info.get("executed", True):
            return
        o = self.labels.index(label)
        arm = int(step.info_before["arm_state"])
        self.counts[o, arm, step.decision.action, step.s_before, step.s] += 1


def probabilities(counts: Counts) -> npt.NDArray[np.float64]:
    totals = counts.sum(axis=-1, keepdims=True)
    out = np.zeros(counts.shape, dtype=np.float64)
    np.divide(counts, totals, out=out, where=totals > 0)
    return out


def _asymmetry(counts: Counts, left: int, right: int) -> float | None:
    """Mean total-variation distance of the rows (arm, s) both actions have."""
    p = probabilities(counts)
    seen = (counts[:, left].sum(-1) > 0) & (counts[:, right].sum(-1) > 0)
    if not seen.any():
        return None
    tv = 0.5 * np.abs(p[:, left] - p[:, right]).sum(-1)
    return float(tv[seen].mean())


def object_numbers(counts: Counts) -> dict[str, Any]:
    """The numbers of one object's tally (module docstring)."""
    moves = counts[:, :4]
    even = moves[:, :, EVEN, :].sum(axis=(0, 1))
    return {
        "steps": int(counts.sum()),
        "p_even_repeat": float(even[EVEN] / even.sum()) if even.sum() else None,
        "cells": int((counts > 0).sum()),
        "asymmetry_little": _asymmetry(counts, 0, 2),
        "asymmetry_hard": _asymmetry(counts, 1, 3),
        "s_next_share": (counts.sum(axis=(0, 1, 2)) / max(1, int(counts.sum()))).round(4).tolist(),
    }


def _one_seed(
    log: EventLog, settings: Fig4Settings, seed: int, progress: Progress
) -> dict[str, Any]:
    world = make_world(PusherSetup())
    kept = KeptEvents(log, settings.verify)
    agent = logged_pusher(
        log, world, run=f"{NAME}-s{seed}", seed=seed, histories=settings.histories,
        config={"experiment": NAME},
    )  # fmt: skip
    tally = ArmTally()
    step = counted(tally, progress)
    train_pusher(settings.steps, seed, world=world, agent=agent, on_step=step)
    step.finish()
    agent.end()
    verify = kept.verify_share(agent)
    model = agent.model
    return {
        "seed": seed,
        "run": agent.run_id,
        "objects": {
            label: {
                **object_numbers(tally.counts[o]),
                "contexts": {str(h): model.n_contexts(h, label) for h in model.histories},
                "smcs": {str(h): model.n_smcs(h, label) for h in model.histories},
            }
            for o, label in enumerate(LABELS)
        },
        "counts": tally.counts.tolist(),
        "verify_share": verify,
    }


def run_fig4(
    settings: Fig4Settings,
    log: EventLog,
    progress: Progress = NO_PROGRESS,
    runner: Runner | None = None,
) -> Results:
    """Run the Fig. 4 experiment for every seed; the numbers and the panels."""
    jobs = [Job(f"{NAME}-s{seed}", _one_seed, (settings, seed)) for seed in settings.seeds]
    runs = serial(runner).values(jobs, log, progress)
    keys = ("p_even_repeat", "cells", "asymmetry_little", "asymmetry_hard")
    hs = [str(h) for h in settings.histories]
    summary = {
        label: {
            **{k: spread([r["objects"][label][k] for r in runs]) for k in keys},
            "contexts": {h: spread([r["objects"][label]["contexts"][h] for r in runs]) for h in hs},
            "smcs": {h: spread([r["objects"][label]["smcs"][h] for r in runs]) for h in hs},
        }
        for label in LABELS
    }
    summary["verify_share"] = spread([r["verify_share"] for r in runs])
    shown = settings.figure_seed if settings.figure_seed is not None else settings.seeds[0]
    fig = next(r for r in runs if r["seed"] == shown)
    for r in runs:
        counts = r.pop("counts")
        if r is fig:
            panels = probabilities(np.array(counts, dtype=np.int64))
            figure = {
                "seed": shown,
                "labels": list(LABELS),
                "arm_states": list(ARM_STATES),
                "actions": list(PUSHER_ACTIONS),
                "p": panels.round(4).tolist(),
                "n": counts,
            }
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
    for label in LABELS:
        o = s[label]
        h = max(o["contexts"], key=int)
        rows += [
            (f"{label}: p(even -> even)", fmt(o["p_even_repeat"], scale=100, unit=" %")),
            (f"{label}: distinct h={h} contexts", fmt(o["contexts"][h], digits=0)),
            (f"{label}: little L/R asymmetry (TV)", fmt(o["asymmetry_little"], digits=3)),
        ]
    rows.append(("replay --verify share", fmt(s["verify_share"], scale=100, unit=" %")))
    return rows


EXPERIMENT = Experiment(
    NAME, Fig4Settings, run_fig4, headline, "the pusher: p_o^1 panels of can and box by arm state"
)

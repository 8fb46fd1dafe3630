"""Prediction (issue 16, item 4): held-out log-loss per history length and for a mixture.

Per strategy (``schema``: Fig. 6's conditioning; ``random``: random actions, the same rewards)
and seed: the pusher (histories 1-3) for ``learn_steps`` steps, then ``test_steps`` held-out
steps of the same run, each predicted before it is counted (prequential). Predictors of s(t+1)
given a(t) and the context: ``h1``..``h3``, eq. 1 with the Krichevsky-Trofimov estimate
``(N(s', a, c^h) + 1/2) / (N(a, c^h) + S/2)`` (an unseen context costs log2 S bits);
``action``, p(s(t+1) | a(t)) without context (KT too); ``mixture``,
:meth:`sct_model.SMCModel.p_mixture` (shrinkage from the uniform through h = 1, 2, 3, ``prior``
k). ``seen_share``: the held-out steps whose (c^h, a(t)) was met before.

Also ``add01_1``..``add01_3`` (eq. 1 with add-0.1 smoothing) and ``chain1``..``chain3`` (the
shrinkage chain p(s' | a) -> h = 1 -> ... -> h, ``prior`` k: issue 25's Measured item 3).

Measured per seed: the mean log-loss in bits per step over the held-out steps, its spread over
seeds, and per seed the mixture's loss less the best single h's; ``mixture_minus``: the same
paired difference against the best h of each smoothing (add-1/2, add-0.1, the chain), each
chosen after the fact on the same seeds. **Observed SMCs against steps** (issue 16, item 6):
every ``share_every`` steps, ``n_smcs(h) / possible_smcs(h)`` per h, the mean over seeds per
checkpoint in ``summary[strategy]["smc_share"]``. Why shrinkage, and the numbers:
docs/results.md ("Prediction: held-out log-loss, and a mixture over h").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sct_model import strategy
from sensorimotor.experiments.common import (
    NO_PROGRESS,
    EventLog,
    Experiment,
    Progress,
    Results,
    fmt,
    paired_differences,
    settings_dict,
    spread,
)
from sensorimotor.experiments.parallel import Job, Runner, serial
from sensorimotor.experiments.pusher import PusherSetup, counted, logged_pusher, make_world
from sensorimotor.experiments.training import train_pusher
from sensorimotor.services.driver import Hook, Step

__all__ = ["PredictionSettings", "run_prediction"]

NAME = "prediction"


@dataclass(frozen=True)
class PredictionSettings:
    """Settings of the prediction study (module docstring)."""

    seeds: tuple[int, ...] = tuple(range(10))
    learn_steps: int = 20_000
    test_steps: int = 5_000
    prior: float = 2.0
    strategies: tuple[str, ...] = ("schema", "random")
    share_every: int = 2_500

    @classmethod
    def quick(cls) -> PredictionSettings:
        return cls(seeds=(0, 1), learn_steps=1_500, test_steps=500, share_every=500)

    def total_steps(self) -> int:
        if self.learn_steps < 1 or self.test_steps < 1 or not self.prior > 0:
            raise ValueError("learn_steps and test_steps must be >= 1, prior > 0")
        if self.share_every < 1:
            raise ValueError(f"share_every {self.share_every!r}; allowed: an integer >= 1")
        for name in self.strategies:
            if name not in ("schema", "random"):
                raise ValueError(f"strategy {name!r}; allowed: schema, random")
        return len(self.strategies) * len(self.seeds) * (self.learn_steps + self.test_steps)


def _one_seed(
    log: EventLog, settings: PredictionSettings, name: str, seed: int, progress: Progress
) -> dict[str, Any]:
    world = make_world(PusherSetup())
    agent = logged_pusher(
        log, world, run=f"{NAME}-{name}-s{seed}", seed=seed, histories=(1, 2, 3),
        strategy=strategy(name), config={"experiment": NAME},
    )  # fmt: skip
    model = agent.model
    S = world.n_sensors
    action_counts = np.zeros((world.n_actions, S), dtype=np.int64)
    hs = model.histories
    keys = (*(f"h{h}" for h in hs), "action", "mixture")
    keys += (*(f"add01_{h}" for h in hs), *(f"chain{h}" for h in hs))
    loss = dict.fromkeys(keys, 0.0)
    k_chain = settings.prior
    seen = dict.fromkeys(model.histories, 0)  # held-out steps whose (c^h, a) was met before
    tested = 0
    shares: dict[str, list[float]] = {str(h): [] for h in model.histories}
    checkpoints: list[int] = []

    class Predictions(Hook):
        def stepped(self, step: Step) -> None:
            # the prediction of step t, from the state before it is counted
            nonlocal tested
            a, s = step.decision.action, step.s
            if model.total_steps >= settings.learn_steps:
                tested += 1
                row = action_counts[a]
                q = (row[s] + k_chain / S) / (row.sum() + k_chain)  # the chain's p(s' | a)
                for h in model.histories:
                    n = model.count(h, a, None) if model.context(h) is not None else 0
                    k = model.count(h, a, s) if n else 0
                    seen[h] += n > 0
                    loss[f"h{h}"] -= math.log2((k + 0.5) / (n + S / 2))
                    loss[f"add01_{h}"] -= math.log2((k + 0.1) / (n + 0.1 * S))
                    q = (k + k_chain * q) / (n + k_chain)
                    loss[f"chain{h}"] -= math.log2(q)
                loss["action"] -= math.log2((row[s] + 0.5) / (row.sum() + S / 2))
                loss["mixture"] -= math.log2(model.p_mixture(a, s, prior=settings.prior))
            action_counts[a, s] += 1

        def observed(self, step: Step) -> None:
            if model.total_steps % settings.share_every == 0:
                checkpoints.append(model.total_steps)
                for h in model.histories:
                    shares[str(h)].append(model.n_smcs(h) / model.possible_smcs(h))

    step = counted(lambda _r: None, progress)
    steps = settings.learn_steps + settings.test_steps
    train_pusher(steps, seed, world=world, agent=agent, on_step=step, hooks=[Predictions()])
    step.finish()
    agent.end()
    bits = {k: v / tested for k, v in loss.items()}
    best = min(bits[f"h{h}"] for h in model.histories)
    return {
        "seed": seed,
        "run": agent.run_id,
        "bits": bits,
        "mixture_minus_best_h": bits["mixture"] - best,
        "mixture_minus_best_smoothed": {
            fam: bits["mixture"] - min(bits[f"{fam}{h}"] for h in model.histories)
            for fam in ("add01_", "chain")
        },
        "tested": tested,
        "seen_share": {str(h): n / tested for h, n in seen.items()},
        "smc_share": {"steps": checkpoints, **shares},
    }


def model_hs(runs: list[dict[str, Any]]) -> list[int]:
    """The history lengths of the runs' single-h predictors."""
    return sorted(int(k[1:]) for k in runs[0]["bits"] if k[0] == "h" and k[1:].isdigit())


def _paired_best(runs: list[dict[str, Any]], hs: list[int]) -> dict[str, Any]:
    """The mixture less the best h of each smoothing (add-1/2, add-0.1, the chain), paired
    by seed; each best chosen after the fact on these seeds, which favours it."""
    bits = {k: [r["bits"][k] for r in runs] for k in runs[0]["bits"]}
    out = {}
    for fam in ("h", "add01_", "chain"):
        best = min((f"{fam}{h}" for h in hs), key=lambda k: float(np.mean(bits[k])))
        diffs, _ = paired_differences(bits, "mixture", [best], lower_is_better=True)
        out[fam] = {"against": best, **diffs[best]}
    return out


def run_prediction(
    settings: PredictionSettings,
    log: EventLog,
    progress: Progress = NO_PROGRESS,
    runner: Runner | None = None,
) -> Results:
    """Every seed (module docstring)."""
    runs: dict[str, list[dict[str, Any]]] = {}
    summary: dict[str, Any] = {}
    jobs = [
        Job(f"{NAME}-{name}-s{s}", _one_seed, (settings, name, s))
        for name in settings.strategies
        for s in settings.seeds
    ]
    done = iter(serial(runner).values(jobs, log, progress))
    for name in settings.strategies:
        mine = runs[name] = [next(done) for _ in settings.seeds]
        keys = list(mine[0]["bits"])
        one: dict[str, Any] = {
            "bits": {k: spread([r["bits"][k] for r in mine]) for k in keys},
            "mixture_minus_best_h": spread([r["mixture_minus_best_h"] for r in mine]),
            "mixture_minus": _paired_best(mine, model_hs(mine)),
            "seen_share": {
                h: spread([r["seen_share"][h] for r in mine]) for h in mine[0]["seen_share"]
            },
        }
        one["smc_share"] = {
            "steps": mine[0]["smc_share"]["steps"],
            **{
                h: [
                    spread(list(col))
                    for col in zip(*(r["smc_share"][h] for r in mine), strict=True)
                ]
                for h in mine[0]["seen_share"]
            },
        }
        ci = one["mixture_minus_best_h"]["ci95"]
        one["mixture_beats_every_h"] = bool(ci and ci[1] < 0)
        summary[name] = one
    return {
        "experiment": NAME,
        "settings": settings_dict(settings),
        "summary": summary,
        "runs": runs,
        "figure": {name: v["bits"] for name, v in summary.items()},
    }


def headline(res: Results) -> list[tuple[str, str]]:
    rows = []
    for name, s in res["summary"].items():
        rows += [(f"{name}, {k}: bits per step", fmt(v, digits=3)) for k, v in s["bits"].items()]
        rows.append((f"{name}, mixture - best h", fmt(s["mixture_minus_best_h"], digits=3)))
        for d in s.get("mixture_minus", {}).values():
            rows.append((f"{name}, mixture - {d['against']} (paired)", fmt(d, digits=3)))
        share = s["smc_share"]
        if share["steps"]:
            rows.append(
                (
                    f"{name}, observed h = 3 SMCs after {share['steps'][-1]:,} steps",
                    fmt(share["3"][-1], scale=100, digits=3, unit=" %"),
                )
            )
    return rows


EXPERIMENT = Experiment(
    NAME, PredictionSettings, run_prediction, headline, "held-out log-loss per h and a mixture"
)

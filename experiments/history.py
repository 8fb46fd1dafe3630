"""How much history pays (issue 25, item 5): recognition and held-out log-loss per history length
h = 1..6 against the length of training.

Per seed one run of the pusher (its two classes, the objects labelled as in Fig. 5's learning)
with the model's histories ``histories`` (1-6), random actions (so that what the agent does is
the same whatever h are modelled: the schema explores every untried action at every h, and
with h = 6 it would do little else), ``max(checkpoints) + test_steps`` steps. After each
checkpoint L (a geometric grid, ``checkpoints``), the next ``test_steps`` steps are held out in
the prequential sense: each is predicted and scored from the counts before it is counted (it
is counted after, so the next checkpoint has learnt from it, as the agent does).

**Log-loss** (bits per step) of s(t+1) given a(t) and the contexts, per predictor:

* ``kt{h}``: eq. 1 at h with add-1/2 (Krichevsky-Trofimov) smoothing,
  ``(N(s', a, c^h) + 1/2) / (N(a, c^h) + S/2)`` (the prediction study's single h);
* ``add01_{h}``: the same with add-0.1, ``(N + 0.1) / (N(a, c^h) + 0.1 S)``;
* ``chain{h}``: the shrinkage chain p(s' | a) -> h = 1 -> ... -> h (issue 25's Measured item 3):
  ``q^0 = (N(s', a) + k/S) / (N(a) + k)``, then ``q^j = (N(s', a, c^j) + k q^{j-1}) /
  (N(a, c^j) + k)`` for j = 1..h, k = ``prior`` (2, the model's; not tuned);
* ``mixture``: :meth:`sct_model.SMCModel.p_mixture` (from the uniform up through every modelled
  h, k = ``prior``).

**Recognition**: per held-out step whose object has been in front for the last ``window``
steps, the object named by the window belief of the model (``sum log(epsilon + p_o)`` over the
last ``window`` steps, :mod:`sct_model.belief`; each step's evidence read before the step was
counted) with the object's own SMCs at each h, ``smc{h}``: p_o^h(s' | a, c^h); beside them the
reading alone, ``sensor``: p_o(s'), counted over the same steps. A tie counts as wrong.

Per checkpoint: every predictor's mean over seeds (t interval), the best h of each family, and
paired by seed the mixture less the best chain, less the best add-0.1 h and less the best add-1/2
h (each best chosen after the fact on these seeds, which favours it over the mixture).
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from sct_model import strategy
from sensorimotor.experiments import common
from sensorimotor.experiments.parallel import Job, Runner, serial
from sensorimotor.experiments.pusher import PusherSetup, logged_pusher, make_world
from sensorimotor.experiments.training import train_pusher
from sensorimotor.services.driver import Hook, Step

__all__ = ["HistorySettings", "run_history"]

NAME = "history"


@dataclass(frozen=True)
class HistorySettings:
    """Settings of the history-length sweep (module docstring)."""

    seeds: tuple[int, ...] = tuple(range(5))
    checkpoints: tuple[int, ...] = (5_000, 10_000, 20_000, 40_000)
    test_steps: int = 2_000
    histories: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    prior: float = 2.0
    window: int = 10
    epsilon: float = 0.01

    @classmethod
    def quick(cls) -> HistorySettings:
        return cls(seeds=(0, 1), checkpoints=(300, 1_200), test_steps=300, histories=(1, 2, 3))

    def total_steps(self) -> int:
        cps = self.checkpoints
        if not cps or any(c < 1 for c in cps) or list(cps) != sorted(set(cps)):
            raise ValueError(f"checkpoints {cps}; allowed: increasing step counts >= 1")
        if self.test_steps < 1 or any(b - a < self.test_steps for a, b in itertools.pairwise(cps)):
            raise ValueError("test_steps must be >= 1 and fit between two checkpoints")
        if not self.histories or any(h < 1 for h in self.histories):
            raise ValueError(f"histories {self.histories}; allowed: history lengths >= 1")
        if not self.prior > 0 or self.window < 1 or not 0 < self.epsilon < 1:
            raise ValueError("prior must be > 0, window >= 1, epsilon in (0, 1)")
        return len(self.seeds) * (cps[-1] + self.test_steps)


class _Scores(Hook):
    """The held-out scores of one run (module docstring), per checkpoint."""

    def __init__(self, settings: HistorySettings, agent: Any, n_actions: int, n_sensors: int):
        self.s, self.model = settings, agent.model
        self.S = n_sensors
        self.action = np.zeros((n_actions, n_sensors), dtype=np.int64)
        self.freq = common.Frequencies(n_actions, n_sensors)
        hs = self.model.histories
        self.loss_keys = (
            *(f"kt{h}" for h in hs),
            *(f"add01_{h}" for h in hs),
            *(f"chain{h}" for h in hs),
            "mixture",
        )
        self.rec_keys = ("sensor", *(f"smc{h}" for h in hs))
        self.loss: dict[int, dict[str, float]] = {}
        self.tested: dict[int, int] = {}
        self.hits: dict[int, dict[str, int]] = {}
        self.scored: dict[int, int] = {}
        self.recent: deque[tuple[str | None, dict[str, dict[str, float]]]] = deque(
            maxlen=settings.window
        )

    def _window(self, done: int) -> int | None:
        for c in self.s.checkpoints:
            if c <= done < c + self.s.test_steps:
                return c
        return None

    def stepped(self, step: Step) -> None:
        a, s = step.decision.action, step.s
        label = step.info["object"]
        c = self._window(self.model.total_steps)
        if c is not None:
            self._score(c, a, s, label, self.s.prior)
        elif self.recent:
            self.recent.clear()
        self.action[a, s] += 1
        if label is not None:
            self.freq.add(label, a, s)

    def _score(self, c: int, a: int, s: int, label: str | None, k: float) -> None:
        model, S = self.model, self.S
        loss = self.loss.setdefault(c, dict.fromkeys(self.loss_keys, 0.0))
        self.tested[c] = self.tested.get(c, 0) + 1
        row = self.action[a]
        total = int(row.sum())
        q = (row[s] + k / S) / (total + k)
        for h in model.histories:
            present = model.context(h) is not None
            n = model.count(h, a, None) if present else 0
            m = model.count(h, a, s) if n else 0
            loss[f"kt{h}"] -= math.log2((m + 0.5) / (n + S / 2))
            loss[f"add01_{h}"] -= math.log2((m + 0.1) / (n + 0.1 * S))
            q = (m + k * q) / (n + k)
            loss[f"chain{h}"] -= math.log2(q)
        loss["mixture"] -= math.log2(model.p_mixture(a, s, prior=k))
        labels = model.object_labels
        eps = self.s.epsilon
        evidence: dict[str, dict[str, float]] = {
            "sensor": {o: math.log(eps + self.freq.p_sensor(o, s)) for o in labels}
        }
        for h in model.histories:
            ev = {}
            present = model.context(h) is not None
            for o in labels:
                n = model.count(h, a, None, o) if present else 0
                ev[o] = math.log(eps + (model.count(h, a, s, o) / n if n else 0.0))
            evidence[f"smc{h}"] = ev
        self.recent.append((label, evidence))
        if label is None or len(self.recent) < self.s.window:
            return
        if any(lab != label for lab, _ in self.recent):
            return
        hits = self.hits.setdefault(c, dict.fromkeys(self.rec_keys, 0))
        self.scored[c] = self.scored.get(c, 0) + 1
        for key in self.rec_keys:
            sums = {o: sum(ev[key][o] for _, ev in self.recent) for o in labels}
            top = max(sums.values())
            best = [o for o, v in sums.items() if v == top]
            hits[key] += best == [label]


def _one_seed(
    log: common.EventLog, settings: HistorySettings, seed: int, progress: common.Progress
) -> dict[str, Any]:
    world = make_world(PusherSetup())
    agent = logged_pusher(
        log, world, run=f"{NAME}-s{seed}", seed=seed, histories=settings.histories,
        strategy=strategy("random"), config={"experiment": NAME, "strategy": "random"},
    )  # fmt: skip
    scores = _Scores(settings, agent, world.n_actions, world.n_sensors)
    steps = settings.checkpoints[-1] + settings.test_steps
    train_pusher(steps, seed, world=world, agent=agent, hooks=[scores])
    agent.end()
    progress(steps)
    return {
        "seed": seed,
        "run": agent.run_id,
        "checkpoints": list(settings.checkpoints),
        "bits": {
            str(c): {key: v / scores.tested[c] for key, v in scores.loss[c].items()}
            for c in settings.checkpoints
        },
        "recognition": {
            str(c): {key: v / scores.scored[c] for key, v in scores.hits[c].items()}
            for c in settings.checkpoints
            if scores.scored.get(c)
        },
        "scored": {str(c): scores.scored.get(c, 0) for c in settings.checkpoints},
    }


def _family_best(values: dict[str, list[float]], prefix: str, hs: tuple[int, ...]) -> str:
    return min((f"{prefix}{h}" for h in hs), key=lambda k: float(np.mean(values[k])))


def run_history(
    settings: HistorySettings,
    log: common.EventLog,
    progress: common.Progress = common.NO_PROGRESS,
    runner: Runner | None = None,
) -> common.Results:
    """Every seed (module docstring); the events go to ``log`` in seed order."""
    jobs = [Job(f"{NAME}-s{seed}", _one_seed, (settings, seed)) for seed in settings.seeds]
    runs = serial(runner).values(jobs, log, progress)
    hs = settings.histories
    table = []
    for c in map(str, settings.checkpoints):
        bits = {k: [r["bits"][c][k] for r in runs] for k in runs[0]["bits"][c]}
        rec_runs = [r for r in runs if c in r["recognition"]]
        rec = {
            k: [r["recognition"][c][k] for r in rec_runs]
            for k in (rec_runs[0]["recognition"][c] if rec_runs else {})
        }
        best = {fam: _family_best(bits, fam, hs) for fam in ("kt", "add01_", "chain")}
        paired, _ = common.paired_differences(
            bits, "mixture", list(best.values()), lower_is_better=True
        )
        smcs = [f"smc{h}" for h in hs]
        best_rec = max(smcs, key=lambda k: float(np.mean(rec[k]))) if rec else None
        table.append(
            {
                "steps": int(c),
                "bits": {k: common.spread(v) for k, v in bits.items()},
                "best": best,
                "mixture_minus": {best[f]: paired[best[f]] for f in best},
                "recognition": {k: common.spread(v) for k, v in rec.items()},
                "best_recognition": best_rec,
                "scored": common.spread([r["scored"][c] for r in runs]),
            }
        )
    return {
        "experiment": NAME,
        "settings": common.settings_dict(settings),
        "summary": {"checkpoints": table},
        "runs": runs,
        "figure": {"checkpoints": table},
    }


def headline(res: common.Results) -> list[tuple[str, str]]:
    rows = []
    for row in res["summary"]["checkpoints"]:
        c = f"{row['steps']:,} steps"
        b = row["bits"]
        best = row["best"]
        rows.append(
            (
                f"{c}: bits per step",
                f"mixture {b['mixture']['mean']:.3f}, best chain ({best['chain']}) "
                f"{b[best['chain']]['mean']:.3f}, best add-0.1 ({best['add01_']}) "
                f"{b[best['add01_']]['mean']:.3f}, best add-1/2 ({best['kt']}) "
                f"{b[best['kt']]['mean']:.3f}",
            )
        )
        rows.append(
            (
                f"{c}: mixture - {best['chain']}",
                common.fmt(row["mixture_minus"][best["chain"]], digits=3),
            )
        )
        if row["best_recognition"]:
            r = row["recognition"]
            rows.append(
                (
                    f"{c}: recognition (best {row['best_recognition']})",
                    ", ".join(f"{k} {v['mean'] * 100:.1f} %" for k, v in r.items()),
                )
            )
    return rows


EXPERIMENT = common.Experiment(
    NAME,
    HistorySettings,
    run_history,
    headline,
    "how much history pays: recognition and held-out log-loss per h and training length",
)

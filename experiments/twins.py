"""A world where contingencies must matter (issue 16, item 3): recognition in the twins world.

The world (:mod:`sensorimotor.adapters.sim.twins`): four objects on a turntable in two pairs that
look alike and differ only in how they turn when pushed. Per seed: ``learn_steps`` random steps,
the object changed every ``block`` steps, labelled; then a test episode with the labels withheld
(phase events ``present:<label>`` hold the truth): ``presentations`` presentations of
``presentation_steps`` random steps, each of another object than the last. The numbers:
docs/results.md ("A world where contingencies must matter").

Classifiers, each integrating over the last ``window`` steps as the model's belief does
(``sum log(epsilon + p)``; a tie counts as wrong): ``sensor`` p_o(s(t+1)); ``action``
p_o(s(t+1) | a(t)); ``smc1``..``smc3`` the model's belief at h = 1, 2, 3; ``belief_mix`` the
model's own mixture belief (``BeliefConfig(mixture=True, prior=prior)``) from a copy of the
learnt model (:func:`~sensorimotor.experiments.common.with_belief`) that takes the test steps
beside the agent (``check``: the share of steps on which its single-h beliefs name what
``smc1``..``smc3`` name).

Measured per seed, then a t interval over seeds: the share of presentations named at step
``score_step`` and at the last step, among all four objects (chance 25 %) and within the pair
(chance 50 %), a seed's first presentation left out; ``paired``: ``belief_mix`` less each ``smc``
h and less the ``best`` single h (``against`` names it),
:func:`~sensorimotor.experiments.common.paired_differences`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from sct_model import BeliefConfig
from sensorimotor.adapters.sim.twins import TWINS, TwinsWorld
from sensorimotor.adapters.world import Info
from sensorimotor.experiments.common import (
    NO_PROGRESS,
    EventLog,
    Experiment,
    Frequencies,
    Progress,
    Results,
    TestPhase,
    fmt,
    make_agent,
    paired_differences,
    settings_dict,
    spread,
    stream_rng,
    with_belief,
)
from sensorimotor.services.driver import Hook, Step, drive
from sensorimotor.services.inprocess import InProcessBrain

__all__ = ["TwinsSettings", "run_twins"]

NAME = "twins"
PAIRS = {"block": "mirror block", "mirror block": "block", "ball": "heavy ball",
         "heavy ball": "ball"}  # fmt: skip
ORDER_STREAM, TEST_STREAM = 31, 32
MARKS, AMONG = ("score", "last"), ("all", "pair")


@dataclass(frozen=True)
class TwinsSettings:
    """Settings of the twins study (module docstring)."""

    seeds: tuple[int, ...] = tuple(range(10))
    learn_steps: int = 20_000
    block: int = 100
    presentations: int = 60
    presentation_steps: int = 30
    score_step: int = 10
    window: int = 10
    epsilon: float = 0.01
    noise: float = 0.1
    resist: float = 0.6
    prior: float = 2.0

    @classmethod
    def quick(cls) -> TwinsSettings:
        return cls(seeds=(0, 1), learn_steps=1_500, presentations=12)

    def total_steps(self) -> int:
        if self.learn_steps < 1 or self.block < 1 or self.presentations < 2:
            raise ValueError("learn_steps and block must be >= 1, presentations >= 2")
        if not 1 <= self.score_step <= self.presentation_steps or self.window < 1:
            raise ValueError("score_step must be in 1..presentation_steps, window >= 1")
        TwinsWorld(noise=self.noise, resist=self.resist)  # refuses bad values
        BeliefConfig(mixture=True, prior=self.prior)  # likewise
        return len(self.seeds) * (self.learn_steps + self.presentations * self.presentation_steps)


def _named(scores: dict[str, float], label: str, among: tuple[str, ...]) -> bool:
    mine = scores[label]
    return all(mine > scores[o] for o in among if o != label)


class _Swaps(Hook):
    """The learning phase's experimenter: counts each step's (a, s) for its object, and swaps
    the object after every ``block`` steps (a random other one)."""

    def __init__(self, world: TwinsWorld, freq: Frequencies, block: int, seed: int) -> None:
        self.world, self.freq, self.block = world, freq, block
        self.order = stream_rng(seed, ORDER_STREAM)

    def stepped(self, step: Step) -> None:
        self.freq.add(step.info["object"], step.decision.action, step.s)
        if step.t % self.block == 0:  # the experimenter swaps the object after this step
            others = [o for o in self.world.objects if o != step.info["object"]]
            self.world.place_object(others[int(self.order.integers(len(others)))])


class _Test(Hook):
    """The test: the presentations, and each classifier's verdict at the marks."""

    def __init__(
        self,
        agent: InProcessBrain,
        world: TwinsWorld,
        freq: Frequencies,
        settings: TwinsSettings,
        rng: np.random.Generator,
        label: str,
        progress: Progress,
    ) -> None:
        self.agent, self.world, self.freq, self.settings = agent, world, freq, settings
        self.rng, self.label, self.progress = rng, label, progress
        model = agent.model
        self.mixed = model  # the copy with the mixture belief, made once obs(0) is in
        self.methods = ("sensor", "action", *(f"smc{h}" for h in model.histories), "belief_mix")
        self.agree = dict.fromkeys(model.histories, 0)
        self.checked = 0
        self.marks = {"score": settings.score_step - 1, "last": settings.presentation_steps - 1}
        self.hits: dict[str, dict[str, dict[str, list[bool]]]] = {
            m: {k: {"all": [], "pair": []} for k in self.marks} for m in self.methods
        }
        self.k = -1
        self.recent: deque[dict[str, float]] = deque(maxlen=settings.window)

    def started(self, s: int, info: Info) -> None:
        model = self.agent.model
        assert model.belief_config is not None
        self.mixed = with_belief(
            model, replace(model.belief_config, mixture=True, prior=self.settings.prior)
        )
        self.mixed.reset(s)

    def deciding(self, t: int) -> None:
        if t % self.settings.presentation_steps:
            return
        self.k += 1
        if self.k > 0:
            others = [o for o in self.world.objects if o != self.label]
            self.label = others[int(self.rng.integers(len(others)))]
            self.world.place_object(self.label)
        self.agent.phase(f"present:{self.label}")
        self.recent = deque(maxlen=self.settings.window)

    def observed(self, step: Step) -> None:
        objects, label, model, mixed = self.world.objects, self.label, self.agent.model, self.mixed
        eps, a, s = self.settings.epsilon, step.decision.action, step.s
        at = (step.t - 1) % self.settings.presentation_steps
        mixed.step(a, s)  # unlabelled, as the agent's: read before counted
        self.recent.append(
            {
                **{f"sensor:{o}": math.log(eps + self.freq.p_sensor(o, s)) for o in objects},
                **{f"action:{o}": math.log(eps + self.freq.p_action(o, a, s)) for o in objects},
            }
        )
        if at == self.settings.presentation_steps - 1:
            self.progress(self.settings.presentation_steps)
        if self.k == 0 or at not in self.marks.values():
            return
        scored: dict[str, dict[str, float]] = {
            m: {o: sum(r[f"{m}:{o}"] for r in self.recent) for o in objects}
            for m in ("sensor", "action")
        }
        for h in model.histories:
            scored[f"smc{h}"] = {o: model.belief_values(h).get(o, 0.0) for o in objects}
            own = {o: mixed.belief_values(h).get(o, 0.0) for o in objects}
            self.agree[h] += _named(own, label, objects) == _named(
                scored[f"smc{h}"], label, objects
            )
        scored["belief_mix"] = {o: mixed.belief_values("mix").get(o, 0.0) for o in objects}
        self.checked += 1
        for mark, mark_at in self.marks.items():
            if at != mark_at:
                continue
            for m in self.methods:
                self.hits[m][mark]["all"].append(_named(scored[m], label, objects))
                self.hits[m][mark]["pair"].append(_named(scored[m], label, (label, PAIRS[label])))


def _one_run(log: EventLog, settings: TwinsSettings, seed: int, progress: Progress) -> Any:
    world = TwinsWorld(noise=settings.noise, resist=settings.resist)
    objects = world.objects
    agent = make_agent(
        log,
        world,
        run=f"{NAME}-s{seed}",
        seed=seed,
        histories=(1, 2, 3),
        config={"strategy": "random", "phase": "learn", "experiment": NAME},
    )
    freq = Frequencies(world.n_actions, world.n_sensors)
    swaps = _Swaps(world, freq, settings.block, seed)
    drive(world, agent, settings.learn_steps, [swaps], seed=seed, raw=False)
    progress(settings.learn_steps)
    phase = TestPhase(agent, seed, TEST_STREAM, objects)
    test = _Test(agent, world, freq, settings, phase.rng, phase.label, progress)
    phase.drive(world, settings.presentations * settings.presentation_steps, test)
    agent.end()
    model = agent.model
    return {
        "seed": seed,
        "run": agent.run_id,
        "accuracy": {
            m: {mark: {w: float(np.mean(v)) for w, v in by.items()} for mark, by in per.items()}
            for m, per in test.hits.items()
        },
        "presentations": settings.presentations - 1,
        "sensor_share": {
            o: (freq.counts[o].sum(axis=0) / freq.counts[o].sum()).round(4).tolist()
            for o in objects
            if o in freq.counts
        },
        "smcs": {str(h): {o: model.n_smcs(h, o) for o in objects} for h in model.histories},
        "check": {f"smc{h}": test.agree[h] / test.checked for h in model.histories},
    }


def run_twins(settings: TwinsSettings, log: EventLog, progress: Progress = NO_PROGRESS) -> Results:
    """Every seed (module docstring)."""
    runs = [_one_run(log, settings, seed, progress) for seed in settings.seeds]
    methods = list(runs[0]["accuracy"])
    summary = {
        m: {
            mark: {w: spread([r["accuracy"][m][mark][w] for r in runs]) for w in ("all", "pair")}
            for mark in ("score", "last")
        }
        for m in methods
    }
    return {
        "experiment": NAME,
        "settings": settings_dict(settings),
        "summary": {"accuracy": summary, "chance": {"all": 1 / len(TWINS), "pair": 0.5}},
        "runs": runs,
        "figure": {"accuracy": summary},
        "paired": _paired(runs),
        "check": {m: spread([r["check"][m] for r in runs]) for m in runs[0]["check"]},
    }


def _paired(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The model's mixture belief less each single h and less the best h, per measure, seed
    by seed (module docstring)."""
    hs = [m for m in runs[0]["accuracy"] if m.startswith("smc")]
    rows: dict[str, dict[str, Any]] = {
        e: {"against": {mark: {} for mark in MARKS}, **{mark: {} for mark in MARKS}}
        for e in (*hs, "best")
    }
    for mark in MARKS:
        for w in AMONG:
            values = {m: [r["accuracy"][m][mark][w] for r in runs] for m in (*hs, "belief_mix")}
            diffs, best = paired_differences(values, "belief_mix", hs)
            for e, row in rows.items():
                row["against"][mark][w] = best if e == "best" else e
                row[mark][w] = diffs[e]
    return {f"belief_mix-{e}": row for e, row in rows.items()}


def headline(res: Results) -> list[tuple[str, str]]:
    step = res["settings"]["score_step"]
    rows = []
    for m, per in res["summary"]["accuracy"].items():
        rows.append(
            (
                f"{m}: named at step {step} (of 4 / within the pair)",
                f"{fmt(per['score']['all'], scale=100, unit=' %')} / "
                f"{fmt(per['score']['pair'], scale=100, unit=' %')}",
            )
        )
    paired = res.get("paired", {}).get("belief_mix-best")
    if paired is not None:
        rows.append(
            (
                f"belief_mix - best h: at step {step} (of 4 / within the pair)",
                f"{fmt(paired['score']['all'], scale=100, unit=' points')} / "
                f"{fmt(paired['score']['pair'], scale=100, unit=' points')} (paired by seed)",
            )
        )
    return rows


EXPERIMENT = Experiment(
    NAME, TwinsSettings, run_twins, headline, "a world where only the contingencies name the object"
)

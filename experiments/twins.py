"""Recognition in the twins world (issue 16, item 3) and in its contingency-only variant (issue 25).

The world (:mod:`sensorimotor.adapters.sim.twins`): four objects on a turntable in two pairs that
look alike and differ in how they turn when pushed (the heavy ball resisting, so its readings
repeat more often, which a reader of the reading sequence sees); with ``variant="contingent"``
every object's readings follow the same chain under random actions. Per seed: ``learn_steps``
random steps, the object changed every ``block`` steps, labelled; then a test episode with the
labels withheld (phase events ``present:<label>`` hold the truth): ``presentations``
presentations of ``presentation_steps`` random steps, each of another object than the last.

Classifiers, each integrating over the last ``window`` steps as the model's belief does (``sum
log(epsilon + p)``; a tie counts as wrong): ``sensor`` p_o(s(t+1)); ``action`` p_o(s(t+1) |
a(t)); ``ngram1``..``ngram3`` and ``hmm``, reading-only readers
(:class:`sct_model.readers.ObjectReaders`); ``smc1``..``smc3`` the model's belief at h = 1, 2,
3; ``belief_mix`` the model's own mixture belief from a copy of the learnt model
(:func:`~sensorimotor.experiments.common.with_belief`) that takes the test steps beside the
agent (``check``: the share of steps on which its single-h beliefs name what ``smc1``..``smc3``
name).

Measured per seed, then a t interval over seeds (pooled: a Wilson interval): the share of
presentations named at step ``score_step`` and at the last step, among all four (chance 25 %)
and within the pair (chance 50 %), a seed's first presentation left out; latency as a
Kaplan-Meier curve (a presentation not named at its last step censored there,
:mod:`~sensorimotor.experiments.survival`); ``by_pair``; ``paired_readers`` and ``paired``:
``belief_mix`` less each reader, each ``smc`` h and the ``best`` single h, seed by seed
(:func:`~sensorimotor.experiments.common.paired_differences`). The numbers: docs/results.md ("A
world where contingencies must matter").
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from sct_model import BeliefConfig
from sct_model.readers import ObjectReaders
from sensorimotor.adapters.sim.twins import VARIANTS, TwinsWorld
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
    wilson,
    with_belief,
)
from sensorimotor.experiments.parallel import Job, Runner, serial
from sensorimotor.experiments.survival import Durations, kaplan_meier
from sensorimotor.services.driver import Hook, Step, drive
from sensorimotor.services.inprocess import InProcessBrain

__all__ = ["TwinsSettings", "run_twins"]

NAME = "twins"
PAIRS = {
    "twins": {"block": "mirror block", "mirror block": "block", "ball": "heavy ball",
              "heavy ball": "ball"},
    "contingent": {"block": "mirror block", "mirror block": "block", "gear": "mirror gear",
                   "mirror gear": "gear"},
}  # fmt: skip
"""Per variant, each object's look-alike (its twin)."""
ORDER_STREAM, TEST_STREAM, HMM_STREAM = 31, 32, 33
MARKS, AMONG = ("score", "last"), ("all", "pair")
READERS = ("ngram1", "ngram2", "ngram3", "hmm")
"""The reading-only readers (:class:`sct_model.readers.ObjectReaders`): no actions."""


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
    variant: str = "twins"
    hmm_states: int = 6
    hmm_iterations: int = 100

    @classmethod
    def quick(cls) -> TwinsSettings:
        return cls(seeds=(0, 1), learn_steps=1_500, presentations=12)

    def total_steps(self) -> int:
        if self.learn_steps < 1 or self.block < 1 or self.presentations < 2:
            raise ValueError("learn_steps and block must be >= 1, presentations >= 2")
        if not 1 <= self.score_step <= self.presentation_steps or self.window < 1:
            raise ValueError("score_step must be in 1..presentation_steps, window >= 1")
        TwinsWorld(noise=self.noise, resist=self.resist, variant=self.variant)  # refuses bad values
        BeliefConfig(mixture=True, prior=self.prior)  # likewise
        if self.hmm_states < 1 or self.hmm_iterations < 1:
            raise ValueError("hmm_states and hmm_iterations must be >= 1")
        return len(self.seeds) * (self.learn_steps + self.presentations * self.presentation_steps)


def _named(scores: dict[str, float], label: str, among: tuple[str, ...]) -> bool:
    mine = scores[label]
    return all(mine > scores[o] for o in among if o != label)


def _latency(hits: list[bool]) -> int | None:
    """The first step (1-based) from which every step is a hit; None if the last is not."""
    if not hits[-1]:
        return None
    k = len(hits)
    while k > 0 and hits[k - 1]:
        k -= 1
    return k + 1


def _durations(latencies: list[int | None], steps: int) -> Durations:
    """Latencies as survival data: a miss is censored at the presentation's last step."""
    return Durations.of([(steps, False) if x is None else (x, True) for x in latencies])


class _Swaps(Hook):
    """The learning phase's experimenter: counts each step's (a, s) for its object, and swaps
    the object after every ``block`` steps (a random other one)."""

    def __init__(
        self, world: TwinsWorld, freq: Frequencies, readers: ObjectReaders, block: int, seed: int
    ) -> None:
        self.world, self.freq, self.readers, self.block = world, freq, readers, block
        self.order = stream_rng(seed, ORDER_STREAM)

    def started(self, s: int, info: Info) -> None:
        self.readers.learn(info["object"], s)

    def stepped(self, step: Step) -> None:
        self.freq.add(step.info["object"], step.decision.action, step.s)
        self.readers.learn(step.info["object"], step.s)
        if step.t % self.block == 0:  # the experimenter swaps the object after this step
            others = [o for o in self.world.objects if o != step.info["object"]]
            self.world.place_object(others[int(self.order.integers(len(others)))])


class _Test(Hook):
    """The test: the presentations, and each classifier's verdict after every step."""

    def __init__(
        self,
        agent: InProcessBrain,
        world: TwinsWorld,
        freq: Frequencies,
        readers: ObjectReaders,
        settings: TwinsSettings,
        rng: np.random.Generator,
        label: str,
        progress: Progress,
    ) -> None:
        self.agent, self.world, self.freq, self.settings = agent, world, freq, settings
        self.readers, self.rng, self.label, self.progress = readers, rng, label, progress
        self.pairs = PAIRS[settings.variant]
        model = agent.model
        self.mixed = model  # the copy with the mixture belief, made once obs(0) is in
        self.methods = (
            "sensor", "action", *READERS, *(f"smc{h}" for h in model.histories), "belief_mix",
        )  # fmt: skip
        self.agree = dict.fromkeys(model.histories, 0)
        self.checked = 0
        self.marks = {"score": settings.score_step - 1, "last": settings.presentation_steps - 1}
        self.hits: dict[str, dict[str, dict[str, list[bool]]]] = {
            m: {k: {"all": [], "pair": []} for k in self.marks} for m in self.methods
        }
        self.steps: dict[str, list[list[bool]]] = {m: [] for m in self.methods}
        self.by_pair: dict[str, dict[str, dict[str, list[bool]]]] = {
            m: {min(o, t): {k: [] for k in self.marks} for o, t in self.pairs.items()}
            for m in self.methods
        }  # within the pair, per pair (named by its first name in sorted order)
        self.mine: dict[str, list[bool]] = {}
        self.k = -1
        self.recent: deque[dict[str, float]] = deque(maxlen=settings.window)

    def started(self, s: int, info: Info) -> None:
        model = self.agent.model
        assert model.belief_config is not None
        self.mixed = with_belief(
            model, replace(model.belief_config, mixture=True, prior=self.settings.prior)
        )
        self.mixed.reset(s)
        self.readers.start(s)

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
        self.mine = {m: [] for m in self.methods}

    def observed(self, step: Step) -> None:
        objects, label, model, mixed = self.world.objects, self.label, self.agent.model, self.mixed
        eps, a, s = self.settings.epsilon, step.decision.action, step.s
        at = (step.t - 1) % self.settings.presentation_steps
        mixed.step(a, s)  # unlabelled, as the agent's: read before counted
        read = self.readers.evidence(s, objects)
        self.recent.append(
            {
                **{f"sensor:{o}": math.log(eps + self.freq.p_sensor(o, s)) for o in objects},
                **{f"action:{o}": math.log(eps + self.freq.p_action(o, a, s)) for o in objects},
                **{f"{r}:{o}": math.log(eps + read[r][o]) for r in READERS for o in objects},
            }
        )
        scored: dict[str, dict[str, float]] = {
            m: {o: sum(r[f"{m}:{o}"] for r in self.recent) for o in objects}
            for m in ("sensor", "action", *READERS)
        }
        for h in model.histories:
            scored[f"smc{h}"] = {o: model.belief_values(h).get(o, 0.0) for o in objects}
        scored["belief_mix"] = {o: mixed.belief_values("mix").get(o, 0.0) for o in objects}
        for m in self.methods:
            self.mine[m].append(_named(scored[m], label, objects))
        if at == self.settings.presentation_steps - 1:
            self.progress(self.settings.presentation_steps)
            if self.k > 0:
                for m in self.methods:
                    self.steps[m].append(self.mine[m])
        if self.k == 0 or at not in self.marks.values():
            return
        for h in model.histories:
            own = {o: mixed.belief_values(h).get(o, 0.0) for o in objects}
            self.agree[h] += _named(own, label, objects) == _named(
                scored[f"smc{h}"], label, objects
            )
        self.checked += 1
        twin = (label, self.pairs[label])
        for mark, mark_at in self.marks.items():
            if at != mark_at:
                continue
            for m in self.methods:
                self.hits[m][mark]["all"].append(_named(scored[m], label, objects))
                self.hits[m][mark]["pair"].append(_named(scored[m], label, twin))
                self.by_pair[m][min(twin)][mark].append(_named(scored[m], label, twin))


def _one_run(log: EventLog, settings: TwinsSettings, seed: int, progress: Progress) -> Any:
    world = TwinsWorld(noise=settings.noise, resist=settings.resist, variant=settings.variant)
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
    readers = ObjectReaders(
        world.n_sensors,
        hmm_states=settings.hmm_states,
        prior=settings.prior,
        iterations=settings.hmm_iterations,
    )
    swaps = _Swaps(world, freq, readers, settings.block, seed)
    drive(world, agent, settings.learn_steps, [swaps], seed=seed, raw=False)
    readers.fit(stream_rng(seed, HMM_STREAM))
    progress(settings.learn_steps)
    phase = TestPhase(agent, seed, TEST_STREAM, objects)
    test = _Test(agent, world, freq, readers, settings, phase.rng, phase.label, progress)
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
        "named": {
            m: {mark: {w: int(np.sum(v)) for w, v in by.items()} for mark, by in per.items()}
            for m, per in test.hits.items()
        },
        "latencies": {m: [_latency(h) for h in hits] for m, hits in test.steps.items()},
        "by_pair": {
            m: {
                pair: {k: float(np.mean(v)) if v else None for k, v in by.items()}
                for pair, by in per.items()
            }
            for m, per in test.by_pair.items()
        },
        "presentations": settings.presentations - 1,
        "sensor_share": {
            o: (freq.counts[o].sum(axis=0) / freq.counts[o].sum()).round(4).tolist()
            for o in objects
            if o in freq.counts
        },
        "hmm_fit": {o: [round(v, 3) for v in h] for o, h in readers.fit_history.items()},
        "smcs": {str(h): {o: model.n_smcs(h, o) for o in objects} for h in model.histories},
        "check": {f"smc{h}": test.agree[h] / test.checked for h in model.histories},
    }


def run_twins(
    settings: TwinsSettings,
    log: EventLog,
    progress: Progress = NO_PROGRESS,
    runner: Runner | None = None,
) -> Results:
    """Every seed (module docstring)."""
    jobs = [Job(f"{NAME}-s{seed}", _one_run, (settings, seed)) for seed in settings.seeds]
    runs = serial(runner).values(jobs, log, progress)
    methods = list(runs[0]["accuracy"])
    n_objects = len(VARIANTS[settings.variant])
    chance = {"all": 1 / n_objects, "pair": 0.5}
    summary = {
        m: {
            mark: {w: spread([r["accuracy"][m][mark][w] for r in runs]) for w in AMONG}
            for mark in MARKS
        }
        for m in methods
    }
    steps = settings.presentation_steps
    latency, restricted = {}, {}
    for m in methods:
        per_seed = {r["seed"]: _durations(r["latencies"][m], steps) for r in runs}
        pooled = kaplan_meier(sum(per_seed.values(), Durations((), ())), horizon=steps)
        restricted[m] = [kaplan_meier(d, horizon=steps).restricted_mean for d in per_seed.values()]
        latency[m] = {
            **{k: v for k, v in pooled.as_dict().items() if k != "curve"},
            "restricted_mean_per_seed": spread(restricted[m]),
        }
    paired_latency = {  # as survival.paired_restricted_mean, from the fits above
        f"belief_mix-{m}": spread(
            [a - b for a, b in zip(restricted["belief_mix"], restricted[m], strict=True)]
        )
        for m in methods
        if m != "belief_mix"
    }
    pooled_named = {
        m: {
            mark: {
                w: wilson(sum(r["named"][m][mark][w] for r in runs), len(runs) * (
                    settings.presentations - 1))
                for w in AMONG
            }
            for mark in MARKS
        }
        for m in methods
    }  # fmt: skip
    for r in runs:
        r.pop("latencies")
    return {
        "experiment": NAME,
        "settings": settings_dict(settings),
        "summary": {
            "accuracy": summary,
            "chance": chance,
            "latency": latency,
            "by_pair": {
                m: {
                    pair: {k: spread([r["by_pair"][m][pair][k] for r in runs]) for k in MARKS}
                    for pair in runs[0]["by_pair"][m]
                }
                for m in methods
            },
            "pooled_wilson": pooled_named,
            "above_chance": {
                m: {
                    mark: {
                        w: spread([r["accuracy"][m][mark][w] - chance[w] for r in runs])
                        for w in AMONG
                    }
                    for mark in MARKS
                }
                for m in methods
            },
        },
        "runs": runs,
        "figure": {"accuracy": summary},
        "paired": _paired(runs),
        "paired_readers": _paired_readers(runs),
        "paired_latency": paired_latency,
        "check": {m: spread([r["check"][m] for r in runs]) for m in runs[0]["check"]},
    }


def _paired_readers(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The model's mixture belief less each reading-only classifier, per measure, seed by
    seed."""
    others = ["sensor", "action", *READERS]
    out: dict[str, Any] = {f"belief_mix-{o}": {mark: {} for mark in MARKS} for o in others}
    for mark in MARKS:
        for w in AMONG:
            values = {m: [r["accuracy"][m][mark][w] for r in runs] for m in (*others, "belief_mix")}
            diffs, _ = paired_differences(values, "belief_mix", others)
            for o in others:
                out[f"belief_mix-{o}"][mark][w] = diffs[o]
    return out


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
    NAME,
    TwinsSettings,
    run_twins,
    headline,
    "look-alike objects: the SMC belief against reading-only readers (variant contingent)",
)

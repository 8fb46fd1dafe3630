"""Recognition baselines on the pusher (issue 16, item 2): does recognition need the SMCs?

Per seed: Fig. 5's learning phase (the decision schema, ``learn_steps`` steps, labelled, so each
object gets its own SMC set p_o^h), then a test episode with the labels withheld (phase events
``present:<label>`` hold the truth): ``presentations`` presentations of ``presentation_steps``
steps, each of the other object. docs/results.md (Recognition baselines) gives the protocol in
full and its numbers.

**Evidence** of a test step (a(t), s(t+1)) for object o, from the same learning steps:
``sensor`` p_o(s(t+1)); ``action`` p_o(s(t+1) | a(t)); ``smc1``..``smc3`` the model's
p_o^h(s(t+1) | a(t), c^h(t)) (eq. 1), read before the step is counted; ``mix`` a shrinkage
mixture over h from ``action`` up, ``q^h = (N_o(s', a, c^h) + k q^{h-1}) / (N_o(a, c^h) + k)``
with ``k`` = ``prior``; ``belief_mix`` the model's own mixture belief
(``BeliefConfig(mixture=True)``), from a copy of the learnt model per integration that takes the
test steps beside the agent (``check``: the share of scored steps on which the copies' single-h
beliefs name what ``smc1``..``smc3`` name).

Reading-only readers beside them, no actions: ``ngram1``..``ngram3`` (the k-th order chain over
the readings, shrunk with ``prior`` towards shorter contexts) and ``hmm`` (a ``hmm_states``-state
HMM fitted by Baum-Welch), :class:`sct_model.readers.ObjectReaders`.

**Integration**, the same for every evidence: ``w5``, ``w10``, ``w20`` (the sum of
``log(epsilon + p)`` over the last 5, 10 or 20 steps), ``leaky``
(``b = decay * b + (1 - decay) * p``); the largest value names the object (a tie is wrong).

**Measured** per seed, with the 95 % t interval over seeds: ``at10`` and ``at_end`` (the share
of presentations named 10 steps after the swap and at the last step), the latency's survival
curve with its median and 90th percentile, and ``misses``; ``km``: the Kaplan-Meier fit of the
pooled latencies, a miss censored at the last step (:mod:`~sensorimotor.experiments.survival`);
a seed's first presentation is left out. ``paired``: per integration, ``belief_mix`` less each
``smc`` h and less the ``best`` single h (chosen after the fact), seed by seed.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from sct_model import BeliefConfig, SMCModel
from sct_model.readers import ObjectReaders
from sensorimotor.adapters.sim.pusher import PusherWorld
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
    paired_differences,
    settings_dict,
    spread,
    stream_rng,
    with_belief,
)
from sensorimotor.experiments.parallel import Job, Runner, serial
from sensorimotor.experiments.pusher import PusherSetup, counted, logged_pusher, make_world
from sensorimotor.experiments.survival import Durations, kaplan_meier
from sensorimotor.experiments.training import StepRecord, train_pusher
from sensorimotor.services.driver import Hook, Step
from sensorimotor.services.inprocess import InProcessBrain

__all__ = ["RecognitionSettings", "run_recognition"]

NAME = "recognition"
TEST_STREAM, HMM_STREAM = 41, 42
READERS = ("ngram1", "ngram2", "ngram3", "hmm")
"""The reading-only readers (:class:`sct_model.readers.ObjectReaders`): no actions."""
EVIDENCE = ("sensor", "action", *READERS, "smc1", "smc2", "smc3", "mix")
"""Evidence the study computes from the counts and integrates itself."""
BELIEFS = ("belief_mix",)
"""The model's own beliefs (integrated by the model, a copy per integration)."""


@dataclass(frozen=True)
class RecognitionSettings:
    """Settings of the recognition baselines (module docstring)."""

    seeds: tuple[int, ...] = tuple(range(10))
    learn_steps: int = 20_000
    presentations: int = 40
    presentation_steps: int = 30
    windows: tuple[int, ...] = (5, 10, 20)
    decay: float = 0.8
    epsilon: float = 0.01
    prior: float = 2.0
    hmm_states: int = 6
    hmm_iterations: int = 100

    @classmethod
    def quick(cls) -> RecognitionSettings:
        return cls(seeds=(0, 1), learn_steps=2_000, presentations=6)

    def integrations(self) -> list[str]:
        return [*(f"w{w}" for w in self.windows), "leaky"]

    def total_steps(self) -> int:
        if self.learn_steps < 1 or self.presentations < 2 or self.presentation_steps < 10:
            raise ValueError("learn_steps >= 1, presentations >= 2, presentation_steps >= 10")
        if not self.windows or min(self.windows) < 1 or not 0 <= self.decay < 1:
            raise ValueError("windows must be >= 1, decay in [0, 1)")
        if not 0 < self.epsilon <= 1 or self.prior <= 0:
            raise ValueError("epsilon must be in (0, 1], prior > 0")
        if self.hmm_states < 1 or self.hmm_iterations < 1:
            raise ValueError("hmm_states and hmm_iterations must be >= 1")
        return len(self.seeds) * (self.learn_steps + self.presentations * self.presentation_steps)


def _latency(hits: list[bool]) -> int | None:
    """The first step (1-based) from which every step is a hit; None if the last is not."""
    if not hits[-1]:
        return None
    k = len(hits)
    while k > 0 and hits[k - 1]:
        k -= 1
    return k + 1


def _quantile(latencies: list[int | None], q: float) -> float | None:
    """The q quantile of the latencies, misses counted as never (None if it is a miss)."""
    ordered = sorted(math.inf if x is None else x for x in latencies)
    value = ordered[min(len(ordered) - 1, math.ceil(q * len(ordered)) - 1)]
    return None if math.isinf(value) else float(value)


def _named(score: dict[str, float], label: str) -> bool:
    """Whether ``label`` alone has the largest score (a tie is wrong)."""
    return all(score[label] > v for o, v in score.items() if o != label)


def _copies(model: SMCModel, settings: RecognitionSettings) -> dict[str, SMCModel]:
    """Per integration, the learnt model with that belief setting and the mixture."""
    configs = {
        **{
            f"w{w}": BeliefConfig(
                "window", window=w, epsilon=settings.epsilon, mixture=True, prior=settings.prior
            )
            for w in settings.windows
        },
        "leaky": BeliefConfig(
            "leaky", decay=settings.decay, epsilon=settings.epsilon, mixture=True,
            prior=settings.prior,
        ),
    }  # fmt: skip
    return {name: with_belief(model, config) for name, config in configs.items()}


def _one_seed(
    log: EventLog, settings: RecognitionSettings, seed: int, progress: Progress
) -> dict[str, Any]:
    setup = PusherSetup()
    world = make_world(setup)
    agent = logged_pusher(
        log, world, run=f"{NAME}-s{seed}", seed=seed, histories=(1, 2, 3),
        config={"experiment": NAME},
    )  # fmt: skip
    tally = Frequencies(world.n_actions, world.n_sensors)
    readers = ObjectReaders(
        world.n_sensors,
        hmm_states=settings.hmm_states,
        prior=settings.prior,
        iterations=settings.hmm_iterations,
    )

    def learn(record: StepRecord) -> None:
        label = record.info["object"]
        readers.learn(label, record.s)
        if label is not None:
            tally.add(label, record.decision.action, record.s)

    step = counted(learn, progress)
    train_pusher(settings.learn_steps, seed, world=world, agent=agent, on_step=step)
    step.finish()
    readers.fit(stream_rng(seed, HMM_STREAM))
    classes = setup.classes
    phase = TestPhase(agent, seed, TEST_STREAM, classes)
    test = _Test(agent, world, tally, readers, settings, phase.label, classes, progress)
    phase.drive(world, settings.presentations * settings.presentation_steps, test)
    agent.end()
    out: dict[str, Any] = {}
    for m in test.methods:
        lat = [_latency(h) for h in test.hits[m]]
        out[m] = {
            "at10": float(np.mean([h[9] for h in test.hits[m]])),
            "at_end": float(np.mean([h[-1] for h in test.hits[m]])),
            "median": _quantile(lat, 0.5),
            "p90": _quantile(lat, 0.9),
            "misses": float(np.mean([x is None for x in lat])),
            "latencies": lat,
        }
    check = {m: a / n_ if n_ else None for m, (a, n_) in test.agree.items()}
    return {"seed": seed, "run": agent.run_id, "methods": out, "check": check}


class _Test(Hook):
    """The test episode: the presentations, and every method's verdict after every step."""

    def __init__(
        self,
        agent: InProcessBrain,
        world: PusherWorld,
        tally: Frequencies,
        readers: ObjectReaders,
        settings: RecognitionSettings,
        label: str,
        classes: tuple[str, ...],
        progress: Progress,
    ) -> None:
        self.agent, self.world, self.tally, self.settings = agent, world, tally, settings
        self.readers = readers
        self.label, self.classes, self.progress = label, classes, progress
        model = agent.model
        self.methods = [f"{e}:{i}" for e in (*EVIDENCE, *BELIEFS) for i in settings.integrations()]
        self.agree = {
            f"smc{h}:{i}": [0, 0] for h in model.histories for i in settings.integrations()
        }
        self.hits: dict[str, list[list[bool]]] = {m: [] for m in self.methods}
        # the evidence runs on across swaps, as the model's belief does: right after a swap
        # the window still holds the previous object's steps (what makes recognition take time)
        self.recent: deque[dict[str, dict[str, float]]] = deque(maxlen=max(settings.windows))
        self.leaky = {e: dict.fromkeys(classes, 0.0) for e in EVIDENCE}
        self.copies: dict[str, SMCModel] = {}
        self.n = -1
        self.mine: dict[str, list[bool]] = {}
        self.p: dict[str, dict[str, float]] = {}

    def started(self, s: int, info: Info) -> None:
        self.copies = _copies(self.agent.model, self.settings)
        for copy in self.copies.values():
            copy.reset(s)
        self.readers.start(s)

    def deciding(self, t: int) -> None:
        if t % self.settings.presentation_steps:
            return
        self.n += 1
        if self.n > 0:
            self.label = str(next(c for c in self.classes if c != self.label))  # the other
            self.world.place_object(self.label)
        self.agent.phase(f"present:{self.label}")
        self.mine = {m: [] for m in self.methods}

    def stepped(self, step: Step) -> None:
        """The evidence of the step, read before the model counts it."""
        model, k_prior = self.agent.model, self.settings.prior
        a, s = step.decision.action, step.s
        p: dict[str, dict[str, float]] = {e: {} for e in EVIDENCE}
        p.update(self.readers.evidence(s, self.classes))
        for o in self.classes:
            p["sensor"][o] = self.tally.p_sensor(o, s)
            q = p["action"][o] = self.tally.p_action(o, a, s)
            for h in model.histories:
                p[f"smc{h}"][o] = model.p(h, a, s, o)
                q = (model.count(h, a, s, o) + k_prior * q) / (model.count(h, a, None, o) + k_prior)
            p["mix"][o] = q
        self.p = p

    def observed(self, step: Step) -> None:
        settings, label, classes = self.settings, self.label, self.classes
        eps, decay = settings.epsilon, settings.decay
        a, s, p, mine = step.decision.action, step.s, self.p, self.mine
        for copy in self.copies.values():
            copy.step(a, s)  # unlabelled, as the agent's: p read before it is counted
        if step.info["placed"] is not None and step.info["placed"] != label:
            self.world.place_object(label)  # the experimenter keeps presenting this class
        self.recent.append(p)
        for e in EVIDENCE:
            for o in classes:
                self.leaky[e][o] = decay * self.leaky[e][o] + (1 - decay) * p[e][o]
        for e in EVIDENCE:
            for i in settings.integrations():
                if i == "leaky":
                    score = self.leaky[e]
                else:
                    w = int(i[1:])
                    last = list(self.recent)[-w:]
                    score = {o: sum(math.log(eps + r[e][o]) for r in last) for o in classes}
                mine[f"{e}:{i}"].append(_named(score, label))
        for i, copy in self.copies.items():
            mine[f"belief_mix:{i}"].append(_named(copy.belief_values("mix"), label))
            if self.n > 0:
                for h in self.agent.model.histories:
                    own = _named(copy.belief_values(h), label)
                    tally_h = self.agree[f"smc{h}:{i}"]
                    tally_h[0] += own == mine[f"smc{h}:{i}"][-1]
                    tally_h[1] += 1
        if step.t % settings.presentation_steps == 0:
            self.progress(settings.presentation_steps)
            if self.n > 0:
                for m in self.methods:
                    self.hits[m].append(mine[m])


def _durations(latencies: list[int | None], steps: int) -> Durations:
    """Latencies as survival data: a miss is censored at the presentation's last step."""
    return Durations.of([(steps, False) if x is None else (x, True) for x in latencies])


def _survival(latencies: list[int | None], steps: int) -> list[float]:
    """Share of presentations not yet recognised k = 1..steps steps after the swap."""
    n = len(latencies)
    return [sum(1 for x in latencies if x is None or x > k) / n for k in range(1, steps + 1)]


def run_recognition(
    settings: RecognitionSettings,
    log: EventLog,
    progress: Progress = NO_PROGRESS,
    runner: Runner | None = None,
) -> Results:
    """Every seed (module docstring); per method the spread over seeds and the survival."""
    jobs = [Job(f"{NAME}-s{seed}", _one_seed, (settings, seed)) for seed in settings.seeds]
    runs = serial(runner).values(jobs, log, progress)
    summary: dict[str, Any] = {}
    survival: dict[str, list[float]] = {}
    for m in runs[0]["methods"]:
        summary[m] = {
            key: spread([r["methods"][m][key] for r in runs])
            for key in ("at10", "at_end", "median", "p90", "misses")
        }
        pooled = [x for r in runs for x in r["methods"][m]["latencies"]]
        survival[m] = [round(v, 4) for v in _survival(pooled, settings.presentation_steps)]
        summary[m]["pooled_median"] = _quantile(pooled, 0.5)
        summary[m]["pooled_p90"] = _quantile(pooled, 0.9)
        summary[m]["presentations"] = len(pooled)
        steps = settings.presentation_steps
        km = kaplan_meier(_durations(pooled, steps), horizon=steps).as_dict()
        km.pop("curve")
        summary[m]["km"] = km  # censored: the misses, at the presentation's last step
        if m.endswith(":w10"):  # per seed, for the window of the tables (a fit is slow)
            summary[m]["restricted_mean"] = spread(
                [
                    kaplan_meier(
                        _durations(r["methods"][m]["latencies"], steps), horizon=steps
                    ).restricted_mean
                    for r in runs
                ]
            )
    for r in runs:
        for v in r["methods"].values():
            v.pop("latencies")
    return {
        "experiment": NAME,
        "settings": settings_dict(settings),
        "summary": summary,
        "paired": _paired(runs, settings),
        "check": {m: spread([r["check"][m] for r in runs]) for m in runs[0]["check"]},
        "runs": runs,
        "figure": {"survival": survival, "steps": settings.presentation_steps},
    }


def _paired(runs: list[dict[str, Any]], settings: RecognitionSettings) -> dict[str, Any]:
    """Per integration: the model's mixture belief less each single h, seed by seed; ``best``:
    less the h with the best mean on each measure (chosen after the fact, which favours the
    single h)."""
    out: dict[str, Any] = {}
    hs = [e for e in EVIDENCE if e.startswith("smc")]
    for i in settings.integrations():
        rows: dict[str, dict[str, Any]] = {e: {"against": {}} for e in (*hs, "best")}
        for key in ("at10", "at_end", "misses"):  # the most named, the fewest missed
            values = {e: [r["methods"][f"{e}:{i}"][key] for r in runs] for e in (*hs, BELIEFS[0])}
            diffs, best = paired_differences(
                values, BELIEFS[0], hs, lower_is_better=key == "misses"
            )
            for e, row in rows.items():
                row["against"][key] = best if e == "best" else e
                row[key] = diffs[e]
        for e, row in rows.items():
            out[f"belief_mix-{e}:{i}"] = row
    return out


def headline(res: Results) -> list[tuple[str, str]]:
    rows = []
    for m, v in res["summary"].items():
        if not m.endswith(":w10"):
            continue
        rows.append(
            (
                m,
                f"at step 10 {fmt(v['at10'], scale=100, unit=' %')}; latency median "
                f"{v['pooled_median']}, p90 {v['pooled_p90']}; never "
                f"{fmt(v['misses'], scale=100, unit=' %')}",
            )
        )
    paired = res.get("paired", {}).get("belief_mix-best:w10")
    if paired is not None:
        rows.append(
            (
                "belief_mix - best h:w10",
                f"at step 10 {fmt(paired['at10'], scale=100, unit=' points')}; never "
                f"{fmt(paired['misses'], scale=100, unit=' points')} (paired by seed)",
            )
        )
    return rows


EXPERIMENT = Experiment(
    NAME,
    RecognitionSettings,
    run_recognition,
    headline,
    "recognition baselines: the reading alone, n-gram and HMM readers, p(s'|a), SMCs per h, "
    "the mixture over h",
)

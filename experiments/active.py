"""Active perception (issue 25): does choosing actions for what they tell speed recognition?

Two worlds, each with its own recognition protocol: the **pusher** (Fig. 5's: operant
conditioning with labelled objects for ``pusher_learn_steps`` steps, then presentations of
``pusher_presentation_steps`` = 10 steps, each of the other object) and the **twins**
(:mod:`.twins`'s: random actions for ``twins_learn_steps`` steps, the object changed every
``twins_block`` steps, labelled; then presentations of ``twins_presentation_steps`` = 30 steps,
each of another of the four). Per seed and world one run: the learning phase once, then one
test episode per **strategy** (labels withheld, phase events ``present:<label>`` hold the truth,
the same presentation order and world start for each, from the test stream of the seed):

* ``schema``: the decision schema of Fig. 2 (the paper's);
* ``active``: :class:`sct_model.active.ActivePerception` (depth 1), the swap filter's
  expected entropy of the next reading, the schema where the belief is sure;
* ``active2``: the same with a two-step lookahead (``depth=2``);
* ``random``: uniformly random actions.

The episodes follow each other in an order drawn per seed (stream ``ORDER_STREAM``): test steps
carry no label, so they count into the union the schema reads but into no object's SMC set; an
episode's decisions differ from a fresh model's only through the union counts of the test
episodes before it, and the drawn order spreads that over the strategies.

**Beliefs.** The agent's own belief is the swap filter (``BeliefConfig(method="bayes")``) with
``hazard = hazard_scale / presentation_steps`` (the experimenter's swap rate, known from the
protocol: 0.1 in the pusher, 1/30 in the twins; not tuned) and the floor ``epsilon`` = 0.1 for
it and for the active strategies (chosen on the twins' seeds 0-2 against 0.01, the window's:
with 0.01 one step no object predicted outweighs ten that one did, and the filter, unlike a
window, never forgets it). During the schema's episode a copy of
the learnt model with the paper's window belief (``window``, 10 steps,
:func:`~sensorimotor.experiments.common.with_belief`) takes the steps beside the agent, so
``schema + window`` (the paper) and ``schema + bayes`` are scored on the very same steps. Scored
at history length ``h`` (1: the best single h of Fig. 5 and of the twins, seeds 0-9), the
active strategies read their predictions there too. ``check``: the share of the active
episodes' steps at which the strategy's own belief equals the agent's bayes belief at h
(within 1e-9): they are the same filter.

**Latency.** Per presentation (the first of each episode follows its start and is left out):
the first step from which the presented object keeps the strictly largest belief to the
presentation's end (Fig. 5's steps to recognition); a presentation whose object is not ahead at
its end is a **miss**, censored at the presentation's length. Per arm: the Kaplan-Meier median
over all seeds' presentations (:mod:`.survival`), per seed the miss rate; against
``schema + window``, seed by seed: the ratio of KM medians (:func:`~.survival.paired_median_ratio`),
the difference in restricted mean latency up to the presentation's length
(:func:`~.survival.paired_restricted_mean`) and the difference in miss rate
(:func:`~sensorimotor.experiments.common.paired_differences`), each with its 95 % t interval.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sct_model import BeliefConfig, SMCModel
from sct_model.active import ActivePerception
from sensorimotor.adapters.sim.twins import TwinsWorld
from sensorimotor.adapters.world import Info
from sensorimotor.experiments.common import (
    NO_PROGRESS,
    EventLog,
    Experiment,
    KeptEvents,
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
from sensorimotor.experiments.fig5 import score_presentations
from sensorimotor.experiments.parallel import Job, Runner, serial
from sensorimotor.experiments.pusher import PusherSetup, make_world
from sensorimotor.experiments.survival import (
    Durations,
    kaplan_meier,
    paired_median_ratio,
    paired_restricted_mean,
)
from sensorimotor.experiments.training import train_pusher
from sensorimotor.experiments.twins import TwinsSettings
from sensorimotor.services.driver import Hook, Step, drive
from sensorimotor.services.inprocess import InProcessBrain

__all__ = ["ActiveSettings", "run_active"]

NAME = "active"
WORLDS = ("pusher", "twins")
STRATEGIES = ("schema", "active", "active2", "random")
ARMS = ("schema+window", "schema+bayes", "active+bayes", "active2+bayes", "random+bayes")
BASELINE = "schema+window"
ORDER_STREAM, TEST_STREAM, SWAP_STREAM = 41, 42, 43
AGREE = 1e-9


@dataclass(frozen=True)
class ActiveSettings:
    """Settings of the active-perception study (module docstring)."""

    seeds: tuple[int, ...] = tuple(range(10, 20))
    worlds: tuple[str, ...] = WORLDS
    pusher_learn_steps: int = 20_000
    """Fig. 5's operant conditioning, shortened from 40,000 steps to fit the study's time."""
    pusher_presentations: int = 60
    pusher_presentation_steps: int = 10
    twins_learn_steps: int = TwinsSettings.learn_steps
    """Random actions, the object changed every ``twins_block`` steps (the twins study's)."""
    twins_block: int = TwinsSettings.block
    twins_presentations: int = 30
    twins_presentation_steps: int = TwinsSettings.presentation_steps
    h: int = 1
    """The history length scored, and the one the active strategies predict at."""
    hazard_scale: float = 1.0
    """The swap filter's hazard is this over the presentation's length (the swap rate)."""
    epsilon: float = 0.1
    """The floor of a step's probability, in the filter and the active strategies."""
    sure: float = 0.95
    """Belief at which the active strategies hand the choice to the schema."""
    window: int = 10
    """The paper's window belief (scored beside the schema), in steps."""
    verify: bool = False

    @classmethod
    def quick(cls) -> ActiveSettings:
        return cls(
            seeds=(0, 1),
            pusher_learn_steps=600,
            pusher_presentations=4,
            twins_learn_steps=800,
            twins_presentations=3,
        )

    def learn_steps(self, world: str) -> int:
        return self.pusher_learn_steps if world == "pusher" else self.twins_learn_steps

    def presentations(self, world: str) -> int:
        return self.pusher_presentations if world == "pusher" else self.twins_presentations

    def presentation_steps(self, world: str) -> int:
        if world == "pusher":
            return self.pusher_presentation_steps
        return self.twins_presentation_steps

    def hazard(self, world: str) -> float:
        return self.hazard_scale / self.presentation_steps(world)

    def total_steps(self) -> int:
        for w in self.worlds:
            if w not in WORLDS:
                raise ValueError(f"world {w!r}; allowed: {', '.join(WORLDS)}")
            if self.presentations(w) < 2 or self.presentation_steps(w) < 1:
                raise ValueError("presentations must be >= 2 and presentation steps >= 1")
            ActivePerception(hazard=self.hazard(w), epsilon=self.epsilon, h=self.h, sure=self.sure)
        if self.twins_block < 1 or self.h not in (1, 2, 3):
            raise ValueError("twins_block must be >= 1 and h one of 1, 2, 3")
        BeliefConfig(window=self.window)
        return len(self.seeds) * sum(
            self.learn_steps(w)
            + len(STRATEGIES) * self.presentations(w) * self.presentation_steps(w)
            for w in self.worlds
        )


def strategy_name(strategy: str, settings: ActiveSettings, world: str) -> str:
    """The registered name (with settings) of a test strategy."""
    if strategy.startswith("active"):
        return ActivePerception(
            depth=2 if strategy == "active2" else 1,
            hazard=settings.hazard(world),
            epsilon=settings.epsilon,
            h=settings.h,
            sure=settings.sure,
        ).name
    return strategy


class _Presentations(Hook):
    """The test's experimenter: another object every ``steps`` steps, kept in front; per step
    the agent's belief at h (and a window copy's, for the schema; the strategy's own, to check)."""

    def __init__(
        self,
        agent: InProcessBrain,
        world: Any,
        phase: TestPhase,
        objects: Sequence[str],
        steps: int,
        h: int,
        window: BeliefConfig | None,
        progress: Progress,
    ) -> None:
        self.agent, self.world, self.phase, self.objects = agent, world, phase, objects
        self.steps, self.h, self.window, self.progress = steps, h, window, progress
        self.label = phase.label
        self.copy: SMCModel | None = None
        self.out: dict[str, list[dict[str, Any]]] = {"bayes": [], "window": []}
        self.agreed = self.checked = 0
        self._own: dict[str, float] | None = None  # the agent's belief after the last step

    def started(self, s: int, info: Info) -> None:
        if self.window is not None:
            self.copy = with_belief(self.agent.model, self.window)
            self.copy.reset(s)

    def deciding(self, t: int) -> None:
        if t % self.steps:
            return
        if t > 0:
            others = [o for o in self.objects if o != self.label]
            self.label = str(others[int(self.phase.rng.integers(len(others)))])
            self.world.place_object(self.label)
        self.agent.phase(f"present:{self.label}")
        for kind in self.out:
            self.out[kind].append({"label": self.label, "belief": {str(self.h): []}})

    def observed(self, step: Step) -> None:
        placed = step.info.get("placed")
        if placed is not None and placed != self.label:
            self.world.place_object(self.label)  # the experimenter keeps presenting this one
        model, key = self.agent.model, str(self.h)
        own = model.belief_values(self.h)
        self.out["bayes"][-1]["belief"][key].append(own)
        if self.copy is not None:
            self.copy.step(step.decision.action, step.s)  # unlabelled, as the agent's
            self.out["window"][-1]["belief"][key].append(self.copy.belief_values(self.h))
        chosen = self.agent.state.strategy
        if isinstance(chosen, ActivePerception) and self._own is not None:
            # the strategy took the step before this one in at this step's decision
            mine = chosen.belief.values(0)
            self.checked += 1
            self.agreed += all(abs(mine.get(o, 0.0) - v) <= AGREE for o, v in self._own.items())
        self._own = own
        if step.t % self.steps == 0:
            self.progress(self.steps)


class _Swaps(Hook):
    """The twins' learning phase: another object every ``block`` steps (as :mod:`.twins`)."""

    def __init__(self, world: TwinsWorld, block: int, seed: int) -> None:
        self.world, self.block = world, block
        self.order = stream_rng(seed, SWAP_STREAM)

    def stepped(self, step: Step) -> None:
        if step.t % self.block == 0:
            others = [o for o in self.world.objects if o != step.info["object"]]
            self.world.place_object(others[int(self.order.integers(len(others)))])


def _learn(
    log: EventLog, settings: ActiveSettings, world_name: str, seed: int, progress: Progress
) -> tuple[InProcessBrain, Any, tuple[str, ...]]:
    """The run's agent after its learning phase, its world and the objects."""
    belief = BeliefConfig("bayes", hazard=settings.hazard(world_name), epsilon=settings.epsilon)
    run = f"{NAME}-{world_name}-s{seed}"
    config = {"experiment": NAME, "phase": "learn"}
    if world_name == "pusher":
        setup = PusherSetup()
        world: Any = make_world(setup)
        agent = make_agent(
            log, world, run=run, seed=seed, histories=(1, 2, 3),
            config={"strategy": "schema", **config}, belief=belief,
        )  # fmt: skip
        train_pusher(settings.pusher_learn_steps, seed, world=world, agent=agent)
        objects: tuple[str, ...] = tuple(setup.classes)
    else:
        protocol = TwinsSettings()
        world = TwinsWorld(noise=protocol.noise, resist=protocol.resist)
        agent = make_agent(
            log, world, run=run, seed=seed, histories=(1, 2, 3),
            config={"strategy": "random", **config}, belief=belief,
        )  # fmt: skip
        swaps = _Swaps(world, settings.twins_block, seed)
        drive(world, agent, settings.twins_learn_steps, [swaps], seed=seed, raw=False)
        objects = tuple(world.objects)
    progress(settings.learn_steps(world_name))
    return agent, world, objects


def _latencies(presentations: list[dict[str, Any]], h: int) -> Durations:
    """Fig. 5's steps to recognition, a miss censored at its presentation's length."""
    return Durations.of(score_presentations(presentations, [h])[str(h)].get("durations", []))


def _one_run(
    log: EventLog, settings: ActiveSettings, world_name: str, seed: int, progress: Progress
) -> dict[str, Any]:
    kept = KeptEvents(log, settings.verify)
    agent, world, objects = _learn(log, settings, world_name, seed, progress)
    order = [STRATEGIES[i] for i in stream_rng(seed, ORDER_STREAM).permutation(len(STRATEGIES))]
    steps = settings.presentation_steps(world_name)
    durations: dict[str, Durations] = {}
    check: dict[str, float | None] = {}
    for strategy in order:
        agent.phase(strategy=strategy_name(strategy, settings, world_name))
        phase = TestPhase(agent, seed, TEST_STREAM, objects)
        window = BeliefConfig(window=settings.window) if strategy == "schema" else None
        hook = _Presentations(agent, world, phase, objects, steps, settings.h, window, progress)
        phase.drive(world, settings.presentations(world_name) * steps, hook)
        durations[f"{strategy}+bayes"] = _latencies(hook.out["bayes"], settings.h)
        if window is not None:
            durations["schema+window"] = _latencies(hook.out["window"], settings.h)
        if strategy.startswith("active"):
            check[strategy] = hook.agreed / hook.checked if hook.checked else None
    agent.end()
    return {
        "seed": seed,
        "run": agent.run_id,
        "order": order,
        "durations": {
            arm: {"steps": list(d.steps), "observed": list(d.observed)}
            for arm, d in durations.items()
        },
        "check": check,
        "verify_share": kept.verify_share(agent),
    }


def _durations(run: dict[str, Any], arm: str) -> Durations:
    d = run["durations"][arm]
    return Durations(tuple(d["steps"]), tuple(d["observed"]))


def summarize(runs: Sequence[dict[str, Any]], steps: int) -> dict[str, Any]:
    """Per arm the pooled Kaplan-Meier fit and the miss rate per seed; against the paper's
    schema + window (and against schema + bayes; the active ones against random + bayes, and
    depth 2 against depth 1) the paired median ratio, restricted-mean difference and miss-rate
    difference (module docstring)."""
    per_seed = {arm: {r["seed"]: _durations(r, arm) for r in runs} for arm in ARMS}
    misses = {
        arm: [1.0 - float(np.mean(per_seed[arm][r["seed"]].observed)) for r in runs] for arm in ARMS
    }
    arms: dict[str, Any] = {}
    for arm in ARMS:
        pooled = Durations((), ())
        for r in runs:
            pooled = pooled + per_seed[arm][r["seed"]]
        fit = kaplan_meier(pooled, horizon=steps)
        arms[arm] = {
            "km": fit.as_dict(),
            "miss_rate": spread(misses[arm]),
            "median_per_seed": spread(
                [kaplan_meier(per_seed[arm][r["seed"]], horizon=steps).median for r in runs]
            ),
        }
    paired: dict[str, Any] = {}
    pairs = [(arm, against) for against in (BASELINE, "schema+bayes") for arm in ARMS]
    pairs = [(a, b) for a, b in pairs if a != b and not (b == "schema+bayes" and a == BASELINE)]
    pairs += [("active+bayes", "random+bayes"), ("active2+bayes", "random+bayes")]
    pairs += [("active2+bayes", "active+bayes")]
    for arm, against in pairs:
        diffs, _ = paired_differences(misses, arm, [against], lower_is_better=True)
        paired[f"{arm} vs {against}"] = {
            "median_ratio": paired_median_ratio(per_seed[arm], per_seed[against], horizon=steps),
            "restricted_mean_difference": paired_restricted_mean(
                per_seed[arm], per_seed[against], horizon=steps
            ),
            "miss_rate_difference": diffs[against],
        }
    return {"arms": arms, "paired": paired}


def run_active(
    settings: ActiveSettings,
    log: EventLog,
    progress: Progress = NO_PROGRESS,
    runner: Runner | None = None,
) -> Results:
    """Every world and seed (module docstring)."""
    settings.total_steps()  # refuses bad settings before any run
    summary: dict[str, Any] = {}
    runs: dict[str, list[dict[str, Any]]] = {}
    jobs = [
        Job(f"{NAME}-{world}-s{seed}", _one_run, (settings, world, seed))
        for world in settings.worlds
        for seed in settings.seeds
    ]
    done = iter(serial(runner).values(jobs, log, progress))
    for world in settings.worlds:
        runs[world] = [next(done) for _ in settings.seeds]
        summary[world] = summarize(runs[world], settings.presentation_steps(world))
        summary[world]["hazard"] = settings.hazard(world)
        summary[world]["check"] = {
            s: spread([r["check"][s] for r in runs[world]]) for s in ("active", "active2")
        }
        summary[world]["verify_share"] = spread([r["verify_share"] for r in runs[world]])
    return {
        "experiment": NAME,
        "settings": settings_dict(settings),
        "summary": summary,
        "runs": runs,
        "figure": {w: {a: summary[w]["arms"][a]["km"]["curve"] for a in ARMS} for w in summary},
    }


def _median(km: dict[str, Any]) -> str:
    lo, hi = km["median_ci95"]
    m = km["median"]
    text = "not reached" if m is None else f"{m:g}"
    return f"{text} [{'?' if lo is None else f'{lo:g}'}, {'?' if hi is None else f'{hi:g}'}]"


def headline(res: Results) -> list[tuple[str, str]]:
    rows = []
    for world, s in res["summary"].items():
        for arm in ARMS:
            a = s["arms"][arm]
            rows.append(
                (
                    f"{world}: {arm}: KM median latency, misses",
                    f"{_median(a['km'])} steps; {fmt(a['miss_rate'], scale=100, unit=' %')}",
                )
            )
        for arm in ("active+bayes", "active2+bayes"):
            p = s["paired"][f"{arm} vs {BASELINE}"]
            ratio = p["median_ratio"]
            ci = ratio["ci95"]
            ci_text = "" if ci is None else f" [{ci[0]:.2f}, {ci[1]:.2f}]"
            rows.append(
                (
                    f"{world}: {arm} / {BASELINE}: median ratio (paired by seed)",
                    f"{ratio['ratio']:.2f}{ci_text}",
                )
            )
    return rows


EXPERIMENT = Experiment(
    NAME,
    ActiveSettings,
    run_active,
    headline,
    "active perception: expected-entropy actions and the swap filter",
)

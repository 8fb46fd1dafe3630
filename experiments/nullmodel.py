"""A null model for Fig. 3c (issue 16, item 5): is the growth of object-specific SMCs with h
more than sparsity?

Fig. 3c's share of object-specific SMCs (of the distinct SMCs (c^h, a, s(t+1)) observed with
an object, those observed with exactly one) grows with h. But longer contexts are seen fewer
times each, and an SMC seen once is specific to whichever object was in view: sparsity alone
makes the share grow. The null keeps the sensorimotor data and breaks its link to the
objects: the object labels of the steps are cut into blocks of ``block`` steps and the blocks
shuffled (so each object keeps its share of the steps and its labels stay in runs as long as
before), ``permutations`` times per seed.

Protocol per seed: Fig. 3's exploration (the arena, the pole at -pi, ``explore_steps`` random
steps, labelled as Fig. 3 labels them: the object in view at the end of a step, else at its
start), logged. The shares are computed from the steps of that run (the same SMC keys as the
model's, checked against the model for the true labels). Measured per seed and h: the share
with the true labels, the mean share under the null, and their difference (the excess); then
the 95 % t interval of the excess over seeds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from sensorimotor.adapters.sim.arena import ArenaGeometry, ArenaWorld
from sensorimotor.adapters.world import Info
from sensorimotor.experiments import common
from sensorimotor.experiments.common import NO_PROGRESS, EventLog, Experiment, Progress, Results
from sensorimotor.experiments.fig3 import object_in_view, specificity
from sensorimotor.experiments.parallel import Job, Runner, serial
from sensorimotor.services.driver import Hook, Step, drive

__all__ = ["NullSettings", "run_null", "shares"]

NAME = "nullmodel"
NULL_STREAM = 51
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class NullSettings:
    """Settings of the null model (module docstring)."""

    seeds: tuple[int, ...] = tuple(range(10))
    explore_steps: int = 10_000
    histories: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    block: int = 500
    permutations: int = 20

    @classmethod
    def quick(cls) -> NullSettings:
        return cls(seeds=(0, 1), explore_steps=2_000, block=200, permutations=5)

    def total_steps(self) -> int:
        if self.explore_steps < 10 or self.block < 1 or self.permutations < 1:
            raise ValueError("explore_steps must be >= 10, block and permutations >= 1")
        if not self.histories or min(self.histories) < 1:
            raise ValueError("histories must be >= 1")
        return len(self.seeds) * self.explore_steps


def shares(
    s: IntArray, a: IntArray, labels: IntArray, h: int, n_sensors: int, n_actions: int
) -> float | None:
    """The share of object-specific SMCs of history length ``h``: ``s`` holds s(0..T), ``a``
    a(0..T-1), ``labels[t]`` the object code of step t (0 or 1; -1 none)."""
    T = len(a)
    if h >= T:
        return None
    key = np.zeros(T - h, dtype=np.int64)
    for k in range(h + 2):  # s(t-h) .. s(t+1)
        key = key * n_sensors + s[k : T - h + k]
    for k in range(h + 1):  # a(t-h) .. a(t)
        key = key * n_actions + a[k : T - h + k]
    lab = labels[h:]
    seen = lab >= 0
    pairs = np.unique(key[seen] * 2 + lab[seen])
    keys, counts = np.unique(pairs // 2, return_counts=True)
    return float((counts == 1).sum() / len(keys)) if len(keys) else None


def _block_shuffle(labels: IntArray, block: int, rng: np.random.Generator) -> IntArray:
    blocks = [labels[i : i + block] for i in range(0, len(labels), block)]
    order = rng.permutation(len(blocks))
    return np.concatenate([blocks[i] for i in order])


class _Steps(Hook):
    """The exploration's s(0..T), a(0..T-1) and the object code of each step."""

    CODES: ClassVar[dict[str, int]] = {"pole": 0, "wall": 1}

    def __init__(self) -> None:
        self.sensors: list[int] = []
        self.actions: list[int] = []
        self.labels: list[int] = []

    def started(self, s: int, info: Info) -> None:
        self.sensors.append(s)

    def observed(self, step: Step) -> None:
        label = object_in_view(step.info_before, step.info)
        self.sensors.append(step.s)
        self.actions.append(step.decision.action)
        self.labels.append(-1 if label is None else self.CODES[label])


def _one_seed(log: EventLog, settings: NullSettings, seed: int, progress: Progress) -> Any:
    world = ArenaWorld(geometry=ArenaGeometry(), rewarded=None)
    agent = common.make_agent(
        log,
        world,
        run=f"{NAME}-s{seed}",
        seed=seed,
        histories=settings.histories,
        config={"strategy": "random", "phase": "explore", "experiment": NAME},
        belief=None,
    )
    steps = _Steps()
    drive(world, agent, settings.explore_steps, [steps], seed=seed, label=object_in_view, raw=False)
    agent.end()
    progress(settings.explore_steps)
    S, A, L = (np.array(x, dtype=np.int64) for x in (steps.sensors, steps.actions, steps.labels))
    nS, nA = world.n_sensors, world.n_actions
    model = agent.model
    rng = common.stream_rng(seed, NULL_STREAM)
    nulls = [_block_shuffle(L, settings.block, rng) for _ in range(settings.permutations)]
    out = {}
    for h in settings.histories:
        real = shares(S, A, L, h, nS, nA)
        check = specificity(model, h)["share"]
        if real is None or check is None or abs(real - check) > 1e-12:
            raise AssertionError(f"h={h}: the share from the steps {real} != the model's {check}")
        null = [shares(S, A, perm, h, nS, nA) for perm in nulls]
        mean_null = float(np.mean([x for x in null if x is not None]))
        out[str(h)] = {"real": real, "null": mean_null, "excess": real - mean_null}
    return {"seed": seed, "run": agent.run_id, "shares": out}


def run_null(
    settings: NullSettings,
    log: EventLog,
    progress: Progress = NO_PROGRESS,
    runner: Runner | None = None,
) -> Results:
    """Every seed (module docstring); per h the spread over seeds of real, null and excess."""
    jobs = [Job(f"{NAME}-s{seed}", _one_seed, (settings, seed)) for seed in settings.seeds]
    runs = serial(runner).values(jobs, log, progress)
    summary = {
        str(h): {
            key: common.spread([r["shares"][str(h)][key] for r in runs])
            for key in ("real", "null", "excess")
        }
        for h in settings.histories
    }
    excludes = {
        h: bool(v["excess"]["ci95"] and v["excess"]["ci95"][0] > 0) for h, v in summary.items()
    }
    return {
        "experiment": NAME,
        "settings": common.settings_dict(settings),
        "summary": {"shares": summary, "excess_interval_above_0": excludes},
        "runs": runs,
        "figure": {"shares": summary},
    }


def headline(res: Results) -> list[tuple[str, str]]:
    rows = []
    for h, v in res["summary"]["shares"].items():
        rows.append(
            (
                f"h={h}: true / null / excess",
                " / ".join(
                    common.fmt(v[key], scale=100, unit=" %") for key in ("real", "null", "excess")
                ),
            )
        )
    return rows


EXPERIMENT = Experiment(
    NAME, NullSettings, run_null, headline, "a null model for Fig. 3c: block-permuted labels"
)

"""What moves Fig. 6's can/box ratio (issue 16, item 6): the exploitation criterion and the world.

The paper's exploration lasts about 3,000 iterations with the box and 11,000 with the can (III-B-3);
this study asks how much of the gap to Fig. 6's measured ratio is the criterion and how much the
simulated world (the numbers: docs/results.md, "What moves the can/box ratio").

**Criteria**, evaluated on the same runs, per class, in steps with that class in front until first
met: ``mode<share>@<n>`` (every ``shares`` x ``windows``): at least ``share`` of the last ``n``
decisions with the class in front made for reward (``mode0.5@1000`` is Fig. 6's);
``runs<r>@<m>`` (every ``run_lengths`` x ``run_medians``): the median over the last ``m`` windows
of ``window`` steps of the most rewards in a row with the class in front is at least ``r`` (about
5 while exploring, so ``r`` = 10 is "doubled").

**Cells** (``cells``): ``default`` is Fig. 6's world; any other names the parameters that differ,
``name=value`` joined by ``+``: ``slip_scale``, ``jitter_cm``, ``variance_threshold`` (cm²); the
sonar's ``noise_cm``, ``oblique_noise_cm``, ``max_incidence_deg``; the objects' ``can_radius_cm``,
``box_width_cm``, ``box_tilt_deg``; the table's ``friction_decel`` (cm/s²), ``push_distance_cm``.

Each run (cell, seed) is Fig. 6's conditioning, logged as ``sensitivity-<cell>-s<seed>`` (the
cell's parameters in the run event's config), for at most ``max_steps`` steps (``stop_early``:
until every criterion is met for both classes; a criterion not met is counted missing). Per cell
and criterion: the box's and the can's steps and the can/box ratio per seed, each a mean with its
95 % t interval over seeds; the same over the ``held_out`` seeds apart from the ``tuning`` ones
(``tuned_on``: the seeds the cells and criteria were chosen on, seed 0 for the defaults).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from sensorimotor.adapters.sim.objects import OBJECT_CATALOGUE, ObjectSpec
from sensorimotor.adapters.sim.observer import PusherObserver
from sensorimotor.adapters.sim.pusher import PusherWorld
from sensorimotor.adapters.sim.slip import SlipConfig
from sensorimotor.adapters.sim.sonar import SonarConfig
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
from sensorimotor.experiments.pusher import counted, logged_pusher, side_rules
from sensorimotor.experiments.training import StepRecord, train_pusher

__all__ = ["CriteriaTally", "SensitivitySettings", "parse_cell", "run_sensitivity", "world_of"]

NAME = "sensitivity"
CLASSES = ("can", "box")
PRIMARY = "mode0.5@1000"
"""Fig. 6's criterion."""

PARAMETERS: dict[str, str] = {
    "slip_scale": "x the default slip (SlipConfig.sd and reversal_loss_cm)",
    "jitter_cm": "placement noise (PusherGeometry.placement_jitter_cm)",
    "variance_threshold": "cm², between even and uneven (footnote 1)",
    "noise_cm": "SonarConfig.noise_cm",
    "oblique_noise_cm": "SonarConfig.oblique_noise_cm",
    "max_incidence_deg": "SonarConfig.max_incidence_deg",
    "can_radius_cm": "the can's radius (3.3)",
    "box_width_cm": "the box's face towards the robot (8; depth 5)",
    "box_tilt_deg": "the box's largest placement angle (20)",
    "friction_decel": "PusherGeometry.friction_decel_cm_s2",
    "push_distance_cm": "PusherGeometry.push_distance_cm",
}
"""The world parameters a cell may set, and what they are."""


def parse_cell(cell: str) -> dict[str, float]:
    """``"default"`` -> {}; ``"a=1+b=2"`` -> {"a": 1.0, "b": 2.0} (names of :data:`PARAMETERS`)."""
    if cell == "default":
        return {}
    out: dict[str, float] = {}
    for part in cell.split("+"):
        name, sep, value = part.partition("=")
        if not sep or name not in PARAMETERS:
            allowed = ", ".join(PARAMETERS)
            raise ValueError(f"cell {cell!r}: give default or name=value with a name of {allowed}")
        try:
            out[name] = float(value)
        except ValueError:
            raise ValueError(f"cell {cell!r}: {value!r} is not a number") from None
    return out


def world_of(cell: str) -> PusherWorld:
    """The pusher of Fig. 6 with the parameters of ``cell`` changed (module docstring)."""
    p = parse_cell(cell)
    if any(v < 0 for v in p.values()):
        raise ValueError(f"cell {cell!r}: values must be >= 0")
    base_slip = SlipConfig()
    scale = p.get("slip_scale", 1.0)
    slip = replace(
        base_slip, sd=base_slip.sd * scale, reversal_loss_cm=base_slip.reversal_loss_cm * scale
    )
    world = PusherWorld(classes=CLASSES)
    geometry = replace(
        world.geometry,
        placement_jitter_cm=p.get("jitter_cm", world.geometry.placement_jitter_cm),
        friction_decel_cm_s2=p.get("friction_decel", world.geometry.friction_decel_cm_s2),
        push_distance_cm=p.get("push_distance_cm", world.geometry.push_distance_cm),
    )
    sonar = SonarConfig()
    sonar = replace(
        sonar,
        noise_cm=p.get("noise_cm", sonar.noise_cm),
        oblique_noise_cm=p.get("oblique_noise_cm", sonar.oblique_noise_cm),
        max_incidence_deg=p.get("max_incidence_deg", sonar.max_incidence_deg),
    )
    can, box = OBJECT_CATALOGUE["can"], OBJECT_CATALOGUE["box"]
    if "can_radius_cm" in p:
        can = replace(can, radius=p["can_radius_cm"])
    if "box_width_cm" in p:
        w, d = p["box_width_cm"] / 2, 2.5
        box = replace(box, vertices=((-w, -d), (w, -d), (w, d), (-w, d)))
    if "box_tilt_deg" in p:
        box = replace(box, max_tilt_deg=p["box_tilt_deg"])
    objects: dict[str, ObjectSpec] = {"can": can, "box": box}
    return PusherWorld(
        classes=CLASSES,
        observer=PusherObserver(rules=side_rules(CLASSES)),
        slip=slip,
        sonar=sonar,
        geometry=geometry,
        variance_threshold=p.get("variance_threshold", 0.2),
        objects=objects,
    )


def _name(x: float) -> str:
    return f"{x:g}"


class CriteriaTally:
    """Watches every criterion per class as the steps come (an ``on_step`` hook); ``met[c][l]``
    is (steps with class ``l`` in front, step of the run) when criterion ``c`` was first met."""

    def __init__(
        self,
        windows: Sequence[int],
        shares: Sequence[float],
        run_lengths: Sequence[int],
        run_medians: Sequence[int],
        window: int,
        labels: Sequence[str] = CLASSES,
    ) -> None:
        self.labels = tuple(labels)
        self.windows, self.shares = tuple(windows), tuple(shares)
        self.run_lengths, self.run_medians = tuple(run_lengths), tuple(run_medians)
        self.window = window
        self.mode_keys = {
            (n, q): f"mode{_name(q)}@{n}" for n in self.windows for q in self.shares
        }  # fmt: skip
        self.run_keys = {(r, m): f"runs{r}@{m}" for r in self.run_lengths for m in self.run_medians}
        self.met: dict[str, dict[str, tuple[int, int]]] = {
            k: {} for k in [*self.mode_keys.values(), *self.run_keys.values()]
        }
        self.class_steps = dict.fromkeys(self.labels, 0)
        longest = max(self.windows)
        self._recent = {label: deque[bool](maxlen=longest) for label in self.labels}
        self._sums = {label: dict.fromkeys(self.windows, 0) for label in self.labels}
        self._run: tuple[str | None, int] = (None, 0)
        self._longest = dict.fromkeys(self.labels, 0)
        self._history: dict[str, list[int]] = {label: [] for label in self.labels}
        self._t = 0

    def __call__(self, step: StepRecord) -> None:
        self._t = step.t
        label = step.info["object"]
        rewarded = step.feedback == 1
        last, n = self._run
        n = (n + 1 if last == label else 1) if rewarded else 0
        self._run = (label, n)
        if label in self.class_steps:
            self.class_steps[label] += 1
            self._longest[label] = max(self._longest[label], n)
            self._mode(label, step.decision.mode == "reward")
        if step.t % self.window == 0:
            self._window_end()
            self._run = (None, 0)  # a run is counted within its window, as in Fig. 6

    def _mode(self, label: str, rewarding: bool) -> None:
        recent, sums = self._recent[label], self._sums[label]
        size = len(recent)
        for n in self.windows:  # the decision leaving each window (before this one is added)
            if size >= n:
                sums[n] -= recent[size - n]
        recent.append(rewarding)
        for n in self.windows:
            sums[n] += rewarding
            if len(recent) < n:
                continue
            for q in self.shares:
                key = self.mode_keys[(n, q)]
                if label not in self.met[key] and sums[n] >= q * n:
                    self.met[key][label] = (self.class_steps[label], self._t)

    def _window_end(self) -> None:
        for label in self.labels:
            history = self._history[label]
            history.append(self._longest[label])
            self._longest[label] = 0
            for (r, m), key in self.run_keys.items():
                if label in self.met[key] or len(history) < m:
                    continue
                if float(np.median(history[-m:])) >= r:
                    self.met[key][label] = (self.class_steps[label], self._t)

    def done(self) -> bool:
        """Every criterion met for every class."""
        return all(len(met) == len(self.labels) for met in self.met.values())


@dataclass(frozen=True)
class SensitivitySettings:
    """Settings of the sensitivity study (module docstring)."""

    seeds: tuple[int, ...] = tuple(range(10))
    cells: tuple[str, ...] = (
        "default",
        "box_tilt_deg=0",
        "variance_threshold=0.8",
        "box_tilt_deg=0+variance_threshold=0.8",
        "variance_threshold=0.05",
        "oblique_noise_cm=2",
    )
    """The cells that moved the ratio most in a look at seed 0 (docs/results.md has more)."""
    tuned_on: tuple[int, ...] = (0,)
    """The seeds the cells and the criteria were chosen on: reported apart from the others."""
    max_steps: int = 40_000
    windows: tuple[int, ...] = (500, 1000, 2000)
    shares: tuple[float, ...] = (0.3, 0.5, 0.7)
    run_lengths: tuple[int, ...] = (10, 15)
    run_medians: tuple[int, ...] = (3, 5)
    window: int = 500
    histories: tuple[int, ...] = (1, 2, 3)
    stop_early: bool = True
    verify: bool = True
    """Refold each run with decision checking (``sct replay --verify`` in process)."""

    @classmethod
    def quick(cls) -> SensitivitySettings:
        return cls(
            seeds=(0, 1),
            cells=("default", "box_tilt_deg=0"),
            max_steps=2_500,
            windows=(200, 500),
            shares=(0.3, 0.5),
            run_lengths=(3,),
            run_medians=(2,),
            window=250,
        )

    def total_steps(self) -> int:
        for cell in self.cells:
            parse_cell(cell)
        if self.max_steps < 1 or self.window < 1:
            raise ValueError("max_steps and window must be >= 1")
        if not self.windows or min(self.windows) < 1:
            raise ValueError("windows must be >= 1")
        if not self.shares or not all(0 < q <= 1 for q in self.shares):
            raise ValueError("shares must be in (0, 1]")
        if min(self.run_medians, default=1) < 1 or min(self.run_lengths, default=1) < 1:
            raise ValueError("run_lengths and run_medians must be >= 1")
        return len(self.cells) * len(self.seeds) * self.max_steps


def _one_run(
    log: EventLog, settings: SensitivitySettings, cell: str, seed: int, progress: Progress
) -> dict[str, Any]:
    world = world_of(cell)
    kept = KeptEvents(log, settings.verify)
    agent = logged_pusher(
        log, world, run=f"{NAME}-{cell}-s{seed}", seed=seed, histories=settings.histories,
        config={"experiment": NAME, "cell": cell, "parameters": parse_cell(cell)},
    )  # fmt: skip
    tally = CriteriaTally(
        settings.windows, settings.shares, settings.run_lengths, settings.run_medians,
        settings.window,
    )  # fmt: skip
    step = counted(tally, progress)
    stop: Callable[[], bool] | None = tally.done if settings.stop_early else None
    figures = train_pusher(
        settings.max_steps, seed, world=world, agent=agent, window=settings.window,
        on_step=step, stop=stop,
    )  # fmt: skip
    step.finish()
    agent.end()
    verify = kept.verify_share(agent)
    model = agent.model
    return {
        "seed": seed,
        "run": agent.run_id,
        "steps": figures["steps"],
        "class_steps": dict(tally.class_steps),
        "met": {
            key: {label: list(met[label]) if label in met else None for label in CLASSES}
            for key, met in tally.met.items()
        },
        "contexts_h3": {label: model.n_contexts(3, label) for label in model.object_labels}
        if 3 in model.histories
        else {},
        "verify_share": verify,
    }


def _ratio(run: dict[str, Any], key: str) -> float | None:
    can, box = run["met"][key]["can"], run["met"][key]["box"]
    return None if can is None or box is None else can[0] / box[0]


def _steps(runs: list[dict[str, Any]], key: str, label: str) -> list[float | None]:
    return [None if r["met"][key][label] is None else r["met"][key][label][0] for r in runs]


def _criterion(runs: list[dict[str, Any]], key: str) -> dict[str, Any]:
    ratios = [_ratio(r, key) for r in runs]
    return {
        "box": spread(_steps(runs, key, "box")),
        "can": spread(_steps(runs, key, "can")),
        "ratio": spread(ratios),
        "log_ratio": spread([None if x is None else math.log(x) for x in ratios]),
    }


def _cell_summary(
    cell: str, runs: list[dict[str, Any]], keys: list[str], tuned_on: Sequence[int] = ()
) -> dict[str, Any]:
    tuned = set(tuned_on)
    parts = {
        "held_out": [r for r in runs if r["seed"] not in tuned],
        "tuning": [r for r in runs if r["seed"] in tuned],
    }
    criteria = {}
    for key in keys:
        criteria[key] = _criterion(runs, key)
        for part, mine in parts.items():
            criteria[key][part] = {"seeds": [r["seed"] for r in mine], **_criterion(mine, key)}
    return {
        "cell": cell,
        "parameters": parse_cell(cell),
        "criteria": criteria,
        "steps": spread([r["steps"] for r in runs]),
        "contexts_h3": {
            label: spread([r["contexts_h3"].get(label) for r in runs]) for label in CLASSES
        },
        "verify_share": spread([r["verify_share"] for r in runs]),
    }


def run_sensitivity(
    settings: SensitivitySettings,
    log: EventLog,
    progress: Progress = NO_PROGRESS,
    runner: Runner | None = None,
) -> Results:
    """Every cell for every seed; per cell and criterion the box's and the can's steps and
    their ratio, with 95 % t intervals over seeds."""
    runs: dict[str, list[dict[str, Any]]] = {}
    table = []
    keys: list[str] = []
    jobs = [
        Job(f"{NAME}-{cell}-s{s}", _one_run, (settings, cell, s))
        for cell in settings.cells
        for s in settings.seeds
    ]
    done = iter(serial(runner).values(jobs, log, progress))
    for cell in settings.cells:
        runs[cell] = [next(done) for _ in settings.seeds]
        keys = list(runs[cell][0]["met"]) if runs[cell] else keys
        table.append(_cell_summary(cell, runs[cell], keys, settings.tuned_on))
    return {
        "experiment": NAME,
        "settings": settings_dict(settings),
        "summary": {"cells": table, "criteria": keys, "primary": _primary(settings)},
        "runs": runs,
    }


def _primary(settings: SensitivitySettings) -> str:
    """Fig. 6's criterion when it is among the settings', else the first share criterion."""
    if 1000 in settings.windows and 0.5 in settings.shares:
        return PRIMARY
    return f"mode{_name(settings.shares[0])}@{settings.windows[0]}"


def _strictest_runs(settings: dict[str, Any]) -> str | None:
    """The run criterion with the longest runs over the most windows (the paper's reading)."""
    if not settings.get("run_lengths") or not settings.get("run_medians"):
        return None
    return f"runs{max(settings['run_lengths'])}@{max(settings['run_medians'])}"


def _row(values: dict[str, Any]) -> str:
    def mean(v: dict[str, Any]) -> str:
        if v.get("mean") is None:
            return "not met"
        missing = f" ({v['missing']} not met)" if v.get("missing") else ""
        return f"{v['mean']:,.0f}{missing}"

    text = (
        f"box {mean(values['box'])}, can {mean(values['can'])}; "
        f"can/box {fmt(values['ratio'], digits=2)}"
    )
    held = values.get("held_out")
    if held and values.get("tuning", {}).get("seeds"):
        text += f"; held-out seeds only {fmt(held['ratio'], digits=2)}"
    return text


def headline(res: Results) -> list[tuple[str, str]]:
    s = res["summary"]
    primary = s["primary"]
    rows = []
    default = next((c for c in s["cells"] if c["cell"] == "default"), None)
    if default is not None:
        rows += [(f"default, {key}", _row(v)) for key, v in default["criteria"].items()]
    chosen = [primary, *[k for k in s["criteria"] if k == _strictest_runs(res["settings"])]]
    rows += [
        (f"{c['cell']}, {key}", _row(c["criteria"][key]))
        for c in s["cells"]
        if c["cell"] != "default"
        for key in chosen
    ]
    verify = [c["verify_share"] for c in s["cells"]]
    checked = [v for v in verify if v.get("mean") is not None]
    rows.append(
        (
            "replay --verify share",
            "not checked (--no-verify)"
            if not checked
            else f"{min(v['min'] for v in checked) * 100:.1f} % (lowest of "
            f"{sum(v['n'] for v in checked)} runs)",
        )
    )
    return rows


EXPERIMENT = Experiment(
    NAME,
    SensitivitySettings,
    run_sensitivity,
    headline,
    "Fig. 6's can/box ratio under other exploitation criteria and world parameters",
)

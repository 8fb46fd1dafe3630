"""Operant conditioning of the simulated pusher, in process (Maye & Engel, ICRA 2011, III-B-3).

:func:`train_pusher` runs :class:`~sensorimotor.adapters.sim.pusher.PusherWorld` with an in-process
agent (the fold of its own events, deciding by the decision schema of Fig. 2 or another strategy, as
the service does) and returns the figures of the experiment: objects pushed per class and side, the
share pushed to the correct side over time windows, when the exploitation phase starts for each
class, and the SMC counts. :func:`train_pusher_seeds` repeats it over seeds and summarises.

Figures, all plain values (JSON-friendly but for the int keys of ``smcs``):

* ``pushes``: ``{label: {"left": n, "right": n}}``, objects pushed away; ``correct_side``:
  ``{label: side}`` from the observer's rules; ``correct_share``: share of the pushes that went
  to the correct side (None without pushes). Here and below, pushes and shares count only the
  classes that have a rule (the others have no correct side).
* ``windows``: one dict per ``window`` steps: ``end`` (steps done), ``pushes``, ``correct``,
  ``share``, ``rewards``, ``penalties``, ``modes`` (decisions per mode),
  ``longest_reward_run`` (most rewards in a row within the window) and
  ``longest_reward_run_by_class`` (``{label: n}``: most rewards in a row with that class in
  front, a run broken by any unrewarded step or a change of class; Fig. 6).
* ``exploitation_start``: per class, the step at which at least ``exploit_share`` of the last
  ``exploit_window`` decisions taken with that class in front were made for reward (mode
  ``"reward"`` of the schema: the switch from exploration to exploitation, II-C), or None;
  ``class_steps_to_exploitation``: the same moment counted in steps with that class in front
  (the paper's "3.000 epochs with the cardboard box and 11.000 iterations with the can");
  ``class_steps``: the steps with each class in front in the whole run (where a class never
  got there, its time is censored at this count).
* ``exploitation``: ``start`` (the later of the classes' starts, None until all have started),
  ``steps``, ``pushes``, ``correct``, ``share`` and ``pushes_per_1000`` from then on.
* ``rewards``, ``penalties``: totals; ``smcs``: ``{h: number of distinct SMCs}``;
  ``smcs_per_object``: ``{label: {h: n}}``.

Seeding: the world is reset with ``seed``; decisions come from ``Fold.act`` with
``DecisionRNG(seed).at(episode, t)``, the service's scheme, so the same seed gives the same
decisions here, in ``sct experiment`` and under ``sct sim pusher``. The same seed gives the
same figures.

The loop is :func:`sensorimotor.services.driver.drive`; the agent an
:class:`~sensorimotor.services.inprocess.InProcessBrain`: by default one whose events stay in memory
(nothing kept); the experiments of :mod:`experiments` pass one that writes its events to their
log. ``on_step`` sees every step (:class:`StepRecord`) for figures of one's own.

What it measures over seeds is in docs/results.md (Fig. 6, ``sct experiment fig6``).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sct_model import SMCModel, Strategy
from sensorimotor.adapters.sim.pusher import PusherWorld
from sensorimotor.experiments.common import AGENT, EventLog
from sensorimotor.experiments.survival import time_to_event
from sensorimotor.services.driver import Hook, RunReport, Step, drive, run_event
from sensorimotor.services.inprocess import InProcessBrain

__all__ = [
    "StepRecord",
    "correct_sides",
    "summarize",
    "train_pusher",
    "train_pusher_seeds",
]

Figures = dict[str, Any]

StepRecord = Step
"""One step of the training loop, for ``on_step`` (:class:`sensorimotor.services.driver.Step`)."""


def correct_sides(world: PusherWorld) -> dict[str, str]:
    """The side each rewarded class should be pushed to, from the world's observer rules."""
    return {label: rule.direction for label, rule in world.observer.rules.items()}


class _Window:
    """Tallies of one window of steps: the steps' counts and the runs of rewards in a row."""

    def __init__(self) -> None:
        self.counts = RunReport()
        self.run = self.longest_run = 0
        self.class_run: tuple[str | None, int] = (None, 0)
        self.longest_by_class: dict[str, int] = {}

    def reward_run(self, label: str | None, feedback: int) -> None:
        """Count a step into the runs of rewards in a row (overall and per class)."""
        if feedback == 1:
            self.run += 1
            self.longest_run = max(self.longest_run, self.run)
        else:
            self.run = 0
        last, n = self.class_run
        n = (n + 1 if last == label else 1) if feedback == 1 else 0
        self.class_run = (label, n)
        if label is not None:
            self.longest_by_class[label] = max(self.longest_by_class.get(label, 0), n)

    def figures(self, end: int, sides: dict[str, str] | None = None) -> Figures:
        """The window's figures; pushes count the classes with a side in ``sides``."""
        pushes, correct = self.counts.sorting(sides or {})
        return {
            "end": end,
            "pushes": pushes,
            "correct": correct,
            "share": correct / pushes if pushes else None,
            "rewards": self.counts.rewards,
            "penalties": self.counts.penalties,
            "modes": dict(self.counts.modes),
            "longest_reward_run": self.longest_run,
            "longest_reward_run_by_class": dict(self.longest_by_class),
        }


class _Exploitation:
    """Watches, per class, the share of reward-mode decisions over its last decisions."""

    def __init__(self, window: int, share: float) -> None:
        self.window, self.share = window, share
        self.recent: dict[str, deque[bool]] = {}
        self.in_reward: dict[str, int] = {}
        self.class_steps: dict[str, int] = {}
        self.start: dict[str, int] = {}
        self.start_class_steps: dict[str, int] = {}

    def observe(self, label: str, rewarding: bool, step: int) -> None:
        recent = self.recent.setdefault(label, deque())
        self.class_steps[label] = self.class_steps.get(label, 0) + 1
        recent.append(rewarding)
        self.in_reward[label] = self.in_reward.get(label, 0) + rewarding
        if len(recent) > self.window:
            self.in_reward[label] -= recent.popleft()
        full = len(recent) == self.window
        if label not in self.start and full and self.in_reward[label] >= self.share * self.window:
            self.start[label] = step
            self.start_class_steps[label] = self.class_steps[label]


class _Training(Hook):
    """The figures of the training, step by step (module docstring)."""

    def __init__(
        self,
        steps: int,
        sides: dict[str, str],
        window: int,
        exploit: _Exploitation,
        progress: Callable[[Figures], None] | None,
        on_step: Callable[[Step], None] | None,
        stop: Callable[[], bool] | None,
    ) -> None:
        self.steps, self.sides, self.window, self.exploit = steps, sides, window, exploit
        self.progress, self.on_step, self.stop = progress, on_step, stop
        self.windows: list[Figures] = []
        self.tally = _Window()
        self.pushes: list[tuple[int, bool]] = []  # (step, correct side)
        self.done = steps
        self.stopping = False

    def deciding(self, t: int) -> bool:
        return self.stopping

    def observed(self, step: Step) -> None:
        if self.on_step is not None:
            self.on_step(step)
        t, info = step.t, step.info
        label = info["object"]
        if label is not None:
            self.exploit.observe(label, step.decision.mode == "reward", t)
        self.tally.counts.count(step)
        self.tally.reward_run(label, step.feedback)
        pushed = info["pushed"]
        if pushed is not None and pushed[0] in self.sides:
            self.pushes.append((t, self.sides[pushed[0]] == pushed[1]))
        stopping = self.stop is not None and self.stop()
        if t % self.window == 0 or t == self.steps or stopping:
            self.windows.append(self.tally.figures(t, self.sides))
            if self.progress is not None:
                self.progress(self.windows[-1])
            self.tally = _Window()
        if stopping:
            self.done, self.stopping = t, True


def train_pusher(
    steps: int,
    seed: int = 0,
    *,
    world: PusherWorld | None = None,
    histories: Sequence[int] = (1, 2, 3),
    strategy: Strategy | None = None,
    window: int = 1000,
    exploit_window: int = 1000,
    exploit_share: float = 0.5,
    progress: Callable[[Figures], None] | None = None,
    agent: InProcessBrain | None = None,
    on_step: Callable[[Step], None] | None = None,
    stop: Callable[[], bool] | None = None,
    hooks: Sequence[Hook] = (),
) -> Figures:
    """Train the pusher for ``steps`` steps from ``seed``; return the figures (module docstring).

    ``world``: the pusher to train in (default: ``PusherWorld()``, the paper's can and box); it is
    reset with ``seed``. ``histories`` and ``strategy`` (default: the decision schema of Fig. 2)
    make the default agent. ``window``: steps per entry of ``windows``; ``progress`` is called with
    each entry as it is completed. ``exploit_window`` and ``exploit_share`` define the start of
    exploitation. ``agent``: who decides and learns (default: an :class:`InProcessBrain` of run
    ``train-s<seed>`` whose events stay in memory; when given, ``histories`` and ``strategy`` are
    unused). ``on_step`` is called with every step; ``hooks`` go to the driver
    (:func:`sensorimotor.services.driver.drive`) before the training's own. ``stop``, asked after
    every step (after ``on_step``), ends the run early when it says True: the figures are then those
    of the steps run (``steps`` in them says how many).
    """
    if steps < 0 or window < 1 or exploit_window < 1:
        raise ValueError("steps must be >= 0, window and exploit_window >= 1")
    if not 0 < exploit_share <= 1:
        raise ValueError(f"exploit_share must be in (0, 1], got {exploit_share}")
    world = world if world is not None else PusherWorld()
    if agent is None:
        cfg = {"strategy": "schema" if strategy is None else strategy.name, "phase": "learn"}
        event = run_event(
            world, run=f"train-s{seed}", agent=AGENT, seed=seed, histories=histories, config=cfg
        )
        agent = InProcessBrain(EventLog().add, event, strategy=strategy)
    model = agent.model
    if (model.n_actions, model.n_sensors) != (world.n_actions, world.n_sensors):
        raise ValueError("the model's actions and sensor values do not match the world's")
    exploit = _Exploitation(exploit_window, exploit_share)
    training = _Training(steps, correct_sides(world), window, exploit, progress, on_step, stop)
    # decisions within the mask of the observation, as the service makes them
    report = drive(world, agent, steps, [*hooks, training], seed=seed, raw=False)
    return _figures(
        world,
        model,
        training.done,
        seed,
        training.windows,
        exploit,
        training.pushes,
        report.rewards,
        report.penalties,
    )


def _figures(
    world: PusherWorld,
    model: SMCModel,
    steps: int,
    seed: int,
    windows: list[Figures],
    exploit: _Exploitation,
    pushes: list[tuple[int, bool]],
    rewards: int,
    penalties: int,
) -> Figures:
    sides = correct_sides(world)
    labels = [label for label in world.classes if label in sides]
    starts = {label: exploit.start.get(label) for label in labels}
    known = [v for v in starts.values() if v is not None]
    start = max(known) if labels and len(known) == len(labels) else None
    after = [ok for t, ok in pushes if start is not None and t > start]
    phase_steps = steps - start if start is not None else 0
    return {
        "steps": steps,
        "seed": seed,
        "pushes": world.push_counts,
        "correct_side": sides,
        "correct_share": sum(ok for _, ok in pushes) / len(pushes) if pushes else None,
        "windows": windows,
        "exploitation_start": starts,
        "class_steps_to_exploitation": {
            label: exploit.start_class_steps.get(label) for label in labels
        },
        "class_steps": {label: exploit.class_steps.get(label, 0) for label in labels},
        "exploitation": {
            "start": start,
            "steps": phase_steps,
            "pushes": len(after),
            "correct": sum(after),
            "share": sum(after) / len(after) if after else None,
            "pushes_per_1000": 1000 * len(after) / phase_steps if phase_steps else None,
        },
        "rewards": rewards,
        "penalties": penalties,
        "smcs": {h: model.n_smcs(h) for h in model.histories},
        "smcs_per_object": {
            label: {h: model.n_smcs(h, label) for h in model.histories}
            for label in model.object_labels
        },
    }


def _mean_sd(values: Sequence[float | None]) -> dict[str, Any]:
    known = [float(v) for v in values if v is not None]
    return {
        "mean": float(np.mean(known)) if known else None,
        "sd": float(np.std(known)) if known else None,
        "min": min(known) if known else None,
        "max": max(known) if known else None,
        "missing": len(values) - len(known),
    }


def summarize(runs: Sequence[Figures]) -> Figures:
    """Mean, sd (population), min and max over runs of the headline figures.

    ``exploitation_share`` (correct share in the exploitation phase), ``pushes_per_1000``
    (in that phase), ``exploitation_start`` and ``class_steps_to_exploitation`` per class;
    ``missing`` counts runs that never got there. The means leave those runs out; ``survival``
    does not: per class the Kaplan-Meier summary of both times
    (:func:`sensorimotor.experiments.survival.time_to_event`), a run that never got there
    censored at its end (its steps, or its steps with the class in front), with ``censored``
    counting them and the restricted mean up to the shortest run.
    """
    labels = sorted({label for run in runs for label in run["exploitation_start"]})
    return {
        "survival": {label: _survival(runs, label) for label in labels},
        "seeds": [run["seed"] for run in runs],
        "steps": sorted({run["steps"] for run in runs}),
        "exploitation_share": _mean_sd([run["exploitation"]["share"] for run in runs]),
        "pushes_per_1000": _mean_sd([run["exploitation"]["pushes_per_1000"] for run in runs]),
        "exploitation_start": {
            label: _mean_sd([run["exploitation_start"].get(label) for run in runs])
            for label in labels
        },
        "class_steps_to_exploitation": {
            label: _mean_sd([run["class_steps_to_exploitation"].get(label) for run in runs])
            for label in labels
        },
    }


def _survival(runs: Sequence[Figures], label: str) -> Figures:
    """Both times to exploitation of ``label`` as survival, the runs without it censored."""
    ends = [float(run["steps"]) for run in runs]
    front = [float(run.get("class_steps", {}).get(label, run["steps"])) for run in runs]
    return {
        "exploitation_start": time_to_event(
            [run["exploitation_start"].get(label) for run in runs], ends, horizon=min(ends)
        ),
        "class_steps_to_exploitation": time_to_event(
            [run["class_steps_to_exploitation"].get(label) for run in runs],
            front,
            horizon=max(1.0, min(front)),
        ),
    }


def train_pusher_seeds(
    steps: int,
    seeds: Sequence[int],
    *,
    make_world: Callable[[], PusherWorld] = PusherWorld,
    **settings: Any,
) -> Figures:
    """:func:`train_pusher` once per seed; ``{"runs": [...], "summary": summarize(runs)}``.

    ``make_world`` builds each run's world; ``settings`` go to :func:`train_pusher` (the
    experiments run their seeds in parallel through :mod:`sensorimotor.experiments.parallel`).
    """
    runs = [train_pusher(steps, seed, world=make_world(), **settings) for seed in seeds]
    return {"runs": runs, "summary": summarize(runs)}

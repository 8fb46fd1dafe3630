"""The pusher's side of the experiments (section III-B): worlds, reward rules, logged runs.

**Reward rules for more classes.** The paper conditions two classes: cans to the right (lower
the left arm), boxes to the left (lower the right arm). For more classes (IV-B) the sides
alternate in the order of :data:`CLASS_ORDER`: can right, box left, triangle right, small can
left, large can right, each pushed with the arm on the far side (:func:`side_rules`). So with
3 or more classes two classes share a side, and telling them apart is still needed to sort.

**Slip.** ``slip_scale`` multiplies the spread of the slip (``SlipConfig.sd``) and the extra
loss after a change of direction (``reversal_loss_cm``); the mean loss stays at 5 %. 0 is a
drive without slip, 1 the default world.

**Pushes and mastery.** :class:`PushTally` (an ``on_step`` of
:func:`~sensorimotor.experiments.training.train_pusher`) lists every push of a class with a rule as
(step, label, side, correct). :func:`mastery_step` is the first step at which ``share`` of the
last ``window`` pushes went to the correct side: the steps-to-mastery of the sorting task,
measured on what the robot did, whatever its strategy calls its decisions.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from sct_model import Strategy
from sensorimotor.adapters.sim.layout import PusherGeometry
from sensorimotor.adapters.sim.observer import PusherObserver, PushRule, Side
from sensorimotor.adapters.sim.pusher import PusherWorld
from sensorimotor.adapters.sim.slip import SlipConfig
from sensorimotor.adapters.world import Info
from sensorimotor.experiments.common import EventLog, Progress, make_agent
from sensorimotor.experiments.training import StepRecord
from sensorimotor.services.inprocess import InProcessBrain

__all__ = [
    "CLASS_ORDER",
    "PushTally",
    "PusherSetup",
    "accuracy",
    "logged_pusher",
    "make_world",
    "mastery_step",
    "side_rules",
]

CLASS_ORDER: tuple[str, ...] = ("can", "box", "triangle", "small can", "large can")
"""The object classes in the order the experiments add them (2 classes: the paper's)."""

_SIDES: tuple[Side, Side] = ("right", "left")


def side_rules(classes: Sequence[str]) -> dict[str, PushRule]:
    """Alternating sides in :data:`CLASS_ORDER` order (module docstring)."""
    rules = {}
    for label in classes:
        if label not in CLASS_ORDER:
            raise ValueError(f"object class {label!r}; allowed: {', '.join(CLASS_ORDER)}")
        side = _SIDES[CLASS_ORDER.index(label) % 2]
        rules[label] = PushRule(arm="left" if side == "right" else "right", direction=side)
    return rules


@dataclass(frozen=True)
class PusherSetup:
    """The world of a pusher run: classes, placement noise, slip."""

    classes: tuple[str, ...] = ("can", "box")
    placement_jitter_cm: float = 1.5
    slip_scale: float = 1.0

    def label(self) -> str:
        return (
            f"{len(self.classes)} classes, jitter {self.placement_jitter_cm:g} cm, "
            f"slip x{self.slip_scale:g}"
        )


def make_world(setup: PusherSetup) -> PusherWorld:
    """The pusher of ``setup`` (module docstring)."""
    if setup.placement_jitter_cm < 0 or setup.slip_scale < 0:
        raise ValueError("placement_jitter_cm and slip_scale must be >= 0")
    base = SlipConfig()
    slip = replace(
        base,
        sd=base.sd * setup.slip_scale,
        reversal_loss_cm=base.reversal_loss_cm * setup.slip_scale,
    )
    geometry = PusherGeometry(placement_jitter_cm=setup.placement_jitter_cm)
    return PusherWorld(
        classes=setup.classes,
        observer=PusherObserver(rules=side_rules(setup.classes)),
        slip=slip,
        geometry=geometry,
    )


def logged_pusher(
    log: EventLog,
    world: PusherWorld,
    *,
    run: str,
    seed: int,
    histories: Sequence[int],
    strategy: Strategy | None = None,
    config: dict[str, Any] | None = None,
) -> InProcessBrain:
    """An agent for ``world`` writing to ``log`` (the decision schema unless ``strategy`` is
    given)."""
    cfg = {"strategy": "schema", "phase": "learn", **(config or {})}
    return make_agent(
        log, world, run=run, seed=seed, histories=histories, config=cfg, strategy=strategy
    )


@dataclass
class PushTally:
    """Every push of a class with a rule: (step, label, side, correct); see module docs."""

    sides: dict[str, str]
    pushes: list[tuple[int, str, str, bool]] = field(default_factory=list)

    def __call__(self, step: StepRecord) -> None:
        self.add(step.t, step.info)

    def add(self, t: int, info: Info) -> None:
        """Step ``t`` ended with ``info``: a push of a class with a rule is counted (the
        demo, which sees steps through the bridge's ``on_step``, calls this)."""
        pushed = info.get("pushed")
        if pushed is not None and pushed[0] in self.sides:
            label, side = str(pushed[0]), str(pushed[1])
            self.pushes.append((t, label, side, self.sides[label] == side))


def accuracy(pushes: Sequence[tuple[int, str, str, bool]], since: int = 0) -> dict[str, Any]:
    """Pushes after step ``since``: how many, how many correct, the share, per class too."""
    chosen = [p for p in pushes if p[0] > since]
    per: dict[str, list[int]] = {}
    for _, label, _, ok in chosen:
        row = per.setdefault(label, [0, 0])
        row[0] += 1
        row[1] += ok
    correct = sum(p[3] for p in chosen)
    return {
        "pushes": len(chosen),
        "correct": correct,
        "share": correct / len(chosen) if chosen else None,
        "per_class": {
            label: {"pushes": n, "correct": k, "share": k / n} for label, (n, k) in per.items()
        },
    }


def mastery_step(
    pushes: Sequence[tuple[int, str, str, bool]], window: int = 50, share: float = 0.9
) -> int | None:
    """The first step at which ``share`` of the last ``window`` pushes were correct."""
    if len(pushes) < window:
        return None
    ok = np.array([p[3] for p in pushes], dtype=np.int64)
    sums = np.convolve(ok, np.ones(window, dtype=np.int64), mode="valid")
    hits = np.flatnonzero(sums >= share * window)
    return int(pushes[int(hits[0]) + window - 1][0]) if len(hits) else None


class counted:
    """An ``on_step`` hook: feed each step to ``tally``, report progress every ``every``
    steps; ``finish()`` reports the rest."""

    def __init__(
        self, tally: Callable[[StepRecord], None], progress: Progress, every: int = 1000
    ) -> None:
        self.tally, self.progress, self.every = tally, progress, every
        self.done = 0

    def __call__(self, record: StepRecord) -> None:
        self.tally(record)
        self.done += 1
        if self.done % self.every == 0:
            self.progress(self.every)

    def finish(self) -> None:
        self.progress(self.done % self.every)

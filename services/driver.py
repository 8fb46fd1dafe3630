"""The one world loop: decide, step, observe, with the brain passed in.

:func:`drive` runs one episode of a ``reset/step`` world
(:class:`sensorimotor.adapters.world.World`) with a :class:`Brain`: it resets the world, hands the
brain obs(0), and then, step by step, asks the brain for a(t), executes it, and hands over
reward(t), obs(t+1) and, where the experimenter put an object down, object(t+1), in the order the
service logs them. The brain is the agent in this process
(:class:`~sensorimotor.services.inprocess.InProcessBrain`) or an SMC service over the bus
(:class:`~sensorimotor.services.bridge.BusBrain`); the loop is the same. What an experiment adds
(object swaps, phases, readings of the ground truth) is a :class:`Hook`. The :class:`RunReport`
counts what the steps gave: rewards, penalties, modes, pushes.

:func:`run_event` is the one place a run event is made from a world. The driver imports no
world and no bus: a world is anything with the shape of :class:`DrivenWorld`.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

from sct_model.events import ObsEvent, RunEvent, compact_mask
from sct_model.selection import Decision

__all__ = [
    "Brain",
    "DrivenWorld",
    "Hook",
    "Labeller",
    "OnStep",
    "RunReport",
    "Step",
    "drive",
    "observation",
    "run_event",
    "world_label",
]

Info = dict[str, Any]


class DrivenWorld(Protocol):
    """What the driver needs of a world (the ``reset/step`` contract of adapters.world)."""

    @property
    def name(self) -> str: ...

    @property
    def n_actions(self) -> int: ...

    @property
    def n_sensors(self) -> int: ...

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[int, Info]: ...

    def step(self, action: int) -> tuple[int, int, Info]: ...


class Brain(Protocol):
    """Who decides: takes the events of the world's side, answers with actions."""

    @property
    def run_id(self) -> str: ...

    @property
    def agent_id(self) -> str: ...

    def observe(self, obs: ObsEvent) -> None:
        """s(t); t = 0 starts an episode."""

    def decide(self) -> Decision:
        """a(t), for the latest observation."""
        ...

    def reward(self, t: int, value: int) -> None:
        """The feedback (+1, -1) of step t."""

    def place(self, t: int, label: str) -> None:
        """The experimenter put object ``label`` in front of the agent at t."""


class Step(NamedTuple):
    """One step, for hooks: the ``t``-th step of the drive (1-based) went from ``s_before``
    with ``info_before`` by ``decision`` to ``s`` with ``feedback`` and ``info``."""

    t: int
    s_before: int
    info_before: Info
    decision: Decision
    s: int
    feedback: int
    info: Info


class Hook:
    """What an experiment adds to the loop; every method does nothing unless overridden."""

    def started(self, s: int, info: Info) -> None:
        """The episode began with s(0) (obs(0) is with the brain)."""

    def deciding(self, t: int) -> bool | None:
        """Before a(t) is asked for (t steps done); True ends the drive here."""
        return None

    def stepped(self, step: Step) -> None:
        """The world did the step; the brain has not seen its events yet (the model is as it
        was before the step: read predictions here)."""

    def observed(self, step: Step) -> None:
        """The step's events are with the brain."""


class OnStep(Hook):
    """A hook calling ``fn`` with every step once the brain has seen it."""

    def __init__(self, fn: Callable[[Step], object]) -> None:
        self.fn = fn

    def observed(self, step: Step) -> None:
        self.fn(step)


@dataclass
class RunReport:
    """What the steps of a drive gave, counted once, here."""

    run: str = ""
    steps: int = 0
    rewards: int = 0
    penalties: int = 0
    modes: dict[str, int] = field(default_factory=dict)
    """Decisions per mode, in the order the modes first came."""
    pushed: dict[str, dict[str, int]] = field(default_factory=dict)
    """Objects pushed away: ``{label: {"left": n, "right": n}}``."""

    def count(self, step: Step) -> None:
        """Count one step."""
        self.add(step.decision.mode, step.feedback, step.info.get("pushed"))

    def add(self, mode: str, feedback: int, pushed: tuple[str, str] | None) -> None:
        """Count a step decided in ``mode`` that gave ``feedback`` and pushed ``pushed``
        (label, side) away, if anything."""
        self.steps += 1
        self.modes[mode] = self.modes.get(mode, 0) + 1
        if feedback == 1:
            self.rewards += 1
        elif feedback == -1:
            self.penalties += 1
        if pushed is not None:
            label, side = pushed
            sides = self.pushed.setdefault(label, {"left": 0, "right": 0})
            sides[side] += 1

    def sorting(self, sides: dict[str, str]) -> tuple[int, int]:
        """(pushes, pushes to the correct side) of the classes ``sides`` has a side for."""
        pushes = correct = 0
        for label, counts in self.pushed.items():
            if label in sides:
                pushes += counts["left"] + counts["right"]
                correct += counts[sides[label]]
        return pushes, correct


Labeller = Callable[[Info | None, Info], str | None]
"""The object an observation is logged with, from the info before the step (None at t = 0)
and after it."""


def world_label(_before: Info | None, after: Info) -> str | None:
    """The world's own label: the object in view or in front after the step."""
    obj = after.get("object")
    return None if obj is None else str(obj)


def run_event(
    world: DrivenWorld,
    *,
    run: str,
    agent: str,
    seed: int,
    histories: Sequence[int] = (1, 2, 3),
    config: dict[str, Any] | None = None,
) -> RunEvent:
    """The run event of a run of ``agent`` in ``world``: its name and sizes."""
    return RunEvent(
        run=run,
        agent=agent,
        world=world.name,
        n_actions=world.n_actions,
        n_sensors=world.n_sensors,
        histories=tuple(histories),
        seed=seed,
        config=dict(config or {}),
    )


def observation(
    brain: Brain, t: int, s: int, info: Info, label: str | None, raw: bool = True
) -> ObsEvent:
    """Observation s(t) with its label, the world's raw values (if ``raw``) and action mask."""
    values = info.get("raw") if raw else None
    return ObsEvent(
        run=brain.run_id,
        agent=brain.agent_id,
        t=t,
        s=s,
        object=label,
        raw=None if values is None else tuple(float(x) for x in values),
        mask=compact_mask(info.get("action_mask")),
    )


def drive(
    world: DrivenWorld,
    brain: Brain,
    steps: int,
    hooks: Sequence[Hook] = (),
    *,
    seed: int | None = None,
    options: dict[str, Any] | None = None,
    label: Labeller | None = world_label,
    raw: bool = True,
    stop: threading.Event | None = None,
) -> RunReport:
    """One episode of ``world`` (reset with ``seed`` and ``options``) for up to ``steps``
    steps, ``brain`` deciding; what the steps gave.

    ``label`` names the object each observation is logged with (None: none, and the objects
    the experimenter puts down are not told either: a test in which the truth must not reach
    the SMC sets). ``raw``: observations carry the world's raw readings. It ends early when
    ``stop`` is set or a hook's :meth:`Hook.deciding` says so.
    """
    report = RunReport(brain.run_id)
    # only the hook points a hook fills in are called, step after step
    deciding = [h.deciding for h in hooks if type(h).deciding is not Hook.deciding]
    stepped = [h.stepped for h in hooks if type(h).stepped is not Hook.stepped]
    observed = [h.observed for h in hooks if type(h).observed is not Hook.observed]
    hooked = bool(stepped or observed)
    s, info = world.reset(seed=seed, options=options)
    first = None if label is None else label(None, info)
    brain.observe(observation(brain, 0, s, info, first, raw))
    for hook in hooks:
        hook.started(s, info)
    t = 0
    while t < steps and not (stop is not None and stop.is_set()):
        if deciding and any([ask(t) for ask in deciding]):
            break
        decision = brain.decide()
        s_next, feedback, after = world.step(decision.action)
        if hooked:  # a step record only for hooks that read it
            step = Step(t + 1, s, info, decision, s_next, feedback, after)
            for call in stepped:
                call(step)
        if feedback:
            brain.reward(t, feedback)
        t += 1
        if label is None:
            brain.observe(observation(brain, t, s_next, after, None, raw))
        else:
            brain.observe(observation(brain, t, s_next, after, label(info, after), raw))
            placed = after.get("placed")
            if placed is not None:
                brain.place(t, placed)
        report.add(decision.mode, feedback, after.get("pushed"))
        if hooked:
            for call in observed:
                call(step)
        s, info = s_next, after
    return report

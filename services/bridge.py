"""The thin bridge from a ``reset/step`` world to the bus: the world never knows about zenoh.

``run_world`` publishes the run, then each observation with its object label and the world's
action mask (so the service decides among the possible actions only), executes the action the
service sends, and publishes the feedback of that step as a reward event naming it.
An object the experimenter newly places is announced as an ``object`` event.  It stops after
``steps`` steps, or when ``stop`` is set (SIGINT), and ends the run; it ends it too when it
gives up waiting for the service (``LinkError``) or fails otherwise.

Restarting with the same ``run`` id continues that run.  The rule: the bridge asks the
service where the run stands; a run the service does not know starts; a run it knows with the
same world, sizes and history lengths continues, and since the world was reset its first
observation (t = 0) starts the next episode of the same run (the context of the interrupted
episode is gone with the old process); the counts, rewards and belief of the run carry on.
A run that has ended, or one with other sizes, is refused with a :class:`RunRefused` that says
so, and nothing is published.
"""

from __future__ import annotations

import threading
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from sct_model.events import ObsEvent, RunEvent, compact_mask
from sensorimotor.adapters.world import World
from sensorimotor.services.link import AgentLink, LinkError


class RunRefused(LinkError):
    """A ``run`` id that cannot be continued: it has ended, or it has other sizes."""


@dataclass
class BridgeReport:
    """What a bridged run did."""

    run: str
    steps: int = 0
    rewards: int = 0
    penalties: int = 0
    modes: dict[str, int] = field(default_factory=dict)
    pushed: dict[str, dict[str, int]] = field(default_factory=dict)
    retries: int = 0
    ended: bool = False
    """Whether the service confirmed the end of the run."""
    continued_from: int | None = None
    """Where a restart continued an existing run: the episodes it had."""


def run_world(
    world: World,
    link: AgentLink,
    *,
    steps: int,
    seed: int = 0,
    run: str | None = None,
    histories: tuple[int, ...] = (1, 2, 3),
    config: dict[str, Any] | None = None,
    stop: threading.Event | None = None,
    on_step: Callable[[int, dict[str, Any]], None] | None = None,
) -> BridgeReport:
    """Drive ``world`` for ``steps`` steps with the actions the service sends over ``link``."""
    run_id = run or f"{world.name}-{uuid.uuid4().hex[:8]}"
    report = BridgeReport(run_id)
    agent = link.agent
    link.wait_for_service()
    event = RunEvent(
        run=run_id,
        agent=agent,
        world=world.name,
        n_actions=world.n_actions,
        n_sensors=world.n_sensors,
        histories=histories,
        seed=seed,
        config=dict(config or {}),
    )
    if run is not None:
        report.continued_from = _continues(link, event)
    link.start(event, episodes=report.continued_from or 0)
    s, info = world.reset(seed=seed)
    t = 0
    try:
        while t < steps and not (stop is not None and stop.is_set()):
            action = link.observe(_obs(run_id, agent, t, s, info))
            report.modes[action.mode] = report.modes.get(action.mode, 0) + 1
            s, feedback, info = world.step(action.a)
            if feedback:
                link.reward(t, feedback)
                report.rewards += feedback == 1
                report.penalties += feedback == -1
            if info.get("placed") is not None:
                link.place(t + 1, info["placed"])
            pushed = info.get("pushed")
            if pushed is not None:
                label, side = pushed
                sides = report.pushed.setdefault(label, {"left": 0, "right": 0})
                sides[side] += 1
            t += 1
            report.steps = t
            if on_step is not None:
                on_step(t, info)
        # the last observation completes the last step (its action is never executed)
        link.observe(_obs(run_id, agent, t, s, info))
    finally:
        report.ended = link.end()
        report.retries = link.resent
    return report


def _obs(run: str, agent: str, t: int, s: int, info: dict[str, Any]) -> ObsEvent:
    """Observation s(t) with the world's object label, raw values and action mask."""
    return ObsEvent(
        run=run,
        agent=agent,
        t=t,
        s=s,
        object=info.get("object"),
        raw=_raw(info),
        mask=compact_mask(info.get("action_mask")),
    )


def _continues(link: AgentLink, event: RunEvent) -> int | None:
    """The episodes of the run ``event`` names, where the service has it and it may go on;
    None for a new run.  :class:`RunRefused` for an ended run or other sizes."""
    state = link.run_state(event.run)
    if state is None:
        return None
    if state.get("ended"):
        raise RunRefused(
            f"run {event.run!r} of agent {event.agent!r} has ended; leave out --run to "
            "start a new one"
        )
    ours = sorted(str(h) for h in event.histories)
    theirs = sorted(state.get("histories", {}))
    if state.get("world") != event.world or ours != theirs:
        raise RunRefused(
            f"run {event.run!r} of agent {event.agent!r} exists with world "
            f"{state.get('world')!r} and history lengths {theirs}; this one is "
            f"{event.world!r} with {ours}: use the same settings or a new --run"
        )
    for name in ("seed", "n_actions", "n_sensors"):  # the service keeps the run's own
        if name in state and state[name] != getattr(event, name):
            raise RunRefused(
                f"run {event.run!r} of agent {event.agent!r} exists with {name} "
                f"{state[name]}; this one has {getattr(event, name)}: use the same settings "
                "or a new --run"
            )
    return int(state.get("episodes", 0))


def _raw(info: dict[str, Any]) -> tuple[float | None, ...] | None:
    raw = info.get("raw")
    return None if raw is None else tuple(float(x) for x in raw)

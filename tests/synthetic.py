"""Synthetic event streams for the tests and benchmarks of the log (no world, no bus).

``walk_events`` writes a plausible log fast: episodes of obs/action/reward steps whose sensor
value follows the action and the object in front of the agent (with noise), random actions,
occasional object swaps.  ``decided_events`` lets the fold itself choose every action (the
way the service does), so that a determinism check of its log matches every decision.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from sct_model.events import (
    ActionEvent,
    EndEvent,
    Event,
    ObjectEvent,
    ObsEvent,
    PhaseEvent,
    RewardEvent,
    RunEvent,
)
from sct_model.fold import Fold


def _sense(s: int, a: int, obj: int, n_sensors: int, noise: float, u: float, r: int) -> int:
    return r if u < noise else (s + a + obj) % n_sensors


def walk_events(
    steps: int,
    *,
    run: str = "run1",
    agent: str = "agent1",
    n_actions: int = 8,
    n_sensors: int = 5,
    histories: Sequence[int] = (1, 2, 3),
    episode: int = 1000,
    objects: Sequence[str] = ("cup", "ball"),
    reward_share: float = 1.0,
    label_obs: bool = False,
    seed: int = 0,
    end: bool = True,
) -> Iterator[Event]:
    """A run of ``steps`` steps: obs(t), action(t), reward(t) (for ``reward_share`` of the
    steps), a new episode every ``episode`` steps with an object event before it."""
    rng = np.random.default_rng(seed)
    acts = rng.integers(0, n_actions, size=steps).tolist()
    uniform = rng.random(size=steps).tolist()
    noise_s = rng.integers(0, n_sensors, size=steps).tolist()
    rewarded = (rng.random(size=steps) < reward_share).tolist()
    values = rng.choice([-1, 1], size=steps).tolist()
    yield RunEvent(
        run=run,
        agent=agent,
        world="synthetic",
        n_actions=n_actions,
        n_sensors=n_sensors,
        histories=tuple(histories),
        seed=seed,
        config={"steps": steps},
    )
    yield PhaseEvent(run=run, agent=agent, t=0, phase="explore")
    t = 0
    s = 0
    obj = 0
    for i in range(steps):
        if i % episode == 0:
            obj = (i // episode) % max(1, len(objects))
            if objects:
                yield ObjectEvent(run=run, agent=agent, t=0, label=objects[obj])
            t = 0
            s = noise_s[i]
            label = objects[obj] if label_obs and objects else None
            yield ObsEvent(run=run, agent=agent, t=0, s=s, object=label)
        a = acts[i]
        ep = i // episode + 1
        yield ActionEvent(run=run, agent=agent, t=t, a=a, mode="explore", episode=ep)
        if rewarded[i]:
            yield RewardEvent(run=run, agent=agent, t=t, value=values[i])
        s = _sense(s, a, obj, n_sensors, 0.1, uniform[i], noise_s[i])
        t += 1
        label = objects[obj] if label_obs and objects else None
        yield ObsEvent(run=run, agent=agent, t=t, s=s, object=label)
    if end:
        yield EndEvent(run=run, agent=agent)


def decided_events(
    steps: int,
    *,
    run: str = "run1",
    agent: str = "agent1",
    n_actions: int = 4,
    n_sensors: int = 3,
    histories: Sequence[int] = (1, 2),
    episode: int = 50,
    seed: int = 7,
) -> list[Event]:
    """A run whose actions are the fold's own decisions (as the service makes them), with
    rewards for reaching sensor value 0."""
    fold = Fold(tuple(histories))
    rng = np.random.default_rng(seed)
    out: list[Event] = []

    def add(event: Event) -> None:
        fold.apply(event)
        out.append(event)

    add(
        RunEvent(
            run=run,
            agent=agent,
            world="synthetic",
            n_actions=n_actions,
            n_sensors=n_sensors,
            histories=tuple(histories),
            seed=seed,
        )
    )
    t = 0
    s = 0
    for i in range(steps):
        if i % episode == 0:
            t = 0
            s = int(rng.integers(n_sensors))
            add(ObsEvent(run=run, agent=agent, t=0, s=s))
        action = fold.act(run, agent)
        out.append(action)
        noisy = rng.random() < 0.2
        s = int(rng.integers(n_sensors)) if noisy else (s + action.a) % n_sensors
        t += 1
        add(ObsEvent(run=run, agent=agent, t=t, s=s))
        if s == 0:
            add(RewardEvent(run=run, agent=agent, t=t - 1, value=1))
    return out

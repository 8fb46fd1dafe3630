"""Event streams for fold tests: a seeded agent in a random world, with late rewards; and
such a stream as the columns the store's scan gives the fold."""

from __future__ import annotations

import numpy as np

from sct_model import FoldError, StepColumns
from sct_model.events import (
    ActionEvent,
    EndEvent,
    Event,
    Kind,
    ObjectEvent,
    ObsEvent,
    PhaseEvent,
    RewardEvent,
    RunEvent,
)


def random_log(
    seed: int,
    steps: int = 300,
    episodes: int = 2,
    n_actions: int = 4,
    n_sensors: int = 5,
    agent: str = "a1",
) -> list[Event]:
    """A log as a service would write it: obs, action, rewards (some late, some early)."""
    rng = np.random.default_rng(seed)
    run = f"r{seed}"
    out: list[Event] = [
        RunEvent(
            run=run,
            agent=agent,
            world="random",
            n_actions=n_actions,
            n_sensors=n_sensors,
            histories=(1, 2, 3),
            seed=seed,
        )
    ]
    labels = ("can", "box", "triangle")
    for _ in range(episodes):
        late: list[RewardEvent] = []
        for t in range(steps):
            if rng.random() < 0.05:
                out.append(ObjectEvent(run=run, agent=agent, t=t, label=str(rng.choice(labels))))
            label = str(rng.choice(labels)) if rng.random() < 0.3 else None
            s = int(rng.integers(n_sensors)) if rng.random() < 0.5 else t % n_sensors
            out.append(ObsEvent(run=run, agent=agent, t=t, s=s, object=label))
            out.extend(late)
            late = []
            if rng.random() < 0.02:
                out.append(PhaseEvent(run=run, agent=agent, t=t, phase="learn"))
            out.append(ActionEvent(run=run, agent=agent, t=t, a=int(rng.integers(n_actions))))
            u = rng.random()
            if u < 0.1:  # before the observation that completes step t
                out.append(RewardEvent(run=run, agent=agent, t=t, value=1))
            elif u < 0.2:  # after it
                late.append(RewardEvent(run=run, agent=agent, t=t, value=-1))
            elif u < 0.22 and t > 3:  # much later, and sometimes twice
                out.append(RewardEvent(run=run, agent=agent, t=t - 3, value=1))
    out.append(EndEvent(run=run, agent=agent))
    return out


def step_columns(events: list[Event]) -> StepColumns:
    """``events`` (obs, action, reward and object events of one agent) as a
    :class:`~sct_model.fold.StepColumns` stretch, built event by event."""
    kinds: list[int] = []
    ts: list[int] = []
    values: list[int] = []
    objs: list[int] = []
    labels: dict[str, int] = {}
    for e in events:
        if isinstance(e, ObsEvent):
            kinds.append(Kind.OBS)
            values.append(e.s)
            objs.append(-1 if e.object is None else labels.setdefault(e.object, len(labels)))
        elif isinstance(e, ActionEvent):
            kinds.append(Kind.ACTION)
            values.append(e.a)
            objs.append(-1)
        elif isinstance(e, RewardEvent):
            kinds.append(Kind.REWARD)
            values.append(e.value)
            objs.append(-1)
        elif isinstance(e, ObjectEvent):
            kinds.append(Kind.OBJECT)
            values.append(0)
            objs.append(-1 if e.label is None else labels.setdefault(e.label, len(labels)))
        else:
            raise FoldError(f"{e.kind} event in step columns; only obs, action, reward and object")
        ts.append(e.t)
    return StepColumns(
        np.array(kinds, dtype=np.int8),
        np.array(ts, dtype=np.int64),
        np.array(values, dtype=np.int64),
        np.array(objs, dtype=np.int32),
        tuple(labels),
    )

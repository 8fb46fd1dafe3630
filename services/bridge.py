"""The bus brain: a :class:`~sensorimotor.services.driver.Brain` that is an SMC service on the far
side of zenoh, so a ``reset/step`` world runs on the bus and never knows about it.

:class:`BusBrain` publishes the run, then each observation with its object label and the world's
action mask (so the service decides among the possible actions only), returns the action the service
sends, and publishes the feedback of each step as a reward event naming it, and an object the
experimenter newly places as an ``object`` event. :func:`run_world` drives a world with it
(:func:`~sensorimotor.services.driver.drive`) for ``steps`` steps, or until ``stop`` is set
(SIGINT), and ends the run; it ends it too when it gives up waiting for the service (``LinkError``)
or fails otherwise.

Restarting with the same ``run`` id continues that run.  The rule: the brain asks the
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
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any

from sct_model.events import ObsEvent, RunEvent
from sct_model.selection import Decision
from sensorimotor.services.driver import DrivenWorld, Hook, OnStep, RunReport, drive, run_event
from sensorimotor.services.link import AgentLink, LinkError

__all__ = ["BridgeReport", "BusBrain", "RunRefused", "run_world"]


class RunRefused(LinkError):
    """A ``run`` id that cannot be continued: it has ended, or it has other sizes."""


@dataclass
class BridgeReport(RunReport):
    """What a run on the bus did: the steps' counts and the link's."""

    retries: int = 0
    ended: bool = False
    """Whether the service confirmed the end of the run."""
    continued_from: int | None = None
    """Where a restart continued an existing run: the episodes it had."""


class BusBrain:
    """The service's agent over ``link``: a brain for :func:`~sensorimotor.services.driver.drive`.

    A context manager: entering waits for the service and starts run ``run`` (or, with
    ``resume``, continues it where the service has it: :attr:`continued_from`); leaving ends
    it. An observation is published when its action is asked for, so the feedback of a step and
    the object put down after it go out before the observation that completes it (the order
    the bridge always had), and the last one when the run ends (not when it fails).
    """

    def __init__(self, link: AgentLink, run: RunEvent, *, resume: bool = False) -> None:
        self.link, self.run = link, run
        self.resume = resume
        self.continued_from: int | None = None
        self.ended = False
        self._pending: ObsEvent | None = None

    @property
    def run_id(self) -> str:
        return self.run.run

    @property
    def agent_id(self) -> str:
        return self.run.agent

    def __enter__(self) -> BusBrain:
        self.link.wait_for_service()
        if self.resume:
            self.continued_from = _continues(self.link, self.run)
        self.link.start(self.run, episodes=self.continued_from or 0)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        try:
            if exc_type is None:
                self._flush()  # the last observation completes the last step
        finally:
            self.ended = self.link.end()

    @property
    def retries(self) -> int:
        return self.link.resent

    def _flush(self) -> None:
        if self._pending is not None:
            obs, self._pending = self._pending, None
            self.link.observe(obs)  # its action is never executed

    def observe(self, obs: ObsEvent) -> None:
        self._flush()
        self._pending = obs

    def decide(self) -> Decision:
        obs, self._pending = self._pending, None
        if obs is None:
            raise RuntimeError("decide() before an observation")
        action = self.link.observe(obs)
        return Decision(action.a, action.mode)

    def reward(self, t: int, value: int) -> None:
        self.link.reward(t, value)

    def place(self, t: int, label: str) -> None:
        self.link.place(t, label)


def run_world(
    world: DrivenWorld,
    link: AgentLink,
    *,
    steps: int,
    seed: int = 0,
    run: str | None = None,
    histories: Sequence[int] = (1, 2, 3),
    config: dict[str, Any] | None = None,
    stop: threading.Event | None = None,
    on_step: Callable[[int, dict[str, Any]], None] | None = None,
    hooks: Sequence[Hook] = (),
) -> BridgeReport:
    """Drive ``world`` for ``steps`` steps with the actions the service sends over ``link``.

    ``run``: the run id (a new one if None; a given one continues that run where the service
    has it, see the module docstring). ``on_step`` is called with the steps done and the
    step's info after every step; ``hooks`` go to :func:`~sensorimotor.services.driver.drive`."""
    run_id = run or f"{world.name}-{uuid.uuid4().hex[:8]}"
    event = run_event(
        world, run=run_id, agent=link.agent, seed=seed, histories=histories, config=config
    )
    every = [*hooks]
    if on_step is not None:
        call = on_step
        every.append(OnStep(lambda step: call(step.t, step.info)))
    with BusBrain(link, event, resume=run is not None) as brain:
        counted = drive(world, brain, steps, every, seed=seed, stop=stop)
    return BridgeReport(
        **vars(counted),
        retries=brain.retries,
        ended=brain.ended,
        continued_from=brain.continued_from,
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

"""The adapter's side of the wire protocol: publish what the world does, wait for actions.

An :class:`AgentLink` is what a world adapter (simulator, EV3 robot) or a scripted test uses to
talk to the service: it announces the run, publishes each observation and waits for the action
the service decides for it, retrying the observation when no action comes in time (the service
answers a retry with the same action and counts it once).  A retry first sends again every
run, reward and object event published since the last action arrived, so a service killed
and restarted in between loses nothing (the log stores each event once).  While the agent is
paused (a ``pause`` control message on the bus), the link waits without retrying.

Outages: the link retries with backoff (the wait between tries doubles from ``timeout`` up to
:data:`MAX_BACKOFF_S`) until ``give_up_after`` seconds have passed without an action (default
:data:`GIVE_UP_AFTER_S`, five minutes), saying on the ``sct.link`` logger what it waits for;
only then does it raise :class:`LinkError`.  A service that is restarted within that time
answers the retried observation, and the run goes on as if nothing happened.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from types import TracebackType
from typing import Any

import zenoh

from sct_model.events import (
    ActionEvent,
    EndEvent,
    Event,
    ObjectEvent,
    ObsEvent,
    RewardEvent,
    RunEvent,
)
from sensorimotor.services import protocol
from sensorimotor.services.bus import undeclare_all

SPIN_S = 0.002
"""How long :meth:`AgentLink.observe` polls for the action before it sleeps between polls."""
GIVE_UP_AFTER_S = 300.0
"""How long a link waits for an action through an outage before it gives up (5 minutes)."""
MAX_BACKOFF_S = 5.0
"""The longest wait between two tries."""

log = logging.getLogger("sct.link")


class LinkError(RuntimeError):
    """No service answered (in time), or the link was closed."""


class AgentLink:
    """Publishes an agent's events and receives its actions (see the module docstring)."""

    def __init__(
        self,
        session: zenoh.Session,
        agent: str,
        *,
        timeout: float = 2.0,
        retries: int | None = None,
        role: str = "adapter",
        spin_s: float = SPIN_S,
        give_up_after: float = GIVE_UP_AFTER_S,
    ) -> None:
        self.session = session
        self.agent = agent
        self.timeout = timeout
        self.retries = retries
        """A fixed number of tries of ``timeout`` each (no backoff), where given; else the
        link retries with backoff for ``give_up_after`` seconds."""
        self.give_up_after = give_up_after
        self.role = role
        self.run: str | None = None
        self.episode = 0
        """Episodes begun on this link (an obs t=0 begins one), as the fold counts them."""
        self.n_actions: int | None = None
        """The run's actions: an action outside them, or one the observation's mask does not
        allow, is no answer (no service decides it; a peer on an open bus may send it)."""
        self.spin_s = spin_s
        """How long :meth:`observe` polls for the action, giving up the CPU between polls,
        before it sleeps between polls: across processes on these VMs a thread that sleeps
        runs its next step much slower (docs/performance.md).  0: no polling, a callback
        hands each action over (the better choice where the service shares the session)."""
        self.paused = threading.Event()
        self._actions: Any = None  # the channel, where polling
        self._queue: queue.SimpleQueue[ActionEvent] | None = None  # else the callback's queue
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._declared: list[Any] = []
        self.sent = 0
        self.resent = 0
        self._unacked: list[Event] = []

    def __enter__(self) -> AgentLink:
        s = self.session
        for topic in ("run", "obs", "reward", "object"):
            self._pubs[topic] = s.declare_publisher(
                protocol.key(self.agent, topic),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        key = protocol.key(self.agent, "action")
        if self.spin_s > 0:
            self._actions = s.declare_subscriber(key, zenoh.handlers.FifoChannel(1024))
            self._declared.append(self._actions)
        else:
            self._queue = queue.SimpleQueue()
            self._declared.append(
                s.declare_subscriber(key, zenoh.handlers.Callback(self._on_action, indirect=False))
            )
        self._declared.append(
            s.declare_subscriber(protocol.key(self.agent, "control"), self._on_control)
        )
        self._declared.append(
            s.liveliness().declare_token(protocol.live_key(self.role, self.agent))
        )
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything; safe to call twice."""
        undeclare_all([*reversed(self._declared), *self._pubs.values()])
        self._declared.clear()
        self._pubs.clear()

    # -- receiving ------------------------------------------------------------------------
    def _on_action(self, sample: zenoh.Sample) -> None:
        event = self._decode_action(sample)
        if event is not None and self._queue is not None:
            self._queue.put(event)

    def _decode_action(self, sample: zenoh.Sample) -> ActionEvent | None:
        try:
            event = protocol.decode_event(sample.payload.to_bytes(), self.agent, "action")
        except protocol.ProtocolError:
            return None
        return event if isinstance(event, ActionEvent) else None

    def _next_action(self, timeout: float) -> ActionEvent | None:
        """The next action that arrives within ``timeout`` s: from the callback's queue, or
        polled, yielding the CPU between polls for ``spin_s``, then sleeping between polls."""
        if self._queue is not None:
            try:
                return self._queue.get(timeout=timeout)
            except queue.Empty:
                return None
        now = time.perf_counter()
        spin_until = now + self.spin_s
        deadline = now + timeout
        while True:
            sample = self._actions.try_recv()
            if sample is not None:
                event = self._decode_action(sample)
                if event is not None:
                    return event
                continue
            now = time.perf_counter()
            if now >= deadline:
                return None
            if now < spin_until:
                os.sched_yield()
            else:  # a tenth of the time waited so far, 0.2 to 5 ms: little CPU, little delay
                time.sleep(min(0.005, max(0.0002, (now - spin_until) / 10)))

    def _on_control(self, sample: zenoh.Sample) -> None:
        try:
            control = protocol.decode_control(sample.payload.to_bytes(), self.agent)
        except protocol.ProtocolError:
            return
        if control.command == "pause":
            self.paused.set()
        elif control.command == "resume":
            self.paused.clear()

    # -- sending --------------------------------------------------------------------------
    def wait_for_service(self, timeout: float = 5.0) -> None:
        """Block until a service subscribes to this agent's observations."""
        pub = self._pubs["obs"]
        deadline = time.monotonic() + timeout
        while not _matching(pub):
            if time.monotonic() > deadline:
                raise LinkError(
                    f"no SMC service subscribes to {protocol.key(self.agent, 'obs')} after "
                    f"{timeout:.0f} s: is `sct serve` running, are the endpoints right, and "
                    "(with a zenoh config) do the user name and password match the service's?"
                )
            time.sleep(0.01)

    def publish(self, event: Event) -> None:
        """Publish an event.  Everything but observations is kept until the next action
        arrives (the service handles messages in order and logs before it answers, so an
        action acknowledges all that came before it) and is sent again with a retry."""
        topic = protocol.KIND_TOPIC[event.kind]
        self._pubs[topic].put(protocol.encode_event(event))
        self.sent += 1
        if not isinstance(event, ObsEvent):
            self._unacked.append(event)

    def start(self, run: RunEvent, episodes: int = 0) -> None:
        """Publish the run; ``episodes``: how many it had already (a continued run goes on
        with the next one, and its actions carry that episode's number)."""
        if run.agent != self.agent:
            raise ValueError(f"run event of agent {run.agent!r} on the link of {self.agent!r}")
        self.run = run.run
        self.episode = episodes
        self.n_actions = run.n_actions
        self.publish(run)

    def observe(self, obs: ObsEvent) -> ActionEvent:
        """Publish s(t) and return the action a(t) the service decided for it (of this
        episode: a late answer from another one, as in one-step episodes, is skipped)."""
        if obs.t == 0:
            self.episode += 1
        self.publish(obs)
        tries = 0
        wait = self.timeout
        started = time.monotonic()
        while True:
            action = self._next_action(wait)
            if action is None:
                if self.paused.is_set():
                    started = time.monotonic()  # a pause is no outage
                    continue
                tries += 1
                waited = time.monotonic() - started
                if self._give_up(tries, waited):
                    raise LinkError(
                        f"no action for {self.agent} t={obs.t} after {tries} tries in "
                        f"{waited:.0f} s: is `sct serve` running, and can this program reach "
                        "it (endpoints, user and password)?"
                    ) from None
                if self.retries is None:
                    wait = min(wait * 2, MAX_BACKOFF_S)
                    if tries == 1 or tries % 5 == 0:
                        log.warning(
                            "no action from the service for %s t=%d for %.0f s; waiting for it "
                            "on %s (trying again in %.0f s, giving up after %.0f s)",
                            self.agent,
                            obs.t,
                            waited,
                            protocol.key(self.agent, "action"),
                            wait,
                            self.give_up_after,
                        )
                # a retry: what the service may have lost, then the observation again; it
                # stores duplicates once and answers with the action already decided
                for event in list(self._unacked):
                    self._pubs[protocol.KIND_TOPIC[event.kind]].put(protocol.encode_event(event))
                self.publish(obs)
                self.resent += 1
                continue
            same_episode = action.episode is None or action.episode == self.episode
            if action.run == obs.run and action.t == obs.t and same_episode:
                if not self._possible(action.a, obs):
                    log.warning(
                        "skipped action a=%d for %s t=%d: not allowed", action.a, self.agent, obs.t
                    )
                    continue
                self._unacked.clear()
                return action
            # a late answer to an earlier retry: skip it

    def _possible(self, a: int, obs: ObsEvent) -> bool:
        if self.n_actions is not None and not 0 <= a < self.n_actions:
            return False
        return obs.mask is None or (0 <= a < len(obs.mask) and obs.mask[a])

    def _give_up(self, tries: int, waited: float) -> bool:
        if self.retries is not None:
            return tries > self.retries
        return waited >= self.give_up_after

    def run_state(self, run: str) -> dict[str, Any] | None:
        """The service's summary of ``run`` of this agent, None where it has none (or no
        service answers within half a second)."""
        for state in self._states(run):
            for agent in state.get("agents", []):
                if isinstance(agent, dict) and agent.get("run") == run:
                    return agent
        return None

    def reward(self, t: int, value: int) -> None:
        assert self.run is not None, "start() the run first"
        self.publish(RewardEvent(run=self.run, agent=self.agent, t=t, value=value))

    def place(self, t: int, label: str | None) -> None:
        assert self.run is not None, "start() the run first"
        self.publish(ObjectEvent(run=self.run, agent=self.agent, t=t, label=label))

    def end(self, wait: float = 2.0) -> bool:
        """End the run; with ``wait`` > 0, until the service reports it ended (True), asking
        again and re-sending what it may have missed.  False if it did not say so in time."""
        if self.run is None:
            return True
        self.publish(EndEvent(run=self.run, agent=self.agent))
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline:
            if self._ended_at_service():
                self._unacked.clear()
                return True
            for event in list(self._unacked):
                self._pubs[protocol.KIND_TOPIC[event.kind]].put(protocol.encode_event(event))
            time.sleep(0.05)
        return wait <= 0

    def _ended_at_service(self) -> bool:
        if self.run is None:
            return False
        state = self.run_state(self.run)
        return bool(state is not None and state.get("ended"))

    def _states(self, run: str) -> list[dict[str, Any]]:
        asked = protocol.encode({"run": run})  # that run alone (services/state.py)
        try:
            key = protocol.key(self.agent, "state")
            replies = list(self.session.get(key, payload=asked, timeout=0.5))
        except Exception:
            return []
        states = []
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                states.append(protocol.decode(reply.ok.payload.to_bytes()))
            except protocol.ProtocolError:
                continue
        return states


def _matching(publisher: zenoh.Publisher) -> bool:
    """Whether a subscriber matches (a MatchingStatus object at run time, a bool in the stub)."""
    status: Any = publisher.matching_status
    return bool(getattr(status, "matching", status))

"""What the agent host returns for one message: the events to store, the actions to publish,
the refusal with its reason, and what it needs fetched first (services/agent.py)."""

from __future__ import annotations

from dataclasses import dataclass, field

from sct_model.events import ActionEvent, Event
from sct_model.fold import AgentState


@dataclass(frozen=True, slots=True)
class Refusal:
    """Why a message was not taken: ``reason`` is a short fixed name to count it by
    (services/rejections.py), ``why`` says what was wrong; ``internal`` marks a failure of
    the host's own code rather than of the message."""

    reason: str
    why: str
    internal: bool = False


@dataclass(frozen=True, slots=True)
class Need:
    """The host lacks the state of ``agent`` to take a message: fetch it and hand it over
    (:meth:`AgentHost.adopt`), then take the message again.  ``run`` set: one parked run,
    from where it was parked (services/parking.py); ``run`` None: every run of the agent,
    from the log, once this shard has claimed the agent (services/ownership.py)."""

    agent: str
    run: str | None = None
    room: str | None = None
    """(A claim.) The agent to let go of once the claim is granted: the shard holds its
    bound, and this is the least recently heard of agent with no running run."""


@dataclass(slots=True)
class Outcome:
    """What taking one message (or a sweep) came to.

    ``events`` are stored in one transaction, in order, and only then are ``actions``
    published: the host has folded both, so the store must take them before anyone hears of
    them.  ``refusal``: the message was not taken (nothing of it is in ``events``).
    ``needs``: nothing was done; fetch what it names first.  ``released``: agents whose
    claim a shard lets go now; ``parked``: states that left memory, to keep where parked
    agents wait; ``abandoned``: (run, agent, seconds silent) of runs the host ended."""

    events: list[Event] = field(default_factory=list)
    actions: list[ActionEvent] = field(default_factory=list)
    refusal: Refusal | None = None
    needs: Need | None = None
    released: list[str] = field(default_factory=list)
    parked: list[AgentState] = field(default_factory=list)
    abandoned: list[tuple[str, str, float]] = field(default_factory=list)

    def refuse(self, reason: str, why: str, *, internal: bool = False) -> Outcome:
        self.refusal = Refusal(reason, why, internal)
        return self

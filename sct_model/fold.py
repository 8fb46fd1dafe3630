"""The model is a fold of the log: ``Fold.apply`` applies one event; replay, the live service
and the tests all go through it.

Rules of the fold (one agent = one (run, agent) pair, started by its ``run`` event):

* ``obs`` with t = 0 starts an episode (``SMCModel.reset``); ``obs`` t > 0 completes step t-1,
  which needs the ``action`` of t-1 before it: ``SMCModel.step(a(t-1), s(t), ...)``.  The step's
  object is the observation's ``object`` label, else the label of the last ``object`` event.
* ``reward`` names the step it rewards.  A step already folded gets it at once
  (``SMCModel.feedback``); a reward that arrives before the observation completing its step waits
  (pending) and is folded with that step.  A step takes at most one reward and one penalty;
  extra ones, and pending rewards of an episode that ends before their step, are dropped and
  counted (``AgentState.dropped``).
* ``phase`` switches phase and/or strategy; ``object`` sets the current object; ``end`` ends the
  run.

``Fold.apply_columns`` folds a stretch of obs/action/reward events of one agent at once with
numpy and leaves exactly the state that ``apply`` on each event would (counts bit for bit; the
belief up to floating-point rounding).
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Hashable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from sct_model.belief import BeliefConfig
from sct_model.context import KeyWidthError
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
    event_from_dict,
    event_to_dict,
)
from sct_model.model import LabelCodes, SMCModel, Steps
from sct_model.rng import DecisionRNG
from sct_model.selection import Decision, Strategy, strategy
from sct_model.trajectory import Trajectory

MODEL_VERSION = 1
"""Bumped whenever a change makes old snapshots describe a different model."""

COLUMN_KINDS = (Kind.OBS, Kind.ACTION, Kind.REWARD, Kind.OBJECT)
"""The kinds a :class:`StepColumns` stretch holds."""

IntArray = npt.NDArray[np.int64]


class FoldError(ValueError):
    """An event that does not fit the agent's state (out of order, unknown agent, ...)."""


@dataclass(frozen=True, slots=True)
class StepColumns:
    """A stretch of obs/action/reward/object events of one agent in seq order, as columns."""

    kind: npt.NDArray[np.int8]
    """The :class:`~sct_model.events.Kind` of each event (obs, action, reward, object)."""
    t: IntArray
    value: IntArray
    """s for obs, a for action, +1/-1 for reward (unused for object)."""
    obj: npt.NDArray[np.int32]
    """Index into ``labels`` for an obs with an object label or an object event, else -1."""
    labels: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.kind)


def same_obs(a: ObsEvent | None, b: ObsEvent) -> bool:
    """Whether two observations say the same (everything but the schema version)."""
    return a is not None and obs_identity(a) == obs_identity(b)


Opening = TypeVar("Opening", bound=Hashable)


def next_episode(
    episode: int, opening: Opening | None, kind: int, t: int, this: Opening | None = None
) -> tuple[int, Opening | None]:
    """**The episode rule**, the one place it is written: the episode of an event of kind
    ``kind`` (a :class:`~sct_model.events.Kind`) at ``t`` in a stream whose current episode
    is ``episode`` (counted from 1; 0 before the first), and what identifies that episode's
    opening observation afterwards.

    ``opening`` identifies the current episode's obs(0) while the episode has no obs with
    t >= 1 yet (None otherwise, or where it is not known); ``this`` identifies the event
    itself when it is an obs.  An ``obs`` with t = 0 starts a new episode unless it is that
    very opening again (a retry: the same episode); an ``obs`` with t >= 1 ends the opening;
    a ``run`` event is episode 0 and starts the count afresh; other kinds change nothing.
    The fold (:class:`Position`) identifies an observation by its fields, the store
    (:class:`sensorimotor.store.codec.EpisodeCounter`) by its stored columns."""
    if kind == Kind.OBS:
        if t > 0:
            return episode, None
        if opening is not None and opening == this:
            return episode, opening
        return episode + 1, this
    if kind == Kind.RUN:
        return 0, None
    return episode, opening


def obs_identity(obs: ObsEvent | None) -> tuple[Any, ...] | None:
    """What tells one observation from another for the episode rule (all of it but the
    schema version); None for no observation."""
    if obs is None:
        return None
    return (obs.t, obs.s, obs.object, obs.raw, obs.mask)


def check_run(event: RunEvent) -> Strategy:
    """The strategy of a run event whose model can be built; FoldError otherwise."""
    name = event.config.get("strategy", "schema")
    try:
        chosen = strategy(str(name))
        SMCModel(event.n_actions, event.n_sensors, event.histories, belief=None)
    except ValueError as exc:
        raise FoldError(f"run {event.run!r} of agent {event.agent!r}: {exc}") from None
    return chosen


@dataclass
class Position:
    """Where one agent's stream stands, as far as taking its next event goes.

    :meth:`admit` is **the rule of the log**: an event is new (True, and the position moves
    on), a duplicate of one already taken (False, nothing changes), or refused
    (:class:`FoldError` naming why, nothing changes).  The fold applies an event only where
    its position admits it as new; every writer stores an event only where the fold (or a
    :class:`Gate` of positions alone) admits it after everything stored before it.

    * ``obs`` t = 0 starts an episode, unless the episode is still at t = 0 and began with
      this very observation (a retry: duplicate), by :func:`next_episode`.  ``obs`` t > 0
      needs the action of t-1 before it; the latest observation repeated is a duplicate.
      ``s`` must be in range and a ``mask`` must have one entry per action.
    * ``action`` t needs obs(t) and no action for t yet (the same action again: duplicate);
      ``a`` in range and allowed by the mask of obs(t); an ``episode`` it names must be the
      current one (an earlier one: a late duplicate).
    * ``reward``: the same value for the same step of this episode again is a duplicate.
    * ``object`` and ``phase`` repeated at the same t in one episode are duplicates; a phase
      must name a known strategy.
    * nothing follows ``end`` but the same ``end`` (a duplicate); a ``run`` of a stream
      that has one is a duplicate if it is the same, else refused.
    """

    run: RunEvent
    t: int = -1
    """t of the latest observation of the current episode (-1 before the first)."""
    last_action: tuple[int, int] | None = None
    """(t, a) of the latest action of the current episode."""
    ended: bool = False
    episode: int = 0
    """The current episode, counted from 1 (0 before the first observation)."""
    mask: tuple[bool, ...] | None = None
    """The actions the latest observation allows (None: all)."""
    opening: ObsEvent | None = field(default=None, repr=False)
    """The current episode's obs(0) while it is at t = 0 (None: not known or later)."""
    last_obs: ObsEvent | None = field(default=None, repr=False)
    """The latest observation (None: not known)."""
    feedback: set[tuple[int, int]] = field(default_factory=set, repr=False)
    """(t, value) of the rewards and penalties taken in this episode."""
    marks: set[tuple[Any, ...]] = field(default_factory=set, repr=False)
    """Object and phase events taken in this episode."""

    def admit(self, event: Event) -> bool:
        """True: ``event`` is new and taken; False: a duplicate; FoldError: refused."""
        if isinstance(event, RunEvent):
            if event == self.run or _same_run(event, self.run):
                return False
            raise FoldError(
                f"run {event.run!r} of agent {event.agent!r} has already started "
                "(with other settings)"
            )
        if self.ended:
            if isinstance(event, EndEvent):
                return False
            raise FoldError(
                f"{event.kind} event after the end of run {self.run.run!r} of agent "
                f"{self.run.agent!r}"
            )
        if isinstance(event, ObsEvent):
            return self._admit_obs(event)
        if isinstance(event, ActionEvent):
            return self._admit_action(event)
        if isinstance(event, RewardEvent):
            if (event.t, event.value) in self.feedback:
                return False
            self.feedback.add((event.t, event.value))
            return True
        if isinstance(event, ObjectEvent | PhaseEvent):
            if isinstance(event, PhaseEvent) and event.strategy is not None:
                try:
                    strategy(event.strategy)
                except ValueError as exc:
                    raise FoldError(f"phase event: {exc}") from None
            mark = (
                (event.kind, event.t, event.label)
                if isinstance(event, ObjectEvent)
                else (event.kind, event.t, event.phase, event.strategy)
            )
            if mark in self.marks:
                return False
            self.marks.add(mark)
            return True
        if isinstance(event, EndEvent):
            self.ended = True
            return True
        raise FoldError(f"unknown event kind {event.kind!r}")  # pragma: no cover

    def _admit_obs(self, e: ObsEvent) -> bool:
        n_sensors, n_actions = self.run.n_sensors, self.run.n_actions
        if e.s >= n_sensors:
            raise FoldError(f"obs s={e.s} out of range; allowed: 0..{n_sensors - 1}")
        if e.mask is not None and len(e.mask) != n_actions:
            raise FoldError(
                f"obs mask has {len(e.mask)} entries; allowed: one per action ({n_actions})"
            )
        if e.t == 0:
            opening = obs_identity(self.opening) if self.t == 0 else None
            episode, _ = next_episode(self.episode, opening, Kind.OBS, 0, obs_identity(e))
            if episode == self.episode:
                return False  # a retried obs(0): the episode has not moved on
            self.open_episode(e)
            return True
        if e.t == self.t and same_obs(self.last_obs, e):
            return False
        if self.t != e.t - 1 or self.last_action is None or self.last_action[0] != e.t - 1:
            raise FoldError(
                f"obs t={e.t} of agent {e.agent!r} does not follow: the episode is at "
                f"t={self.t}" + ("" if self.last_action else " with no action yet")
            )
        self.t = e.t
        self.opening = None
        self.last_obs = e
        self.mask = e.mask
        return True

    def _admit_action(self, e: ActionEvent) -> bool:
        if e.episode is not None and e.episode != self.episode:
            if 0 < e.episode < self.episode:
                return False  # a late duplicate from an earlier episode
            raise FoldError(
                f"action t={e.t} of agent {e.agent!r} names episode {e.episode}; the agent "
                f"is in episode {self.episode}"
            )
        if e.a >= self.run.n_actions:
            raise FoldError(f"action a={e.a} out of range; allowed: 0..{self.run.n_actions - 1}")
        if self.last_action == (e.t, e.a) and self.t == e.t:
            return False  # the same action again
        if self.t != e.t or (self.last_action is not None and self.last_action[0] == e.t):
            raise FoldError(
                f"action t={e.t} of agent {e.agent!r} does not follow: the episode is at "
                f"t={self.t}" + (" and a(t) is already decided" if self.t == e.t else "")
            )
        if self.mask is not None and not self.mask[e.a]:
            allowed = [a for a, ok in enumerate(self.mask) if ok]
            raise FoldError(
                f"action a={e.a} at t={e.t} of agent {e.agent!r} is not allowed by the mask "
                f"of obs t={e.t}; allowed: {allowed}"
            )
        self.last_action = (e.t, e.a)
        return True

    def open_episode(self, opening: ObsEvent | None) -> None:
        """Start the next episode with its obs(0) (``opening``; None: not read, as in a
        replay by columns)."""
        self.episode += 1
        self.t = 0
        self.last_action = None
        self.opening = self.last_obs = opening
        self.mask = None if opening is None else opening.mask
        self.feedback = set()
        self.marks = set()

    @property
    def decided(self) -> bool:
        """Whether a(t) of the latest observation is decided."""
        return self.last_action is not None and self.last_action[0] == self.t

    def copy(self) -> Position:
        return Position(
            self.run,
            self.t,
            self.last_action,
            self.ended,
            self.episode,
            self.mask,
            self.opening,
            self.last_obs,
            set(self.feedback),
            set(self.marks),
        )


def _same_run(a: RunEvent, b: RunEvent) -> bool:
    return event_to_dict(a) == event_to_dict(b)


class Gate:
    """The positions of many streams: what the log would take next, without the models.

    ``admit`` takes one event (True new, False duplicate, FoldError refused)."""

    def __init__(self) -> None:
        self.positions: dict[tuple[str, str], Position] = {}

    def admit(self, event: Event) -> bool:
        key = (event.run, event.agent)
        pos = self.positions.get(key)
        if pos is None:
            if not isinstance(event, RunEvent):
                raise FoldError(
                    f"no run event for run {event.run!r}, agent {event.agent!r} before this"
                )
            check_run(event)
            self.positions[key] = Position(event)
            return True
        return pos.admit(event)


@dataclass(kw_only=True)
class AgentState(Position):
    """What the fold knows of one agent: its position, run, model and rewards."""

    model: SMCModel
    strategy: Strategy
    phase: str | None = None
    object: str | None = None
    pending: dict[int, list[int]] = field(default_factory=dict)
    rewards: int = 0
    penalties: int = 0
    dropped: int = 0
    decisions: int = 0
    matches: int = 0
    mismatch: dict[str, Any] | None = None
    """The first recorded decision that a verifying fold computed differently."""
    rng: DecisionRNG | None = field(default=None, repr=False, compare=False)

    def decide(self) -> Decision:
        """The decision for a(t) from the current state, within the mask of obs(t), with this
        step's own generator ``DecisionRNG(seed).at(episode, t)``: the one way every agent
        decides."""
        if self.rng is None:
            self.rng = DecisionRNG(self.run.seed)
        mask = self.mask
        allowed = None if mask is None or all(mask) else mask
        learn = getattr(self.strategy, "learn", None)
        if learn is not None:  # a learning baseline (sct_model.baselines) sees the step done
            learn(self.model, self.rewards - self.penalties, self.episode)
        return self.model.select(self.rng.at(self.episode, self.t), self.strategy, allowed)

    def summary(self) -> dict[str, Any]:
        m = self.model
        return {
            "run": self.run.run,
            "agent": self.run.agent,
            "world": self.run.world,
            "seed": self.run.seed,
            "n_actions": self.run.n_actions,
            "n_sensors": self.run.n_sensors,
            "phase": self.phase,
            "strategy": self.strategy.name,
            "episodes": m.episodes,
            "steps": m.total_steps,
            "t": self.t,
            "rewards": self.rewards,
            "penalties": self.penalties,
            "dropped": self.dropped,
            "pending": sum(len(v) for v in self.pending.values()),
            "ended": self.ended,
            "histories": {
                str(h): {
                    "smcs": m.n_smcs(h),
                    "contexts": m.n_contexts(h),
                    "possible_smcs": m.possible_smcs(h),
                }
                for h in m.histories
            },
            "objects": {
                label: {str(h): m.n_smcs(h, label) for h in m.histories}
                for label in m.object_labels
            },
            "belief": {str(h): m.belief_values(h) for h in m.histories},
            **({"belief_mix": m.belief_values("mix")} if m.mixture_belief else {}),
        }


class Fold:
    """Folds an event stream of any number of agents: ``model = fold(events)``."""

    def __init__(
        self,
        histories: Sequence[int] | None = None,
        belief: BeliefConfig | None = BeliefConfig(),  # noqa: B008 - frozen, immutable
        verify: bool = False,
    ) -> None:
        self.histories = None if histories is None else tuple(histories)
        self.belief = belief
        self.verify = verify
        self.agents: dict[tuple[str, str], AgentState] = {}
        self.events = 0
        """Events taken as new (duplicates are not counted)."""
        self._duplicates = 0

    @property
    def version_tag(self) -> str:
        hs = "run" if self.histories is None else ",".join(map(str, self.histories))
        belief = "none" if self.belief is None else self.belief.tag()
        return f"sct-fold/{MODEL_VERSION}/h={hs}/belief={belief}"

    def state(self, run: str, agent: str) -> AgentState:
        try:
            return self.agents[(run, agent)]
        except KeyError:
            raise FoldError(f"no run event for run {run!r}, agent {agent!r} before this") from None

    # -- the narrow view of an agent (what the service reads) ------------------------------
    def position(self, run: str, agent: str) -> Position:
        """Where the agent's stream stands: t, its action, episode, mask, ended."""
        return self.state(run, agent)

    def knows(self, run: str, agent: str) -> bool:
        """Whether the run of ``agent`` has started."""
        return (run, agent) in self.agents

    def positions(self) -> Iterator[tuple[tuple[str, str], Position]]:
        """(run, agent) and position of every agent, in the order they started."""
        yield from self.agents.items()

    def summary_of(self, run: str, agent: str) -> dict[str, Any]:
        """The JSON-ready state of one agent (the state query's answer)."""
        return self.state(run, agent).summary()

    def detach(self, run: str, agent: str) -> AgentState:
        """Take the agent's state out of the fold (it leaves memory; the log keeps it)."""
        state = self.state(run, agent)
        del self.agents[(run, agent)]
        return state

    def attach(self, state: AgentState) -> None:
        """Put back a state that :meth:`detach` took out or a replay of the log made."""
        self.agents[(state.run.run, state.run.agent)] = state

    def recall(self, obs: ObsEvent) -> None:
        """Take the agent's latest observation in full (its raw values and mask), which a
        replay by columns does not read; ``obs`` must be the one at the agent's t."""
        st = self.state(obs.run, obs.agent)
        if obs.t != st.t:
            raise FoldError(f"obs t={obs.t} is not the latest of agent {obs.agent!r} (t={st.t})")
        st.last_obs, st.mask = obs, obs.mask
        st.opening = obs if obs.t == 0 else None

    # -- one event ------------------------------------------------------------------------
    def apply(self, event: Event) -> bool:
        """Apply one event to the state of its agent: True if it was new, False if it was a
        duplicate (nothing changes); :class:`FoldError` if the fold refuses it (nothing
        changes either).  The rules are :meth:`Position.admit`'s."""
        if isinstance(event, RunEvent) and (event.run, event.agent) not in self.agents:
            self._start(event)
            self.events += 1
            return True
        st = self.state(event.run, event.agent)
        if isinstance(event, ObsEvent):
            new = self._obs(st, event)
        elif isinstance(event, ActionEvent):
            new = self._action(st, event)
        elif isinstance(event, RewardEvent):
            new = self._reward(st, event)
        else:
            new = st.admit(event)
            if new and isinstance(event, ObjectEvent):
                st.object = event.label
            elif new and isinstance(event, PhaseEvent):
                if event.strategy is not None:
                    st.strategy = strategy(event.strategy)
                if event.phase is not None:
                    st.phase = event.phase
        if new:
            self.events += 1
        return new

    def act(self, run: str, agent: str) -> ActionEvent:
        """Decide a(t) for obs(t) of ``agent`` (:meth:`AgentState.decide`), build the action
        event (with its episode) and apply it: how every learning agent acts."""
        st = self.state(run, agent)
        decision = st.decide()
        action = ActionEvent(
            run=run,
            agent=agent,
            t=st.t,
            a=decision.action,
            mode=decision.mode,
            episode=st.episode,
        )
        self.apply(action)
        return action

    def _start(self, event: RunEvent) -> None:
        histories = self.histories if self.histories is not None else event.histories
        chosen = check_run(event)
        try:
            model = SMCModel(
                event.n_actions, event.n_sensors, histories, strategy=chosen, belief=self.belief
            )
        except KeyWidthError as exc:  # the run is sound: the history lengths asked are not
            raise KeyWidthError(
                f"run {event.run!r} of agent {event.agent!r}, folded with other history "
                f"lengths: {exc}"
            ) from None
        except ValueError as exc:
            raise FoldError(f"run {event.run!r} of agent {event.agent!r}: {exc}") from None
        phase = event.config.get("phase")
        self.agents[(event.run, event.agent)] = AgentState(
            event, model=model, strategy=chosen, phase=None if phase is None else str(phase)
        )

    def _obs(self, st: AgentState, e: ObsEvent) -> bool:
        before = st.last_action
        if not st.admit(e):
            return False
        if e.t == 0:
            st.dropped += sum(len(v) for v in st.pending.values())
            st.pending = {}
            st.model.reset(e.s)
            return True
        assert before is not None  # admitted: a(t-1) came before
        values = st.pending.pop(e.t - 1, [])
        label = e.object if e.object is not None else st.object
        first = values[0] if values else 0
        st.model.step(before[1], e.s, first, label)
        self._count(st, first)
        for v in values[1:]:
            self._feedback(st, e.t - 1, v)
        return True

    def _action(self, st: AgentState, e: ActionEvent) -> bool:
        recomputed = st.decide() if self.verify and st.t == e.t and not st.decided else None
        if not st.admit(e):
            return False
        if recomputed is not None:
            st.decisions += 1
            if recomputed.action == e.a:
                st.matches += 1
            elif st.mismatch is None:
                st.mismatch = {
                    "run": e.run,
                    "agent": e.agent,
                    "episode": st.episode,
                    "t": e.t,
                    "recorded": {"a": e.a, "mode": e.mode},
                    "recomputed": {"a": recomputed.action, "mode": recomputed.mode},
                }
        return True

    def _reward(self, st: AgentState, e: RewardEvent) -> bool:
        if not st.admit(e):
            return False
        self._take_reward(st, e.t, e.value)
        return True

    def _take_reward(self, st: AgentState, t: int, value: int) -> None:
        if t < st.t:  # step t is folded: s(t+1) has been observed
            self._feedback(st, t, value)
        else:
            st.pending.setdefault(t, []).append(value)

    def _feedback(self, st: AgentState, t: int, value: int) -> None:
        try:
            st.model.feedback(t, value)
        except ValueError:
            st.dropped += 1
            return
        self._count(st, value)

    @staticmethod
    def _count(st: AgentState, value: int) -> None:
        if value == 1:
            st.rewards += 1
        elif value == -1:
            st.penalties += 1

    def apply_all(self, events: Iterable[Event]) -> None:
        for e in events:
            self.apply(e)

    # -- many events at once ----------------------------------------------------------------
    def apply_columns(self, run: str, agent: str, cols: StepColumns) -> None:
        """Fold a stretch of obs/action/reward events of one agent at once.

        Leaves the state that ``apply`` on each event would leave.  A stretch that does not
        have the regular obs, action, obs, ... pattern (or any stretch while verifying
        decisions) goes through ``apply`` one event at a time, so errors are the same too.
        """
        st = self.state(run, agent)
        n = len(cols)
        if n == 0:
            return
        if self.verify or not self._columns_regular(st, cols):
            self._apply_slow(st, cols)
            return
        kind, t, _value = cols.kind, cols.t, cols.value
        pos = np.arange(n)
        obs_pos = pos[kind == Kind.OBS]
        ep_starts = obs_pos[t[obs_pos] == 0]
        bounds = [0, *ep_starts.tolist(), n]
        stretches = [
            self._segment(st, cols, lo, hi) for lo, hi in itertools.pairwise(bounds) if hi > lo
        ]
        st.model.fold_episodes([s for s in stretches if s is not None])
        self.events += n - self._duplicates
        self._duplicates = 0

    def apply_columns_traced(
        self, run: str, agent: str, cols: StepColumns, smcs: Sequence[int] | None = None
    ) -> Trajectory | None:
        """:meth:`apply_columns`, and the belief and distinct SMCs after each observation of
        ``cols`` (:meth:`SMCModel.fold_traced`: the trajectory's points are the observations,
        in order), equal to what ``apply`` of each event would give after it.  ``smcs``:
        ``n_smcs(h)`` of every h now, where the caller keeps them.

        None, and nothing applied, where the stretch would not fold exactly as its events do
        one by one (not regular, verifying decisions, an obs(0) that may repeat its episode's
        opening) or the model keeps no trajectory (:attr:`SMCModel.traceable`)."""
        st = self.state(run, agent)
        if (
            self.verify
            or not st.model.traceable
            or not self._columns_regular(st, cols)
            or self._may_repeat_opening(st, cols)
        ):
            return None
        kind, t = cols.kind, cols.t
        n = len(cols)
        obs_pos = np.flatnonzero(kind == Kind.OBS)
        bounds = [0, *obs_pos[t[obs_pos] == 0].tolist(), n]
        stretches = [
            self._segment(st, cols, lo, hi) for lo, hi in itertools.pairwise(bounds) if hi > lo
        ]
        trajectory = st.model.fold_traced([s for s in stretches if s is not None], smcs)
        self.events += n - self._duplicates
        self._duplicates = 0
        return trajectory

    @staticmethod
    def _may_repeat_opening(st: AgentState, cols: StepColumns) -> bool:
        """Whether an obs(0) of ``cols`` follows its episode's obs(0) with no action between
        (a retry, which ``apply`` may take as a duplicate)."""
        steps = (cols.kind == Kind.OBS) | (cols.kind == Kind.ACTION)
        opening = (cols.kind[steps] == Kind.OBS) & (cols.t[steps] == 0)
        if not opening.any():
            return False
        if opening[0] and st.t == 0 and not st.decided:
            return True
        return bool((opening[1:] & opening[:-1]).any())

    def _columns_regular(self, st: AgentState, cols: StepColumns) -> bool:
        """True if obs and actions alternate as a well-formed log has them."""
        kind, t, value = cols.kind, cols.t, cols.value
        if not np.isin(kind, COLUMN_KINDS).all():
            raise FoldError("step columns hold a kind other than obs, action, reward, object")
        if st.ended:
            return False
        steps = (kind == Kind.OBS) | (kind == Kind.ACTION)
        sk, stt = kind[steps], t[steps]
        if len(sk) == 0:
            return True
        m = st.model
        if (value[kind == Kind.OBS] >= m.n_sensors).any() or (value[kind == Kind.OBS] < 0).any():
            return False
        acts = value[kind == Kind.ACTION]
        if (acts >= m.n_actions).any() or (acts < 0).any():
            return False
        # expected: ... obs(t) action(t) obs(t+1) ... with obs(0) allowed anywhere after an obs
        # or an action (a new episode).  Build the expected successor of each step event.
        prev_kind = np.concatenate(([-1], sk[:-1]))
        prev_t = np.concatenate(([-1], stt[:-1]))
        if st.last_action is not None and st.last_action[0] == st.t:
            prev_kind[0], prev_t[0] = Kind.ACTION, st.t
        elif st.t >= 0:
            prev_kind[0], prev_t[0] = Kind.OBS, st.t
        is_obs = sk == Kind.OBS
        ok_obs = is_obs & ((stt == 0) | ((prev_kind == Kind.ACTION) & (stt == prev_t + 1)))
        ok_act = ~is_obs & (prev_kind == Kind.OBS) & (stt == prev_t)
        return bool((ok_obs | ok_act).all())

    def _apply_slow(self, st: AgentState, cols: StepColumns) -> None:
        run, agent = st.run.run, st.run.agent
        for k, tt, v, o in zip(
            cols.kind.tolist(),
            cols.t.tolist(),
            cols.value.tolist(),
            cols.obj.tolist(),
            strict=True,
        ):
            if k == Kind.OBS:
                label = None if o < 0 else cols.labels[o]
                self.apply(ObsEvent(run=run, agent=agent, t=tt, s=v, object=label))
            elif k == Kind.ACTION:
                self.apply(ActionEvent(run=run, agent=agent, t=tt, a=v))
            elif k == Kind.REWARD:
                self.apply(RewardEvent(run=run, agent=agent, t=tt, value=v))
            else:
                label = None if o < 0 else cols.labels[o]
                self.apply(ObjectEvent(run=run, agent=agent, t=tt, label=label))

    def _segment(self, st: AgentState, cols: StepColumns, lo: int, hi: int) -> Steps | None:
        """The steps of events lo..hi-1 (at most one episode start, at lo), for the model to
        fold; everything else of the agent's state is updated here, in event order."""
        kind = cols.kind[lo:hi]
        t = cols.t[lo:hi]
        value = cols.value[lo:hi]
        obj = cols.obj[lo:hi]
        is_obs, is_act, is_rew = kind == Kind.OBS, kind == Kind.ACTION, kind == Kind.REWARD
        obs_t, obs_s, obs_o = t[is_obs], value[is_obs], obj[is_obs]
        act_a = value[is_act]
        # the current object at each observation: the last object event before it
        current = self._current_objects(st, cols, obj, kind == Kind.OBJECT, is_obs)
        s0: int | None = None
        if bool(len(obs_t)) and obs_t[0] == 0 and is_obs[0]:
            st.dropped += sum(len(v) for v in st.pending.values())
            st.pending = {}
            s0 = int(obs_s[0])
            st.open_episode(None)
            obs_t, obs_s, obs_o = obs_t[1:], obs_s[1:], obs_o[1:]
            current = (current[0], current[1][1:])
        is_object = kind == Kind.OBJECT
        if is_object.any():  # as ``apply`` marks them, for the duplicates of this episode
            for tt, code in zip(t[is_object].tolist(), obj[is_object].tolist(), strict=True):
                st.marks.add(("object", tt, None if code < 0 else cols.labels[code]))
        # steps completed here: t0 .. t0 + len(obs_t) - 1, with actions from before or here
        t0 = st.t
        n_steps = len(obs_t)
        if st.last_action is not None and st.last_action[0] == st.t:
            actions = np.concatenate(([st.last_action[1]], act_a))
        else:
            actions = act_a
        step_actions = actions[:n_steps]
        rt, rv = self._new_rewards(st, t[is_rew], value[is_rew])
        # the column path does not read payloads: the latest observation's raw values and
        # mask are not known here (the service restores them from the log's tail)
        st.opening = st.last_obs = None
        st.mask = None
        rewarded, penalized = self._step_feedback(st, rt, rv, t0, n_steps)
        if len(actions) > n_steps:
            st.last_action = (st.t, int(actions[-1]))
        elif n_steps:
            st.last_action = (st.t - 1, int(step_actions[-1]))
        if s0 is None and n_steps == 0:
            return None
        names, current_codes = current
        codes = np.where(obs_o >= 0, obs_o, current_codes).astype(np.int64)
        return Steps(s0, step_actions, obs_s, rewarded, penalized, LabelCodes(codes, names))

    def _new_rewards(self, st: AgentState, rt: IntArray, rv: IntArray) -> tuple[IntArray, IntArray]:
        """The rewards (t, value) of a stretch that are new in their episode (a reward
        repeated in it is a duplicate, as in ``apply``); they join ``st.feedback``."""
        if not len(rt):
            return rt, rv
        new = set(zip(rt.tolist(), rv.tolist(), strict=True))
        if len(new) == len(rt) and new.isdisjoint(st.feedback):
            if st.feedback:  # the usual case, without a loop in Python
                st.feedback |= new
            else:  # the first rewards of an episode: no copy
                st.feedback = new
            return rt, rv
        fresh = []
        for pair in zip(rt.tolist(), rv.tolist(), strict=True):
            fresh.append(pair not in st.feedback)
            st.feedback.add(pair)
        if all(fresh):
            return rt, rv
        self._duplicates += len(fresh) - sum(fresh)
        keep = np.array(fresh, dtype=bool)
        return rt[keep], rv[keep]

    def _step_feedback(
        self, st: AgentState, rt: IntArray, rv: IntArray, t0: int, n_steps: int
    ) -> tuple[IntArray, IntArray]:
        """Per step t0 .. t0 + n_steps - 1 completed by a stretch, whether it is rewarded and
        whether penalized (a step takes one reward and one penalty, the rest is dropped),
        from the rewards that waited for it and those of the stretch; a reward of the stretch
        for a step before it is late feedback, one for a step beyond it waits.  Moves the
        agent on to t0 + n_steps."""
        early = [(k, v) for k, vals in st.pending.items() for v in vals]
        for k, _ in early:
            if t0 <= k < t0 + n_steps:
                st.pending.pop(k, None)
        early = [(k, v) for k, v in early if t0 <= k < t0 + n_steps]
        inside = (rt >= t0) & (rt < t0 + n_steps)
        flags = []
        for sign in (1, -1):
            steps = (
                np.concatenate(
                    (
                        np.array([k for k, v in early if v == sign], dtype=np.int64),
                        rt[inside & (rv == sign)],
                    )
                )
                - t0
            )
            counts = np.bincount(steps, minlength=n_steps)
            flags.append(np.minimum(counts, 1))
            st.dropped += int(counts.sum() - flags[-1].sum())
        for k, v in zip(rt[rt < t0].tolist(), rv[rt < t0].tolist(), strict=True):
            self._feedback(st, k, v)  # late: its step was folded before this stretch
        for k, v in zip(
            rt[rt >= t0 + n_steps].tolist(), rv[rt >= t0 + n_steps].tolist(), strict=True
        ):
            self._take_reward(st, k, v)  # its step is not completed here: it waits
        if n_steps:
            st.rewards += int(flags[0].sum())
            st.penalties += int(flags[1].sum())
            st.t = t0 + n_steps
        return flags[0], flags[1]

    @staticmethod
    def _current_objects(
        st: AgentState,
        cols: StepColumns,
        obj: npt.NDArray[np.int32],
        is_object: npt.NDArray[np.bool_],
        is_obs: npt.NDArray[np.bool_],
    ) -> tuple[tuple[str, ...], IntArray]:
        """Labels and, per observation, the code of the object the last object event before
        it set (-1: none); updates ``st.object``."""
        names = cols.labels
        start = -1
        if st.object is not None:
            if st.object not in names:
                names = (*names, st.object)
            start = names.index(st.object)
        n_obs = int(is_obs.sum())
        if not is_object.any():
            return names, np.full(n_obs, start, dtype=np.int64)
        set_to = np.concatenate(([start], obj[is_object].astype(np.int64)))
        which = np.searchsorted(np.flatnonzero(is_object), np.flatnonzero(is_obs))
        last = int(set_to[-1])
        st.object = None if last < 0 else names[last]
        return names, set_to[which]

    # -- reports --------------------------------------------------------------------------
    def verify_stats(self) -> dict[str, Any]:
        decisions = sum(s.decisions for s in self.agents.values())
        matches = sum(s.matches for s in self.agents.values())
        first = next((s.mismatch for s in self.agents.values() if s.mismatch), None)
        return {
            "decisions": decisions,
            "matches": matches,
            "share": (matches / decisions) if decisions else 1.0,
            "first_mismatch": first,
        }

    def summary(self) -> dict[str, Any]:
        return {
            "events": self.events,
            "version_tag": self.version_tag,
            "agents": [st.summary() for st in self.agents.values()],
        }

    # -- state (a snapshot's content; the store encodes it) ---------------------------------
    def state_dict(self) -> tuple[dict[str, Any], dict[str, npt.NDArray[Any]]]:
        """The whole fold state: JSON-ready values and named numpy arrays, from which
        :meth:`from_state_dict` rebuilds it exactly (:mod:`sensorimotor.store.snapshots` stores
        the two as a snapshot)."""
        arrays: dict[str, npt.NDArray[Any]] = {}
        agents: list[dict[str, Any]] = []
        for k, st in enumerate(self.agents.values()):
            state = st.model.state_dict()
            tables = state.pop("tables")
            names = []
            for j, (label, entry) in enumerate(tables.items()):
                names.append(label)
                for level in ("smc",):
                    keys, vals = entry[level]
                    arrays[f"a{k}_t{j}_{level}_keys"] = keys
                    arrays[f"a{k}_t{j}_{level}_vals"] = vals
            for h, (ids, words) in state.pop("contexts").items():  # hashed context ids
                arrays[f"a{k}_ctx{h}_ids"] = ids
                arrays[f"a{k}_ctx{h}_words"] = words
            ep = state.pop("episode")
            for name in ("sensors", "actions", "rewarded", "penalized"):
                arrays[f"a{k}_ep_{name}"] = np.asarray(ep[name], dtype=np.int64)
            labels = sorted({x for x in ep["objects"] if x is not None})
            code = {x: i for i, x in enumerate(labels)}
            arrays[f"a{k}_ep_objects"] = np.array(
                [-1 if x is None else code[x] for x in ep["objects"]], dtype=np.int64
            )
            agents.append(
                {
                    "run": event_to_dict(st.run),
                    "model": state,
                    "tables": names,
                    "episode_labels": labels,
                    "strategy": st.strategy.name,
                    "strategy_state": _strategy_state(st.strategy),
                    "phase": st.phase,
                    "object": st.object,
                    "t": st.t,
                    "episode": st.episode,
                    "mask": None if st.mask is None else list(st.mask),
                    "opening": None if st.opening is None else event_to_dict(st.opening),
                    "last_obs": None if st.last_obs is None else event_to_dict(st.last_obs),
                    "feedback": sorted(st.feedback),
                    "marks": sorted((list(m) for m in st.marks), key=repr),
                    "last_action": st.last_action,
                    "pending": {str(k_): v for k_, v in st.pending.items()},
                    "rewards": st.rewards,
                    "penalties": st.penalties,
                    "dropped": st.dropped,
                    "ended": st.ended,
                }
            )
        meta = {
            "version_tag": self.version_tag,
            "histories": self.histories,
            "belief": None
            if self.belief is None
            else [
                self.belief.method,
                self.belief.window,
                self.belief.decay,
                self.belief.epsilon,
                self.belief.mixture,
                self.belief.prior,
                self.belief.hazard,
            ],
            "events": self.events,
            "agents": agents,
        }
        return meta, arrays

    def copy(self) -> Fold:
        """A fold in the same state, sharing nothing with this one."""
        meta, arrays = self.state_dict()
        return Fold.from_state_dict(json.loads(json.dumps(meta)), arrays, self.verify)

    @classmethod
    def from_state_dict(
        cls, meta: Mapping[str, Any], data: Mapping[str, npt.NDArray[Any]], verify: bool = False
    ) -> Fold:
        """The fold whose :meth:`state_dict` was ``(meta, data)``; ValueError where the state is
        of another fold version."""
        belief = None if meta["belief"] is None else BeliefConfig(*meta["belief"])
        fold = cls(meta["histories"], belief, verify)
        if fold.version_tag != meta["version_tag"]:
            raise ValueError(
                f"snapshot version {meta['version_tag']!r} is not {fold.version_tag!r}"
            )
        fold.events = int(meta["events"])
        for k, a in enumerate(meta["agents"]):
            run = event_from_dict(a["run"])
            assert isinstance(run, RunEvent)
            state = dict(a["model"])
            state["tables"] = {
                label: {
                    level: (data[f"a{k}_t{j}_{level}_keys"], data[f"a{k}_t{j}_{level}_vals"])
                    for level in ("smc",)
                }
                for j, label in enumerate(a["tables"])
            }
            state["contexts"] = {
                str(h): (data[f"a{k}_ctx{h}_ids"], data[f"a{k}_ctx{h}_words"])
                for h in state["histories"]
                if f"a{k}_ctx{h}_ids" in data
            }
            labels = a["episode_labels"]
            state["episode"] = {
                name: data[f"a{k}_ep_{name}"].tolist()
                for name in ("sensors", "actions", "rewarded", "penalized")
            }
            state["episode"]["objects"] = [
                None if c < 0 else labels[c] for c in data[f"a{k}_ep_objects"].tolist()
            ]
            chosen = strategy(a["strategy"])
            learnt = a.get("strategy_state")
            if learnt is not None:  # a learning strategy's table (sct_model/baselines.py)
                chosen.load_state(learnt)  # type: ignore[attr-defined]
            model = SMCModel.from_state_dict(state, chosen)
            last = a["last_action"]
            opening, last_obs = a.get("opening"), a.get("last_obs")
            fold.agents[(run.run, run.agent)] = AgentState(
                run,
                model=model,
                strategy=chosen,
                episode=int(a.get("episode", model.episodes)),
                mask=None if a.get("mask") is None else tuple(a["mask"]),
                opening=None if opening is None else _obs_event(opening),
                last_obs=None if last_obs is None else _obs_event(last_obs),
                feedback={(int(x), int(y)) for x, y in a.get("feedback", [])},
                marks={tuple(m) for m in a.get("marks", [])},
                phase=a["phase"],
                object=a["object"],
                t=int(a["t"]),
                last_action=None if last is None else (int(last[0]), int(last[1])),
                pending={int(k_): list(v) for k_, v in a["pending"].items()},
                rewards=int(a["rewards"]),
                penalties=int(a["penalties"]),
                dropped=int(a["dropped"]),
                ended=bool(a["ended"]),
            )
        return fold


def _strategy_state(chosen: Strategy) -> dict[str, Any] | None:
    """What a learning strategy has learnt (JSON values), None for one that learns nothing
    of its own (it decides from the model's counts alone)."""
    state = getattr(chosen, "state", None)
    return None if state is None else dict(state())


def _obs_event(data: dict[str, Any]) -> ObsEvent:
    event = event_from_dict(data)
    assert isinstance(event, ObsEvent)
    return event

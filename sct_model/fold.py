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

import io
import itertools
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from sct_model.belief import BeliefConfig
from sct_model.events import (
    ActionEvent,
    EndEvent,
    Event,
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

MODEL_VERSION = 1
"""Bumped whenever a change makes old snapshots describe a different model."""

KIND_OBS, KIND_ACTION, KIND_REWARD, KIND_OBJECT = 0, 1, 2, 3

IntArray = npt.NDArray[np.int64]


class FoldError(ValueError):
    """An event that does not fit the agent's state (out of order, unknown agent, ...)."""


@dataclass(frozen=True, slots=True)
class StepColumns:
    """A stretch of obs/action/reward/object events of one agent in seq order, as columns."""

    kind: npt.NDArray[np.int8]
    t: IntArray
    value: IntArray
    """s for obs, a for action, +1/-1 for reward (unused for object)."""
    obj: npt.NDArray[np.int32]
    """Index into ``labels`` for an obs with an object label or an object event, else -1."""
    labels: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.kind)

    @classmethod
    def from_events(cls, events: Iterable[Event]) -> StepColumns:
        kinds: list[int] = []
        ts: list[int] = []
        values: list[int] = []
        objs: list[int] = []
        labels: dict[str, int] = {}
        for e in events:
            if isinstance(e, ObsEvent):
                kinds.append(KIND_OBS)
                values.append(e.s)
                objs.append(-1 if e.object is None else labels.setdefault(e.object, len(labels)))
            elif isinstance(e, ActionEvent):
                kinds.append(KIND_ACTION)
                values.append(e.a)
                objs.append(-1)
            elif isinstance(e, RewardEvent):
                kinds.append(KIND_REWARD)
                values.append(e.value)
                objs.append(-1)
            elif isinstance(e, ObjectEvent):
                kinds.append(KIND_OBJECT)
                values.append(0)
                objs.append(-1 if e.label is None else labels.setdefault(e.label, len(labels)))
            else:
                raise FoldError(
                    f"{e.kind} event in step columns; only obs, action, reward and object"
                )
            ts.append(e.t)
        return cls(
            np.array(kinds, dtype=np.int8),
            np.array(ts, dtype=np.int64),
            np.array(values, dtype=np.int64),
            np.array(objs, dtype=np.int32),
            tuple(labels),
        )


@dataclass
class AgentState:
    """What the fold knows of one agent: its run, model and where its episode stands."""

    run: RunEvent
    model: SMCModel
    strategy: Strategy
    phase: str | None = None
    object: str | None = None
    t: int = -1
    """t of the latest observation of the current episode (-1 before the first)."""
    last_action: tuple[int, int] | None = None
    """(t, a) of the latest action of the current episode."""
    pending: dict[int, list[int]] = field(default_factory=dict)
    rewards: int = 0
    penalties: int = 0
    dropped: int = 0
    ended: bool = False
    decisions: int = 0
    matches: int = 0
    rng: DecisionRNG | None = field(default=None, repr=False, compare=False)

    def decide(self, allowed: Sequence[bool] | None = None) -> Decision:
        """The decision for a(t) from the current state, with this step's own generator."""
        if self.rng is None:
            self.rng = DecisionRNG(self.run.seed)
        return self.model.select(self.rng.at(self.model.episodes, self.t), self.strategy, allowed)

    def summary(self) -> dict[str, Any]:
        m = self.model
        return {
            "run": self.run.run,
            "agent": self.run.agent,
            "world": self.run.world,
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

    # -- one event ------------------------------------------------------------------------
    def apply(self, event: Event) -> None:
        """Apply one event to the state of its agent."""
        if isinstance(event, RunEvent):
            self._start(event)
        else:
            st = self.state(event.run, event.agent)
            if isinstance(event, ObsEvent):
                self._obs(st, event)
            elif isinstance(event, ActionEvent):
                self._action(st, event)
            elif isinstance(event, RewardEvent):
                self._reward(st, event.t, event.value)
            elif isinstance(event, ObjectEvent):
                st.object = event.label
            elif isinstance(event, PhaseEvent):
                if event.strategy is not None:
                    st.strategy = strategy(event.strategy)
                if event.phase is not None:
                    st.phase = event.phase
            elif isinstance(event, EndEvent):
                st.ended = True
            else:  # pragma: no cover - every kind is handled above
                raise FoldError(f"unknown event kind {event.kind!r}")
        self.events += 1

    def _start(self, event: RunEvent) -> None:
        key = (event.run, event.agent)
        if key in self.agents:
            raise FoldError(f"run {event.run!r} of agent {event.agent!r} has already started")
        histories = self.histories if self.histories is not None else event.histories
        name = event.config.get("strategy", "schema")
        try:
            chosen = strategy(str(name))
        except ValueError as exc:
            raise FoldError(f"run {event.run!r} of agent {event.agent!r}: {exc}") from None
        try:
            model = SMCModel(
                event.n_actions, event.n_sensors, histories, strategy=chosen, belief=self.belief
            )
        except ValueError as exc:
            raise FoldError(f"run {event.run!r} of agent {event.agent!r}: {exc}") from None
        phase = event.config.get("phase")
        self.agents[key] = AgentState(
            event, model, chosen, phase=None if phase is None else str(phase)
        )

    def _obs(self, st: AgentState, e: ObsEvent) -> None:
        if e.s >= st.model.n_sensors:
            raise FoldError(f"obs s={e.s} out of range; allowed: 0..{st.model.n_sensors - 1}")
        if e.t == 0:
            st.dropped += sum(len(v) for v in st.pending.values())
            st.pending = {}
            st.model.reset(e.s)
            st.t = 0
            st.last_action = None
            return
        if st.t != e.t - 1 or st.last_action is None or st.last_action[0] != e.t - 1:
            raise FoldError(
                f"obs t={e.t} of agent {e.agent!r} does not follow: the episode is at t={st.t}"
                + ("" if st.last_action else " with no action yet")
            )
        values = st.pending.pop(e.t - 1, [])
        label = e.object if e.object is not None else st.object
        first = values[0] if values else 0
        st.model.step(st.last_action[1], e.s, first, label)
        self._count(st, first)
        for v in values[1:]:
            self._feedback(st, e.t - 1, v)
        st.t = e.t

    def _action(self, st: AgentState, e: ActionEvent) -> None:
        if e.a >= st.model.n_actions:
            raise FoldError(f"action a={e.a} out of range; allowed: 0..{st.model.n_actions - 1}")
        if st.t != e.t or (st.last_action is not None and st.last_action[0] == e.t):
            raise FoldError(
                f"action t={e.t} of agent {e.agent!r} does not follow: the episode is at "
                f"t={st.t}" + (" and a(t) is already decided" if st.t == e.t else "")
            )
        if self.verify:
            st.decisions += 1
            if st.decide().action == e.a:
                st.matches += 1
        st.last_action = (e.t, e.a)

    def _reward(self, st: AgentState, t: int, value: int) -> None:
        if t < st.t:  # step t is folded: s(t+1) has been observed
            self._feedback(st, t, value)
            return
        waiting = st.pending.setdefault(t, [])
        if value in waiting:
            st.dropped += 1
        else:
            waiting.append(value)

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
        obs_pos = pos[kind == KIND_OBS]
        ep_starts = obs_pos[t[obs_pos] == 0]
        bounds = [0, *ep_starts.tolist(), n]
        stretches = [
            self._segment(st, cols, lo, hi) for lo, hi in itertools.pairwise(bounds) if hi > lo
        ]
        st.model.fold_episodes([s for s in stretches if s is not None])
        self.events += n

    def _columns_regular(self, st: AgentState, cols: StepColumns) -> bool:
        """True if obs and actions alternate as a well-formed log has them."""
        kind, t, value = cols.kind, cols.t, cols.value
        if ((kind < KIND_OBS) | (kind > KIND_OBJECT)).any():
            raise FoldError("step columns hold a kind other than obs, action, reward, object")
        steps = (kind == KIND_OBS) | (kind == KIND_ACTION)
        sk, stt = kind[steps], t[steps]
        if len(sk) == 0:
            return True
        m = st.model
        if (value[kind == KIND_OBS] >= m.n_sensors).any() or (value[kind == KIND_OBS] < 0).any():
            return False
        acts = value[kind == KIND_ACTION]
        if (acts >= m.n_actions).any() or (acts < 0).any():
            return False
        # expected: ... obs(t) action(t) obs(t+1) ... with obs(0) allowed anywhere after an obs
        # or an action (a new episode).  Build the expected successor of each step event.
        prev_kind = np.concatenate(([-1], sk[:-1]))
        prev_t = np.concatenate(([-1], stt[:-1]))
        if st.last_action is not None and st.last_action[0] == st.t:
            prev_kind[0], prev_t[0] = KIND_ACTION, st.t
        elif st.t >= 0:
            prev_kind[0], prev_t[0] = KIND_OBS, st.t
        is_obs = sk == KIND_OBS
        ok_obs = is_obs & ((stt == 0) | ((prev_kind == KIND_ACTION) & (stt == prev_t + 1)))
        ok_act = ~is_obs & (prev_kind == KIND_OBS) & (stt == prev_t)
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
            if k == KIND_OBS:
                label = None if o < 0 else cols.labels[o]
                self.apply(ObsEvent(run=run, agent=agent, t=tt, s=v, object=label))
            elif k == KIND_ACTION:
                self.apply(ActionEvent(run=run, agent=agent, t=tt, a=v))
            elif k == KIND_REWARD:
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
        is_obs, is_act, is_rew = kind == KIND_OBS, kind == KIND_ACTION, kind == KIND_REWARD
        obs_t, obs_s, obs_o = t[is_obs], value[is_obs], obj[is_obs]
        act_a = value[is_act]
        # the current object at each observation: the last object event before it
        current = self._current_objects(st, cols, obj, kind == KIND_OBJECT, is_obs)
        s0: int | None = None
        if bool(len(obs_t)) and obs_t[0] == 0 and is_obs[0]:
            st.dropped += sum(len(v) for v in st.pending.values())
            st.pending = {}
            s0 = int(obs_s[0])
            st.t = 0
            st.last_action = None
            obs_t, obs_s, obs_o = obs_t[1:], obs_s[1:], obs_o[1:]
            current = (current[0], current[1][1:])
        # steps completed here: t0 .. t0 + len(obs_t) - 1, with actions from before or here
        t0 = st.t
        n_steps = len(obs_t)
        if st.last_action is not None and st.last_action[0] == st.t:
            actions = np.concatenate(([st.last_action[1]], act_a))
        else:
            actions = act_a
        step_actions = actions[:n_steps]
        # rewards: count per step (a step takes one reward and one penalty, the rest is
        # dropped); those for steps before this stretch are late feedback, those for steps
        # beyond it wait
        rt, rv = t[is_rew], value[is_rew]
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
            self._reward(st, k, v)  # its step is not completed here: it waits
        if n_steps:
            st.rewards += int(flags[0].sum())
            st.penalties += int(flags[1].sum())
            st.t = t0 + n_steps
        if len(actions) > n_steps:
            st.last_action = (st.t, int(actions[-1]))
        elif n_steps:
            st.last_action = (st.t - 1, int(step_actions[-1]))
        if s0 is None and n_steps == 0:
            return None
        names, current_codes = current
        codes = np.where(obs_o >= 0, obs_o, current_codes).astype(np.int64)
        return Steps(s0, step_actions, obs_s, flags[0], flags[1], LabelCodes(codes, names))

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
        return {
            "decisions": decisions,
            "matches": matches,
            "share": (matches / decisions) if decisions else 1.0,
        }

    def summary(self) -> dict[str, Any]:
        return {
            "events": self.events,
            "version_tag": self.version_tag,
            "agents": [st.summary() for st in self.agents.values()],
        }

    # -- snapshots ------------------------------------------------------------------------
    def snapshot(self) -> bytes:
        """The whole fold state as bytes (numpy .npz, no pickle)."""
        arrays: dict[str, np.ndarray[Any, Any]] = {}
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
                    "phase": st.phase,
                    "object": st.object,
                    "t": st.t,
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
            else [self.belief.method, self.belief.window, self.belief.decay, self.belief.epsilon],
            "events": self.events,
            "agents": agents,
        }
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        buf = io.BytesIO()
        np.savez(buf, **arrays)  # type: ignore[arg-type]
        return buf.getvalue()

    @classmethod
    def restore(cls, blob: bytes, verify: bool = False) -> Fold:
        """A fold from :meth:`snapshot` bytes; ValueError if they are not a snapshot."""
        try:
            data = np.load(io.BytesIO(blob), allow_pickle=False)
            meta = json.loads(bytes(data["meta"]).decode())
        except Exception as exc:
            raise ValueError(f"not an sct snapshot: {exc}") from None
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
            labels = a["episode_labels"]
            state["episode"] = {
                name: data[f"a{k}_ep_{name}"].tolist()
                for name in ("sensors", "actions", "rewarded", "penalized")
            }
            state["episode"]["objects"] = [
                None if c < 0 else labels[c] for c in data[f"a{k}_ep_objects"].tolist()
            ]
            chosen = strategy(a["strategy"])
            model = SMCModel.from_state_dict(state, chosen)
            last = a["last_action"]
            fold.agents[(run.run, run.agent)] = AgentState(
                run,
                model,
                chosen,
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

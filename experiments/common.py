"""What every experiment shares: the logged agent, seeds, progress and summary statistics.

**The logged agent.** :class:`LoggedAgent` is an agent whose model *is* the fold of its own
events: every observation, action, reward, object and phase is built as an event of the
events contract, applied to a :class:`~sct_model.Fold` and handed to the experiment's
:class:`EventLog`, which passes them in batches to a sink (``sct experiment`` gives
:meth:`store.log.SqlLog.append`, tests and the training harness keep them in memory; this
package never imports the store). Decisions come from :meth:`~sct_model.Fold.act`, the one
function every learning agent decides through (the service too): the agent's strategy within
the action mask of the observation (which the world gives and the obs event carries), with one
generator per (run seed, episode, t), so ``sct replay --verify`` recomputes them from the log,
and ``sct replay`` folds the log into the very model the experiment measured. Events go in the
order the service writes them: obs(t), action(t), reward(t), obs(t+1), ...

**Seeds.** A run of seed ``seed`` resets its world with ``seed`` and decides with
``DecisionRNG(seed)``; anything else an experiment draws (a heading, the order of
presentations) comes from :func:`stream_rng` ``(seed, stream)``, a generator of its own.

**Statistics.** :func:`spread` gives mean, sample standard deviation, a 95 % t interval of the
mean, min, max and n of a list of per-seed values; :func:`paired_differences` the same of one
method less others, seed by seed; :func:`wilson` a 95 % Wilson score interval of a pooled
proportion.

**Belief copies.** :func:`with_belief` gives a copy of a learnt model with another belief
setting (the mixture belief, another window), which can take a test's steps beside the agent.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any, cast

import numpy as np

from sct_model import STRATEGIES, BeliefConfig, Decision, Fold, SMCModel, Strategy
from sct_model.events import (
    EndEvent,
    Event,
    ObjectEvent,
    ObsEvent,
    PhaseEvent,
    RewardEvent,
    RunEvent,
    compact_mask,
)
from sct_model.fold import AgentState
from sensorimotor.adapters.world import Info

__all__ = [
    "EventLog",
    "EventSink",
    "Experiment",
    "LoggedAgent",
    "Progress",
    "Results",
    "fmt",
    "paired_differences",
    "settings_dict",
    "spread",
    "stream_rng",
    "sub_seed",
    "wilson",
    "with_belief",
]

Results = dict[str, Any]
"""The JSON-ready numbers (and figure data) of one experiment."""

EventSink = Callable[[Sequence[Event]], object]
"""Where batches of events go (``SqlLog.append``, a list's ``extend``, ...)."""

Progress = Callable[[int], None]
"""Called with the number of world steps done since the last call."""

AGENT = "sim"
"""The agent id of every experiment run (a run id names the run: ``<experiment>-s<seed>``)."""


def _no_progress(_steps: int) -> None:
    return None


NO_PROGRESS: Progress = _no_progress


class EventLog:
    """Collects the events of an experiment and passes them to ``sink`` in batches.

    ``seq`` counts every event handed over, so in a log written fresh (as ``sct experiment``
    does) :meth:`seq` is the log's ``seq`` of the latest event: a value for ``sct replay
    --upto``. ``keep=True`` also keeps every event in :attr:`events` (for a refold in process).
    """

    def __init__(self, sink: EventSink | None = None, *, batch: int = 5_000, keep: bool = False):
        self.sink = sink
        self.batch = batch
        self.keep = keep
        self.events: list[Event] = []
        self._pending: list[Event] = []
        self.count = 0

    def add(self, event: Event) -> None:
        self.count += 1
        if self.keep:
            self.events.append(event)
        if self.sink is not None:
            self._pending.append(event)
            if len(self._pending) >= self.batch:
                self.flush()

    def seq(self) -> int:
        """The seq of the latest event in a log written fresh."""
        return self.count

    def flush(self) -> None:
        if self.sink is not None and self._pending:
            self.sink(self._pending)
            self._pending = []


class LoggedAgent:
    """An agent whose model is the fold of the events it writes (module docstring).

    ``config`` goes into the run event (``strategy``, ``phase`` and experiment settings).
    ``strategy``, when given, is the very object that decides, and its name goes into the
    config. A strategy whose name is not in :data:`sct_model.STRATEGIES` (one an experiment
    brings along) is logged under its name, but the fold here starts from the schema and then
    takes the object: a fold elsewhere (``sct replay``) needs the name registered.
    ``labelled``: observations carry the world's object label (``info["object"]`` or the
    ``label`` given to :meth:`observe`) and objects the experimenter puts down are logged as
    object events; False for a test in which the truth must not reach the SMC sets.
    """

    def __init__(
        self,
        log: EventLog,
        *,
        run: str,
        world: str,
        n_actions: int,
        n_sensors: int,
        histories: Sequence[int],
        seed: int,
        config: Mapping[str, Any] | None = None,
        strategy: Strategy | None = None,
        belief: BeliefConfig | None = BeliefConfig(),  # noqa: B008 - frozen, immutable
        agent: str = AGENT,
    ) -> None:
        self.log = log
        self.fold = Fold(belief=belief)
        cfg = dict(config or {})
        if strategy is not None:
            cfg["strategy"] = strategy.name
        self.run_id, self.agent_id = run, agent
        self._strategy = strategy
        event = RunEvent(
            run=run,
            agent=agent,
            world=world,
            n_actions=n_actions,
            n_sensors=n_sensors,
            histories=tuple(histories),
            seed=seed,
            config=cfg,
        )
        self._start_fold(self.fold, event)
        self.log.add(event)
        self.state: AgentState = self.fold.state(run, agent)
        self.t = -1
        self.labelled = True

    @classmethod
    def resume(cls, log: EventLog, fold: Fold, run: str, agent: str = AGENT) -> LoggedAgent:
        """An agent that goes on with run ``run`` of ``agent`` in ``fold`` (which it takes
        over: give it a copy, ``other.copy()``), writing its further events
        to ``log``; a run that has ended is reopened in that fold, so a test after a run (the
        demo's recognition test) decides and learns as the run's agent would."""
        self = cls.__new__(cls)
        self.log, self.fold = log, fold
        self.run_id, self.agent_id = run, agent
        self._strategy = None
        self.state = fold.state(run, agent)
        self.state.ended = False
        self.t = max(self.state.t, 0)
        self.labelled = True
        return self

    def _start_fold(self, fold: Fold, event: RunEvent) -> None:
        """Apply the run event to ``fold``, with this agent's strategy object."""
        strategy = self._strategy
        if strategy is not None and ":" in strategy.name:
            # named with its settings (sct_model.baselines): the fold builds its own from the
            # name, as a replay does (a learning strategy's table is the fold's, not shared)
            fold.apply(event)
            return
        if strategy is not None and strategy.name not in STRATEGIES:
            fold.apply(replace(event, config={**event.config, "strategy": "schema"}))
        else:
            fold.apply(event)
        if strategy is not None:  # the very object given, with whatever settings it has
            st = fold.state(event.run, event.agent)
            st.strategy = strategy
            st.model.strategy = strategy

    @property
    def model(self) -> SMCModel:
        return self.state.model

    def _emit(self, event: Event) -> None:
        if self.fold.apply(event):  # what the fold takes, and only that, is logged
            self.log.add(event)

    def _label(self, info: Info, label: str | bool | None) -> str | None:
        if not self.labelled:
            return None
        if label is not False:
            return cast(str | None, label)
        obj = info.get("object")
        return None if obj is None else str(obj)

    def start(self, s: int, info: Info, *, label: str | bool | None = False) -> None:
        """A new episode: obs(0) (with the world's ``info["action_mask"]``). ``label`` (if
        not False) replaces ``info["object"]``."""
        self.t = 0
        self._emit(
            ObsEvent(
                run=self.run_id,
                agent=self.agent_id,
                t=0,
                s=s,
                object=self._label(info, label),
                mask=_mask(info),
            )
        )

    def decide(self) -> Decision:
        """a(t) as the fold decides it (:meth:`~sct_model.Fold.act`: within the mask of
        obs(t), the generator of (seed, episode, t)), logged."""
        action = self.fold.act(self.run_id, self.agent_id)
        self.log.add(action)
        return Decision(action.a, action.mode)

    def observe(
        self,
        decision: Decision,
        s: int,
        feedback: int,
        info: Info,
        *,
        label: str | bool | None = False,
    ) -> None:
        """Step t gave s(t+1) = ``s`` and ``feedback``: reward(t), obs(t+1), object(t+1)."""
        if feedback:
            self._emit(RewardEvent(run=self.run_id, agent=self.agent_id, t=self.t, value=feedback))
        self.t += 1
        self._emit(
            ObsEvent(
                run=self.run_id,
                agent=self.agent_id,
                t=self.t,
                s=s,
                object=self._label(info, label),
                mask=_mask(info),
            )
        )
        placed = info.get("placed")
        if self.labelled and placed is not None:
            self._emit(ObjectEvent(run=self.run_id, agent=self.agent_id, t=self.t, label=placed))

    def set_object(self, label: str | None) -> None:
        """Log an object event at the current t (None: the current object is unknown)."""
        self._emit(ObjectEvent(run=self.run_id, agent=self.agent_id, t=max(self.t, 0), label=label))

    def phase(self, phase: str | None = None, strategy: str | None = None) -> int:
        """Log a phase and/or strategy change at the current t; the log's seq before it."""
        before = self.log.seq()
        self._emit(
            PhaseEvent(
                run=self.run_id,
                agent=self.agent_id,
                t=max(self.t, 0),
                phase=phase,
                strategy=strategy,
            )
        )
        return before

    def end(self) -> None:
        self._emit(EndEvent(run=self.run_id, agent=self.agent_id))
        self.log.flush()

    def verify_share(self) -> float:
        """Refold this run's kept events with decision checking; the share recomputed alike."""
        fold = Fold(belief=None, verify=True)
        for event in self.log.events:
            if event.run != self.run_id:
                continue
            if isinstance(event, RunEvent):
                self._start_fold(fold, event)
            else:
                fold.apply(event)
        return float(fold.verify_stats()["share"])


def _mask(info: Info) -> tuple[bool, ...] | None:
    """The world's action mask as the obs event carries it (None where it allows all)."""
    return compact_mask(info.get("action_mask"))


def sub_seed(seed: int, stream: int) -> int:
    """A seed of its own for stream ``stream`` of a run with ``seed`` (a 32-bit integer)."""
    return int(np.random.SeedSequence([seed, stream]).generate_state(1)[0])


def stream_rng(seed: int, stream: int) -> np.random.Generator:
    """The generator of stream ``stream`` of a run with ``seed``."""
    return np.random.default_rng([seed, stream])


_T975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip
"""The 97.5 % quantile of Student's t for 1..30 degrees of freedom."""


def t975(df: int) -> float:
    """The 97.5 % quantile of Student's t with ``df`` degrees of freedom (normal above 30)."""
    if df < 1:
        raise ValueError(f"degrees of freedom {df}; allowed: >= 1")
    return _T975[df - 1] if df <= len(_T975) else 1.96 + 2.4 / df


def spread(values: Sequence[float | None]) -> dict[str, Any]:
    """Mean, sample sd, 95 % t interval of the mean, min, max, n (values that are None are
    left out and counted as ``missing``)."""
    known = [float(v) for v in values if v is not None and not math.isnan(float(v))]
    out: dict[str, Any] = {"n": len(known), "missing": len(values) - len(known)}
    if not known:
        return {**out, "mean": None, "sd": None, "ci95": None, "min": None, "max": None}
    mean = float(np.mean(known))
    sd = float(np.std(known, ddof=1)) if len(known) > 1 else 0.0
    half = t975(len(known) - 1) * sd / math.sqrt(len(known)) if len(known) > 1 else None
    ci = None if half is None else [mean - half, mean + half]
    return {**out, "mean": mean, "sd": sd, "ci95": ci, "min": min(known), "max": max(known)}


def paired_differences(
    values: Mapping[str, Sequence[float]],
    mine: str,
    others: Sequence[str],
    *,
    lower_is_better: bool = False,
) -> tuple[dict[str, dict[str, Any]], str]:
    """``mine`` less each of ``others``, seed by seed: per other the :func:`spread` of the
    differences (its 95 % t interval), and under ``"best"`` the same less the other with the
    best mean (the highest; the lowest with ``lower_is_better``), chosen after the fact, which
    favours it; with the name of that other. ``values[m]``: method m's value per seed, every
    list in the same order of seeds."""
    if not others:
        raise ValueError("paired_differences needs at least one other method")
    sign = -1.0 if lower_is_better else 1.0
    best = max(others, key=lambda o: sign * float(np.mean(values[o])))
    out = {
        name: spread([a - b for a, b in zip(values[mine], values[o], strict=True)])
        for name, o in (*((o, o) for o in others), ("best", best))
    }
    return out, best


def with_belief(model: SMCModel, config: BeliefConfig) -> SMCModel:
    """A copy of ``model`` (its counts and objects) whose belief is kept by ``config``, the
    belief itself started afresh (reset it with the test episode's first reading)."""
    state = model.state_dict()
    state["belief_config"] = {f.name: getattr(config, f.name) for f in fields(config)}
    state["belief"] = None
    return SMCModel.from_state_dict(state)


def wilson(successes: int, n: int, z: float = 1.96) -> list[float] | None:
    """The Wilson score interval of ``successes`` of ``n`` (None for n = 0)."""
    if n == 0:
        return None
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return [max(0.0, centre - half), min(1.0, centre + half)]


def settings_dict(settings: object) -> dict[str, Any]:
    """A settings dataclass as a JSON-ready dict (tuples as lists)."""
    out: dict[str, Any] = {}
    for f in fields(cast(Any, settings)):
        value = getattr(settings, f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def fmt(
    values: Mapping[str, Any] | None, *, scale: float = 1.0, unit: str = "", digits: int = 1
) -> str:
    """A :func:`spread` as ``mean ± sd unit [ci] (n)``, scaled (e.g. 100 for percent)."""
    if not values or values.get("mean") is None:
        missing = values.get("missing", 0) if values else 0
        return f"none ({missing} missing)" if missing else "none"
    mean, sd = values["mean"] * scale, (values["sd"] or 0.0) * scale
    text = f"{mean:.{digits}f} ± {sd:.{digits}f}{unit}"
    ci = values.get("ci95")
    if ci:
        text += f" [{ci[0] * scale:.{digits}f}, {ci[1] * scale:.{digits}f}]"
    text += f" (n={values['n']}"
    text += f", {values['missing']} missing)" if values.get("missing") else ")"
    return text


@dataclass(frozen=True)
class Experiment:
    """An experiment of ``sct experiment``: its settings class (with ``quick()`` and
    ``total_steps()``), how to run it, and the headline numbers of its results."""

    name: str
    settings: type[Any]
    run: Callable[[Any, EventLog, Progress], Results]
    headline: Callable[[Results], list[tuple[str, str]]]
    summary: str

"""What every experiment shares: the event log, seeds, progress and summary statistics.

**The agent.** Every experiment runs its worlds with :func:`sensorimotor.services.driver.drive` and
an :class:`~sensorimotor.services.inprocess.InProcessBrain` (:func:`make_agent`), whose model is the
fold of its own events, handed to the experiment's :class:`EventLog`, which passes them in batches
to a sink (``sct experiment`` gives :meth:`sensorimotor.store.log.SqlLog.append`, tests and the
training harness keep them in memory; this package never imports the store). ``sct replay`` folds
the log into the very model the experiment measured, and ``--verify`` recomputes its decisions.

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
from dataclasses import dataclass, fields
from typing import Any, cast

import numpy as np

from sct_model import BeliefConfig, SMCModel, Strategy
from sct_model.events import Event
from sensorimotor.services.driver import DrivenWorld, Hook, drive, run_event
from sensorimotor.services.inprocess import InProcessBrain

__all__ = [
    "EventLog",
    "EventSink",
    "Experiment",
    "Frequencies",
    "KeptEvents",
    "Progress",
    "Results",
    "TestPhase",
    "fmt",
    "make_agent",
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


class KeptEvents:
    """One run's events, kept in ``log.events`` while it runs when ``verify`` is set (to
    refold them and check its decisions) and dropped after, so a log holds one run at most.

    Made before the run's agent: ``first`` is where the run's events start.
    """

    def __init__(self, log: EventLog, verify: bool) -> None:
        self.log = log
        self.verify = verify
        self.first = len(log.events)
        log.keep = verify

    def verify_share(self, agent: InProcessBrain) -> float | None:
        """The share of ``agent``'s decisions that a refold recomputes alike (None: not
        verified); the run's events are dropped."""
        share = agent.verify_share(self.log.events) if self.verify else None
        del self.log.events[self.first :]
        return share


def make_agent(
    log: EventLog,
    world: DrivenWorld,
    *,
    run: str,
    seed: int,
    histories: Sequence[int],
    config: Mapping[str, Any] | None = None,
    strategy: Strategy | None = None,
    belief: BeliefConfig | None = BeliefConfig(),  # noqa: B008 - frozen, immutable
) -> InProcessBrain:
    """The agent of run ``run`` in ``world``, writing its events to ``log``, which it flushes
    when the run ends (``config`` goes into the run event; ``strategy``, when given, is the
    object that decides)."""
    event = run_event(
        world, run=run, agent=AGENT, seed=seed, histories=histories, config=dict(config or {})
    )
    return InProcessBrain(log.add, event, strategy=strategy, belief=belief, flush=log.flush)


def sub_seed(seed: int, stream: int) -> int:
    """A seed of its own for stream ``stream`` of a run with ``seed`` (a 32-bit integer)."""
    return int(np.random.SeedSequence([seed, stream]).generate_state(1)[0])


def stream_rng(seed: int, stream: int) -> np.random.Generator:
    """The generator of stream ``stream`` of a run with ``seed``."""
    return np.random.default_rng([seed, stream])


class TestPhase:
    """The test phase of a recognition run, begun: the agent is told no object any more,
    ``rng`` is the generator of the test's own stream ``stream`` (which object is put down
    when) and ``label`` the object put down first, drawn from ``objects``."""

    def __init__(
        self, agent: InProcessBrain, seed: int, stream: int, objects: Sequence[str]
    ) -> None:
        self.agent = agent
        self.seed = seed
        self.stream = stream
        self.rng = stream_rng(seed, stream)
        agent.set_object(None)
        agent.phase("test")
        self.label = str(objects[int(self.rng.integers(len(objects)))])

    def drive(self, world: DrivenWorld, steps: int, hook: Hook) -> None:
        """The test's episode: ``steps`` steps with ``label`` put down first and the truth
        kept out of the SMC sets (``hook`` swaps the objects and scores the belief)."""
        drive(
            world,
            self.agent,
            steps,
            [hook],
            seed=sub_seed(self.seed, self.stream),
            options={"object": self.label},
            label=None,  # the truth stays out of the SMC sets
            raw=False,
        )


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
    ``total_steps()``), how to run it (``run(settings, log, progress, runner)``, the runner
    of :mod:`sensorimotor.experiments.parallel` that runs its runs, None: serially), and the
    headline numbers of its results."""

    name: str
    settings: type[Any]
    run: Callable[..., Results]
    headline: Callable[[Results], list[tuple[str, str]]]
    summary: str


class Frequencies:
    """Per object: counts of (a(t), s(t+1)) over steps with it in front, and the sensor and
    action frequencies they give (the baselines of the recognition studies: no context)."""

    def __init__(self, n_actions: int, n_sensors: int) -> None:
        self.shape = (n_actions, n_sensors)
        self.counts: dict[str, np.ndarray] = {}

    def add(self, label: str, a: int, s: int) -> None:
        table = self.counts.setdefault(label, np.zeros(self.shape, dtype=np.int64))
        table[a, s] += 1

    def p_sensor(self, label: str, s: int) -> float:
        """p_o(s(t+1)), the reading alone (0 for an object never met)."""
        table = self.counts.get(label)
        if table is None:
            return 0.0
        return float(table[:, s].sum() / table.sum())

    def p_action(self, label: str, a: int, s: int) -> float:
        """p_o(s(t+1) | a(t)), the action but no context (0 where never tried)."""
        table = self.counts.get(label)
        if table is None:
            return 0.0
        n = table[a].sum()
        return float(table[a, s] / n) if n else 0.0

"""Event types: everything that happens to an agent, as small frozen records.

The kinds and their fields are the events contract of the design (``run``, ``obs``,
``action``, ``reward``, ``object``, ``phase``, ``end``).  Every event carries ``kind``,
``run`` (a run id), ``agent`` (an agent id) and ``v`` (its schema version).  Construction
validates every field and raises :class:`EventError` (a ``ValueError``) that names the field,
the value and what is allowed.

``event_to_dict`` / ``event_from_dict`` convert to and from plain dicts with exactly the
contract's field names (the JSON Lines interchange format).  ``event_from_dict`` upcasts events
written by an older schema version and refuses events from a newer one.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields
from enum import IntEnum
from typing import Any, ClassVar

SCHEMA_VERSION = 2
"""The schema version this code writes and reads natively.

2: ``obs`` may carry ``mask`` (the actions the world allows now) and ``action`` carries
``episode`` (the episode of the agent it answers); both optional, so a version-1 event is
upcast by setting the version alone."""

KINDS = ("run", "obs", "action", "reward", "object", "phase", "end")


class Kind(IntEnum):
    """The kinds of event, numbered once for the model and the log alike: these are the
    numbers every stored row carries (``sct_events.kind``), so they never change.  The step
    kinds (obs, action, reward) come first, the kinds a replay reads as columns."""

    OBS = 1
    ACTION = 2
    REWARD = 3
    RUN = 4
    OBJECT = 5
    PHASE = 6
    END = 7

    @property
    def label(self) -> str:
        """The kind's name in events (``"obs"``, ``"action"``, ...)."""
        return self.name.lower()

    @classmethod
    def named(cls, label: str) -> Kind:
        """The kind called ``label`` in events; KeyError for another name."""
        return cls[label.upper()]


STEP_KINDS = (Kind.OBS, Kind.ACTION, Kind.REWARD)
"""The kinds of the steps, read as columns by a replay (the lowest numbers)."""

MODES = ("explore", "reward", "penalty")
"""Modes of an action decision (section II-C): untried action, reward-driven, penalty-avoiding."""


class EventError(ValueError):
    """An event that is malformed: a missing field, a wrong type or an out-of-range value."""


def _fail(kind: str, name: str, value: object, allowed: str) -> EventError:
    return EventError(f"{kind} event: field {name!r} is {value!r}; allowed: {allowed}")


MINIMUMS: dict[str, int] = {"t": 0, "s": 0, "a": 0, "episode": 1}
"""The least value of each integer field of the obs, action, reward and object events."""
REWARD_VALUES = (-1, 1)
"""The values of a reward event: +1 reward, -1 penalty."""


def _check_int(kind: str, name: str, value: object, minimum: int = 0) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _fail(kind, name, value, f"an integer >= {minimum}")
    if value < minimum:
        raise _fail(kind, name, value, f"an integer >= {minimum}")


class TextError(EventError):
    """A string field that holds a control character (NUL, a line break, ...) or half of a
    surrogate pair: text that not every store can hold (PostgreSQL refuses NUL)."""


_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f\ud800-\udfff]")
"""What no string field may hold: C0 and C1 control characters (NUL among them), DEL, and
lone surrogates (which no UTF-8 store can encode)."""
_NOT_IN_ID = frozenset("/*?#$ ")
_GOOD_IDS: set[str] = set()
"""Ids already checked: every event of a run repeats its run and agent ids."""
_GOOD_TEXT: set[str] = set()
"""Labels already checked (object labels, modes and phases repeat)."""


def check_text(kind: str, name: str, value: str) -> None:
    """Refuse ``value`` where it holds a character of :data:`_CONTROL`."""
    bad = _CONTROL.search(value)
    if bad is not None:
        raise TextError(
            f"{kind} event: field {name!r} holds the control character "
            f"{bad.group()!a} at position {bad.start()}; allowed: printable text"
        )


def check_id(kind: str, name: str, value: object) -> None:
    """Refuse ``value`` as the run or agent id ``name`` of a ``kind`` event where it is not one."""
    if type(value) is str and value in _GOOD_IDS:
        return
    if not isinstance(value, str) or not value:
        raise _fail(kind, name, value, "a non-empty string")
    check_text(kind, name, value)
    if len(value) > 200 or not _NOT_IN_ID.isdisjoint(value):
        raise _fail(kind, name, value, "at most 200 characters, none of '/*?#$' or whitespace")
    if len(_GOOD_IDS) >= 4096:
        _GOOD_IDS.clear()
    _GOOD_IDS.add(value)


def check_label(kind: str, name: str, value: object, optional: bool = True) -> None:
    """Refuse ``value`` as the text field ``name`` (a label, mode, phase, ...) of a ``kind``
    event where it is not one (None is one where ``optional``)."""
    if value is None and optional:
        return
    if type(value) is str and value in _GOOD_TEXT:
        return
    if not isinstance(value, str) or not value or len(value) > 200:
        allowed = "a non-empty string of at most 200 characters"
        raise _fail(kind, name, value, allowed + (" or null" if optional else ""))
    check_text(kind, name, value)
    if len(_GOOD_TEXT) >= 4096:
        _GOOD_TEXT.clear()
    _GOOD_TEXT.add(value)


@dataclass(frozen=True, slots=True, kw_only=True)
class Event:
    """Fields common to every event."""

    kind: ClassVar[str] = ""
    run: str
    agent: str
    v: int = SCHEMA_VERSION

    def __post_init__(self) -> None:
        check_id(self.kind, "run", self.run)
        check_id(self.kind, "agent", self.agent)
        if isinstance(self.v, bool) or not isinstance(self.v, int) or self.v < 1:
            raise _fail(self.kind, "v", self.v, "a schema version >= 1")
        if self.v > SCHEMA_VERSION:
            raise EventError(
                f"{self.kind} event has schema version {self.v}, newer than this sct "
                f"understands ({SCHEMA_VERSION}); upgrade sct to read it"
            )
        self._validate()

    def _validate(self) -> None:  # pragma: no cover - overridden where there are fields
        pass


@dataclass(frozen=True, slots=True, kw_only=True)
class RunEvent(Event):
    """A run of one agent starts: the world, the model's sizes, history lengths and seed."""

    kind: ClassVar[str] = "run"
    world: str
    n_actions: int
    n_sensors: int
    histories: tuple[int, ...]
    seed: int
    config: Mapping[str, Any] = field(default_factory=dict)

    def _validate(self) -> None:
        check_label(self.kind, "world", self.world, optional=False)
        _check_int(self.kind, "n_actions", self.n_actions, 1)
        _check_int(self.kind, "n_sensors", self.n_sensors, 1)
        hs = self.histories
        if not isinstance(hs, tuple | list) or not hs:
            raise _fail(self.kind, "histories", hs, "a non-empty list of integers >= 1")
        for h in hs:
            if isinstance(h, bool) or not isinstance(h, int) or h < 1:
                raise _fail(self.kind, "histories", hs, "a non-empty list of integers >= 1")
        if len(set(hs)) != len(hs):
            raise _fail(self.kind, "histories", hs, "distinct history lengths")
        if isinstance(hs, list):
            object.__setattr__(self, "histories", tuple(hs))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise _fail(self.kind, "seed", self.seed, "an integer >= 0")
        if not isinstance(self.config, Mapping):
            raise _fail(self.kind, "config", self.config, "an object (mapping)")


@dataclass(frozen=True, slots=True, kw_only=True)
class ObsEvent(Event):
    """Observation s(t); ``t`` = 0 starts an episode. ``object`` is the ground-truth label."""

    kind: ClassVar[str] = "obs"
    t: int
    s: int
    object: str | None = None
    raw: tuple[float | None, ...] | None = None
    """The raw measurement(s) behind ``s``; an element None means "no echo" (infinity)."""
    mask: tuple[bool, ...] | None = None
    """Which actions the world allows now (one boolean per action); None: all of them."""

    def _validate(self) -> None:
        _check_int(self.kind, "t", self.t, MINIMUMS["t"])
        _check_int(self.kind, "s", self.s, MINIMUMS["s"])
        check_label(self.kind, "object", self.object)
        if self.mask is not None:
            allowed = "a list of booleans (one per action) with at least one true, or null"
            m = self.mask
            if not isinstance(m, tuple | list) or not any(m):
                raise _fail(self.kind, "mask", m, allowed)
            if not all(type(x) is bool for x in m):
                raise _fail(self.kind, "mask", m, allowed)
            if isinstance(m, list):
                object.__setattr__(self, "mask", tuple(m))
        if self.raw is not None:
            allowed = "a list of finite numbers or nulls (null: nothing seen), or null"
            if not isinstance(self.raw, tuple | list):
                raise _fail(self.kind, "raw", self.raw, allowed)
            clean: list[float | None] = []
            for x in self.raw:
                if x is None or (isinstance(x, float) and math.isinf(x)):
                    clean.append(None)
                elif isinstance(x, bool) or not isinstance(x, int | float) or math.isnan(x):
                    raise _fail(self.kind, "raw", self.raw, allowed)
                else:
                    clean.append(float(x))
            object.__setattr__(self, "raw", tuple(clean))


@dataclass(frozen=True, slots=True, kw_only=True)
class ActionEvent(Event):
    """Action a(t), chosen in context c^h(t), with the decision's mode."""

    kind: ClassVar[str] = "action"
    t: int
    a: int
    mode: str = "explore"
    episode: int | None = None
    """The agent's episode (1 for its first) whose obs(t) this action answers; None in
    events of schema version 1, which did not say."""

    def _validate(self) -> None:
        _check_int(self.kind, "t", self.t, MINIMUMS["t"])
        _check_int(self.kind, "a", self.a, MINIMUMS["a"])
        check_label(self.kind, "mode", self.mode, optional=False)
        if self.episode is not None:
            _check_int(self.kind, "episode", self.episode, MINIMUMS["episode"])


@dataclass(frozen=True, slots=True, kw_only=True)
class RewardEvent(Event):
    """Feedback for step t, i.e. for (c(t), a(t), s(t+1)): +1 reward, -1 penalty."""

    kind: ClassVar[str] = "reward"
    t: int
    value: int

    def _validate(self) -> None:
        _check_int(self.kind, "t", self.t, MINIMUMS["t"])
        if isinstance(self.value, bool) or self.value not in REWARD_VALUES:
            raise _fail(self.kind, "value", self.value, "+1 (reward) or -1 (penalty)")


@dataclass(frozen=True, slots=True, kw_only=True)
class ObjectEvent(Event):
    """The experimenter put object ``label`` in front of the agent (None: took it away)."""

    kind: ClassVar[str] = "object"
    t: int
    label: str | None

    def _validate(self) -> None:
        _check_int(self.kind, "t", self.t, MINIMUMS["t"])
        check_label(self.kind, "label", self.label)


@dataclass(frozen=True, slots=True, kw_only=True)
class PhaseEvent(Event):
    """A change of phase (explore, learn, exploit, ...) and/or of action-selection strategy."""

    kind: ClassVar[str] = "phase"
    t: int
    phase: str | None = None
    strategy: str | None = None

    def _validate(self) -> None:
        _check_int(self.kind, "t", self.t)
        check_label(self.kind, "phase", self.phase)
        check_label(self.kind, "strategy", self.strategy)
        if self.phase is None and self.strategy is None:
            raise EventError("phase event: give 'phase', 'strategy' or both; both are null")


@dataclass(frozen=True, slots=True, kw_only=True)
class EndEvent(Event):
    """The run ends."""

    kind: ClassVar[str] = "end"


def compact_mask(mask: Sequence[bool] | None) -> tuple[bool, ...] | None:
    """A world's action mask as an obs event carries it: None where it allows every action."""
    if mask is None or all(mask):
        return None
    return tuple(bool(x) for x in mask)


EVENT_TYPES: dict[str, type[Event]] = {
    cls.kind: cls
    for cls in (RunEvent, ObsEvent, ActionEvent, RewardEvent, ObjectEvent, PhaseEvent, EndEvent)
}

_FIELDS: dict[type[Event], tuple[frozenset[str], frozenset[str]]] = {
    cls: (
        frozenset(f.name for f in fields(cls)),
        frozenset(
            f.name for f in fields(cls) if f.default is MISSING and f.default_factory is MISSING
        ),
    )
    for cls in EVENT_TYPES.values()
}
"""Per event type: all field names, and the required ones."""
_ORDER: dict[type[Event], tuple[str, ...]] = {
    cls: tuple(f.name for f in fields(cls)) for cls in EVENT_TYPES.values()
}
_OPTIONAL_NONE = frozenset({"object", "raw", "phase", "strategy", "mask", "episode"})

Upcaster = Callable[[dict[str, Any]], dict[str, Any]]


def _added_optional_fields(data: dict[str, Any]) -> dict[str, Any]:
    """Version 1 to 2: ``mask`` and ``episode`` were added as optional fields."""
    return data


UPCASTERS: dict[int, Upcaster] = {1: _added_optional_fields}
"""``UPCASTERS[n]`` turns an event dict of schema version n into one of version n + 1."""
ONLY_ADD_OPTIONAL: frozenset[Upcaster] = frozenset({_added_optional_fields})
"""Upcasters that change nothing an event says, only add optional fields (an event they
upcast reads as it was written, e.g. by a replay that reads a log's columns)."""


def upcast(
    data: dict[str, Any],
    upcasters: Mapping[int, Upcaster] | None = None,
    current: int = SCHEMA_VERSION,
) -> dict[str, Any]:
    """Bring an event dict of an older schema version up to ``current`` (this code's)."""
    v = data.get("v", current)
    if v == current and type(v) is int:  # the usual case: nothing to do
        return data
    chain = UPCASTERS if upcasters is None else upcasters
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise EventError(f"event field 'v' is {v!r}; allowed: a schema version >= 1")
    if v > current:
        raise EventError(
            f"event has schema version {v}, newer than this sct understands "
            f"({current}); upgrade sct to read it"
        )
    while v < current:
        if v not in chain:
            raise EventError(f"no upcaster from schema version {v} to {v + 1}")
        data = chain[v](dict(data))
        v += 1
        data["v"] = v
    return data


def event_from_dict(
    data: Mapping[str, Any], upcasters: Mapping[int, Upcaster] | None = None
) -> Event:
    """Build an event from a dict with the contract's field names; ``v`` may be left out."""
    if not isinstance(data, Mapping):
        raise EventError(f"an event must be an object with a 'kind' field, not {data!r}")
    kind = data.get("kind")
    if not isinstance(kind, str) or kind not in EVENT_TYPES:
        raise EventError(f"event field 'kind' is {kind!r}; allowed: {', '.join(KINDS)}")
    body = upcast(dict(data), upcasters)
    cls = EVENT_TYPES[str(kind)]
    names, required = _FIELDS[cls]
    body.pop("kind", None)
    if not names.issuperset(body):
        unknown = sorted(set(body) - names)
        raise EventError(f"{kind} event: unknown field(s) {unknown}; allowed: {sorted(names)}")
    if not required.issubset(body):
        missing = sorted(required - set(body))
        raise EventError(f"{kind} event: missing field(s) {missing}")
    try:
        return cls(**body)
    except TypeError as exc:  # pragma: no cover - guarded by the checks above
        raise EventError(f"{kind} event: {exc}") from None


def event_to_dict(event: Event) -> dict[str, Any]:
    """The event as a plain dict with the contract's field names (JSON-ready)."""
    out: dict[str, Any] = {"kind": event.kind}
    for name in _ORDER[type(event)]:
        value = getattr(event, name)
        if isinstance(value, tuple):
            value = list(value)
        elif isinstance(value, Mapping):
            value = dict(value)
        if name in _OPTIONAL_NONE and value is None:
            continue
        out[name] = value
    return out

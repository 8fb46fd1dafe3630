"""The wire protocol: key expressions under ``sct/<agent>/...`` and one compact codec.

Key expressions (``<agent>`` is the agent id of the events contract):

======================  ==========================  =========================================
key                     who publishes               payload
======================  ==========================  =========================================
sct/<agent>/run         adapter                     ``run`` and ``end`` events
sct/<agent>/obs         adapter                     ``obs`` events
sct/<agent>/reward      adapter, observer, person   ``reward`` events
sct/<agent>/object      adapter, experimenter       ``object`` events
sct/<agent>/action      service                     ``action`` events, after they are logged
sct/<agent>/control     person (operator)           control messages (phase, strategy, pause)
sct/<agent>/state       service (queryable)         the agent's model state, on request
sct/live/<role>/<id>    every process (liveliness)  -
======================  ==========================  =========================================

On an open bus anyone can publish on any of these keys; the locked-down configuration of
docs/security.md lets only the publishers named here do so.

Every payload is MessagePack (msgspec): an event is the dict of the events contract
(``event_to_dict``), a control message ``{"kind": "control", "agent", "command", ...}``, a state
reply the plain dict of ``AgentState.summary``.  ``decode_event`` raises
:class:`ProtocolError` (a ``ValueError``) for anything malformed, naming what was wrong.

Inbound messages are untrusted: ``decode_event`` and ``decode_control`` check them against
:class:`~sensorimotor.services.limits.Limits` while decoding, before anything is built from
them.  The payload's size is checked first; msgspec then decodes it into a declared shape (a
map of scalars, lists of scalars and maps of those, every integer a signed 64-bit one), so a
message nested deeper or holding a larger integer is refused at the first byte that does not
fit, with no recursion and nothing allocated for the rest.  Each :class:`ProtocolError` carries
a short ``reason`` (``too-large``, ``too-deep``, ``bad-shape``, ``limit``, ``bad-event``,
``bad-text``: a control character such as NUL in a string field, ``wrong-key``) under which the
service counts it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import msgspec

from sct_model.events import (
    SCHEMA_VERSION,
    ActionEvent,
    Event,
    EventError,
    ObsEvent,
    TextError,
    check_text,
    event_from_dict,
    event_to_dict,
)
from sensorimotor.services.limits import DEFAULT_LIMITS, INT64_MAX, INT64_MIN, Limits, key_space

ROOT = "sct"
INBOUND = ("run", "obs", "reward", "object", "control")
"""The topics the service subscribes to."""
KIND_TOPIC = {
    "run": "run",
    "end": "run",
    "obs": "obs",
    "reward": "reward",
    "object": "object",
    "phase": "control",
    "action": "action",
}
COMMANDS = ("phase", "strategy", "pause", "resume")

_Int64 = Annotated[int, msgspec.Meta(ge=INT64_MIN, le=INT64_MAX)]
_Scalar = str | _Int64 | float | bool | None
_Leaf = _Scalar | list[_Scalar]
_Value = _Leaf | dict[str, _Leaf]
_Message = dict[str, _Value]
"""The shape of every inbound message: what msgspec checks while it decodes."""


class _PlainObs(msgspec.Struct, forbid_unknown_fields=True):
    """An observation with nothing but its step (the hot path of :func:`decode_event`)."""

    kind: Literal["obs"]
    run: str
    agent: str
    v: _Int64
    t: _Int64
    s: _Int64
    object: str | None = None


_encoder = msgspec.msgpack.Encoder()
_plain_obs = msgspec.msgpack.Decoder(_PlainObs).decode
_decoder = msgspec.msgpack.Decoder()
_inbound_decoder = msgspec.msgpack.Decoder(_Message)
MAX_REPLY = 64 * 1024 * 1024
"""Bytes of a message decoded without a declared shape (a state reply)."""


class ProtocolError(ValueError):
    """A message that cannot be decoded or does not belong on its key; ``reason`` is a short
    name of what was wrong, for counting."""

    def __init__(self, message: str, reason: str = "bad-event") -> None:
        super().__init__(message)
        self.reason = reason


def key(agent: str, topic: str) -> str:
    """The key expression of ``topic`` for ``agent`` (``agent`` may be ``*`` to match all)."""
    return f"{ROOT}/{agent}/{topic}"


def live_key(role: str, name: str) -> str:
    """The liveliness token key of a process: role service, adapter, monitor or observer."""
    return f"{ROOT}/live/{role}/{name}"


def split_key(key_expr: str) -> tuple[str, str]:
    """(agent, topic) of a key ``sct/<agent>/<topic>``; ProtocolError otherwise."""
    parts = str(key_expr).split("/")
    if len(parts) != 3 or parts[0] != ROOT or not parts[1] or not parts[2]:
        raise ProtocolError(f"key {key_expr!r} is not of the form {ROOT}/<agent>/<topic>")
    return parts[1], parts[2]


def encode(message: dict[str, Any]) -> bytes:
    return _encoder.encode(message)


def encode_event(event: Event) -> bytes:
    if type(event) is ActionEvent and event.episode is not None:  # the hot path: the same map
        return _encoder.encode(
            {
                "kind": "action",
                "run": event.run,
                "agent": event.agent,
                "v": event.v,
                "t": event.t,
                "a": event.a,
                "mode": event.mode,
                "episode": event.episode,
            }
        )
    return _encoder.encode(event_to_dict(event))


def decode(payload: bytes, max_size: int = MAX_REPLY) -> dict[str, Any]:
    """Any MessagePack map (a state reply); nesting deeper than the interpreter's recursion
    limit is refused rather than raised as a RecursionError."""
    _check_size(payload, max_size)
    try:
        message = _decoder.decode(payload)
    except msgspec.DecodeError as exc:
        raise ProtocolError(f"not a MessagePack message: {exc}", "bad-shape") from None
    except RecursionError:
        raise ProtocolError("a message nested too deep to decode", "too-deep") from None
    if not isinstance(message, dict):
        raise ProtocolError(f"a message must be a map, not {type(message).__name__}", "bad-shape")
    return message


def decode_message(payload: bytes, limits: Limits = DEFAULT_LIMITS) -> dict[str, Any]:
    """An inbound message as a map, checked for size and shape while it is decoded."""
    _check_size(payload, limits.max_payload)
    try:
        return _inbound_decoder.decode(payload)
    except msgspec.ValidationError as exc:
        what = str(exc)
        if " - at `$" not in what:  # the message itself is not a map
            raise ProtocolError(
                f"not a MessagePack message of this protocol: a message must be a map ({what})",
                "bad-shape",
            ) from None
        reason = "too-deep" if "got `array`" in what or "got `object`" in what else "bad-shape"
        if "<=" in what or ">=" in what:
            reason = "limit"
        raise ProtocolError(
            f"message does not fit the protocol ({what}); allowed: a map of numbers, strings, "
            "booleans, nulls and lists or maps of those, integers within 64 bits",
            reason,
        ) from None
    except msgspec.DecodeError as exc:
        raise ProtocolError(f"not a MessagePack message: {exc}", "bad-shape") from None


def decode_event(
    payload: bytes,
    agent: str | None = None,
    topic: str | None = None,
    limits: Limits = DEFAULT_LIMITS,
) -> Event:
    """The event in ``payload``; checks it belongs to ``agent`` and ``topic`` when given, and
    that it is within ``limits``."""
    if topic == "obs" and len(payload) <= limits.max_payload:
        plain = _decode_plain_obs(payload)
        if plain is not None and (agent is None or plain.agent == agent):
            return plain
    message = decode_message(payload, limits)
    check_limits(message, limits)
    try:
        event = event_from_dict(message)
    except TextError as exc:
        raise ProtocolError(str(exc), "bad-text") from None
    except EventError as exc:
        raise ProtocolError(str(exc)) from None
    except (TypeError, ValueError) as exc:  # a field of a type the event checks do not expect
        raise ProtocolError(f"{message.get('kind')} event: {exc}") from None
    if agent is not None and event.agent != agent:
        raise ProtocolError(
            f"{event.kind} event of agent {event.agent!r} on the key of {agent!r}", "wrong-key"
        )
    if topic is not None and KIND_TOPIC.get(event.kind) != topic:
        raise ProtocolError(f"{event.kind} event on topic {topic!r}", "wrong-key")
    return event


def _decode_plain_obs(payload: bytes) -> ObsEvent | None:
    """The hot path: an observation of the current schema version with no raw measurement
    and no mask, decoded straight into its fields; None for anything else (or anything wrong
    with it), which the general path then decodes, or refuses with its reason."""
    try:
        m = _plain_obs(payload)
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None
    if m.v != SCHEMA_VERSION:
        return None
    try:
        return ObsEvent(run=m.run, agent=m.agent, v=m.v, t=m.t, s=m.s, object=m.object)
    except EventError:
        return None


def _check_size(payload: bytes, limit: int) -> None:
    if len(payload) > limit:
        raise ProtocolError(
            f"message of {len(payload)} bytes; allowed: at most {limit}", "too-large"
        )


def _limit(what: str) -> ProtocolError:
    return ProtocolError(what, "limit")


def check_limits(message: dict[str, Any], limits: Limits = DEFAULT_LIMITS) -> None:
    """Refuse a decoded inbound message whose sizes exceed ``limits`` (run sizes, key space,
    config, raw), before any event or model is built from it."""
    kind = message.get("kind")
    if kind == "obs":
        raw = message.get("raw")
        if isinstance(raw, list) and len(raw) > limits.max_raw:
            raise _limit(f"obs event: raw has {len(raw)} values; allowed: at most {limits.max_raw}")
    elif kind == "run":
        _check_run(message, limits)


def _check_run(message: dict[str, Any], limits: Limits) -> None:
    n_actions, n_sensors, hs = (message.get(k) for k in ("n_actions", "n_sensors", "histories"))
    for name, value, most in (
        ("n_actions", n_actions, limits.max_actions),
        ("n_sensors", n_sensors, limits.max_sensors),
    ):
        if isinstance(value, int) and not isinstance(value, bool) and value > most:
            raise _limit(f"run event: {name} is {value}; allowed: at most {most}")
    if isinstance(hs, list):
        if len(hs) > limits.max_histories:
            raise _limit(
                f"run event: {len(hs)} history lengths; allowed: at most {limits.max_histories}"
            )
        if any(isinstance(h, int) and h > limits.max_history for h in hs):
            raise _limit(
                f"run event: histories {hs}; allowed: lengths of at most {limits.max_history}"
            )
        ok = all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in hs)
        if ok and isinstance(n_actions, int) and isinstance(n_sensors, int):
            keys = key_space(max(n_actions, 1), max(n_sensors, 1), tuple(hs))
            if keys >= 2**limits.max_key_bits:
                raise _limit(
                    f"run event: histories {hs} with {n_actions} actions and {n_sensors} "
                    f"sensor values span {keys:.3g} SMC keys; allowed: fewer than "
                    f"2**{limits.max_key_bits} (use shorter histories or fewer values)"
                )
    config = message.get("config", {})
    if not isinstance(config, dict):
        raise ProtocolError(f"run event: config is {config!r}; allowed: an object (map)")
    if len(config) > limits.max_config_keys:
        raise _limit(
            f"run event: config has {len(config)} keys; allowed: at most {limits.max_config_keys}"
        )
    size = len(_encoder.encode(config))
    if size > limits.max_config:
        raise _limit(f"run event: config of {size} bytes; allowed: at most {limits.max_config}")
    for name in ("strategy", "phase"):
        value = config.get(name)
        if value is not None and not isinstance(value, str):
            raise ProtocolError(f"run event: config {name!r} is {value!r}; allowed: a string")
    if not _finite(config):
        raise ProtocolError("run event: config holds NaN or infinity; allowed: finite numbers")


def _finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    return True


@dataclass(frozen=True, slots=True)
class Control:
    """A control message: switch phase or strategy, pause or resume an agent."""

    agent: str
    command: str
    value: str | None = None

    def to_message(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": "control", "agent": self.agent, "command": self.command}
        if self.value is not None:
            out["value"] = self.value
        return out


def decode_control(
    payload: bytes, agent: str | None = None, limits: Limits = DEFAULT_LIMITS
) -> Control:
    message = decode_message(payload, limits)
    if message.get("kind") != "control":
        raise ProtocolError(f"control message with kind {message.get('kind')!r}")
    command = message.get("command")
    if command not in COMMANDS:
        raise ProtocolError(f"control command {command!r}; allowed: {', '.join(COMMANDS)}")
    value = message.get("value")
    if command in ("phase", "strategy") and (not isinstance(value, str) or not value):
        raise ProtocolError(f"control {command!r} needs a non-empty string 'value'")
    who = message.get("agent")
    if not isinstance(who, str) or not who or (agent is not None and who != agent):
        raise ProtocolError(
            f"control message for agent {who!r} on the key of {agent!r}", "wrong-key"
        )
    unknown = set(message) - {"kind", "agent", "command", "value"}
    if unknown:
        raise ProtocolError(f"control message has unknown field(s) {sorted(unknown)}")
    try:
        check_text("control", "agent", who)
        if isinstance(value, str):
            check_text("control", "value", value)
    except TextError as exc:
        raise ProtocolError(str(exc), "bad-text") from None
    return Control(who, str(command), value if isinstance(value, str) else None)

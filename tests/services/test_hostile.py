"""No message stops the service: hostile and broken input against a real service (in-process
zenoh, a real SQLite log), then a normal run, and the log still folds with every decision
recomputed."""

from __future__ import annotations

import math
import random
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sct_model.events import (
    ActionEvent,
    EndEvent,
    ObjectEvent,
    ObsEvent,
    RewardEvent,
    RunEvent,
    event_to_dict,
)
from sensorimotor.services import protocol
from sensorimotor.services.bridge import run_world
from sensorimotor.services.limits import Limits
from sensorimotor.services.link import AgentLink
from sensorimotor.services.service import SMCService
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay
from tests.services.toy import ToyWorld
from tests.waiting import CEILING_S, wait_until

RUN = RunEvent(run="fr", agent="f", world="toy", n_actions=3, n_sensors=4, histories=(1, 2), seed=5)


def deep(n: int) -> bytes:
    """A MessagePack array nested ``n`` deep, written by hand (no encoder recurses that far)."""
    return b"\x91" * n + b"\x00"


def valid_dicts() -> list[dict[str, Any]]:
    base: dict[str, Any] = {"run": "fr", "agent": "f"}
    return [
        event_to_dict(RUN),
        event_to_dict(ObsEvent(**base, t=0, s=1, raw=(0.5,))),
        event_to_dict(ObsEvent(**base, t=1, s=2, object="cup")),
        event_to_dict(RewardEvent(**base, t=0, value=1)),
        event_to_dict(ObjectEvent(**base, t=1, label="ball")),
        event_to_dict(EndEvent(**base)),
        {"kind": "control", "agent": "f", "command": "pause"},
        {"kind": "control", "agent": "f", "command": "strategy", "value": "random"},
    ]


@pytest.fixture
def sql_log(tmp_path: Path) -> Iterator[SqlLog]:
    with SqlLog.open(str(tmp_path / "hostile.db")) as log:
        yield log


@pytest.fixture
def live(session: zenoh.Session, sql_log: SqlLog) -> Iterator[SMCService]:
    with SMCService(session, sql_log, service_id="hostile") as svc:
        yield svc


def send(session: zenoh.Session, service: SMCService, messages: list[tuple[str, bytes]]) -> None:
    before = service.stats.received
    for key, payload in messages:
        session.put(key, payload)
    wait_until(
        lambda: service.stats.received >= before + len(messages),
        lambda: f"{len(messages)} messages received (got {service.stats.received - before})",
        every=0.005,
    )
    assert service.wait_idle(CEILING_S)
    assert service.failed is None


def serves_and_folds(session: zenoh.Session, service: SMCService, sql_log: SqlLog) -> None:
    """The service is up, serves a normal run, and its log folds with every decision equal."""
    assert service.failed is None
    with AgentLink(session, "normal", spin_s=0) as link:
        report = run_world(ToyWorld(), link, steps=30, seed=2)
    assert report.steps == 30 and report.ended
    result = replay(sql_log, verify=True, use_snapshots=False, progress=False)
    assert result.fold.verify_stats()["share"] == 1.0
    assert result.fold.agents[(report.run, "normal")].ended


def test_the_three_crash_messages_are_rejected_and_counted(
    session: zenoh.Session, live: SMCService, sql_log: SqlLog
) -> None:
    run = event_to_dict(RUN)
    send(session, live, [("sct/f/run", protocol.encode(run))])
    crash = [
        ("sct/f/obs", deep(100_000)),  # over the payload limit
        ("sct/f/obs", b"\x81\xa1a" + deep(60_000)),  # within it, too deep
        (
            "sct/f/object",
            protocol.encode(
                {**event_to_dict(ObjectEvent(run="fr", agent="f", t=0, label="x")), "t": 2**63}
            ),
        ),
        ("sct/g/run", protocol.encode({**run, "agent": "g", "config": {"strategy": []}})),
        ("sct/g/run", protocol.encode({**run, "agent": "g", "config": {"strategy": {"a": 1}}})),
    ]
    send(session, live, crash)
    rejected = live.state()["rejected"]
    assert rejected["too-large"]["count"] == 1
    assert rejected["too-deep"]["count"] == 2
    assert rejected["limit"]["count"] == 1 and "9223372036854775807" in rejected["limit"]["why"]
    assert rejected["bad-event"]["count"] == 1 and "strategy" in rejected["bad-event"]["why"]
    kinds = [s.event.kind for s in sql_log.read()]
    assert kinds == ["run"]
    serves_and_folds(session, live, sql_log)


@pytest.mark.parametrize(
    ("change", "reason", "words"),
    [
        ({"n_actions": 2**20}, "limit", "n_actions is 1048576; allowed: at most 4096"),
        ({"n_sensors": 2**17}, "limit", "n_sensors"),
        ({"histories": list(range(1, 10))}, "limit", "history lengths"),
        ({"histories": [40]}, "limit", "lengths of at most 32"),
        ({"n_sensors": 60000, "histories": [3]}, "limit", "SMC keys"),
        ({"config": {"blob": "x" * 5_000_000}}, "too-large", "bytes; allowed"),
        ({"config": {"blob": "x" * 20_000}}, "limit", "config of"),
        ({"config": {f"k{i}": i for i in range(100)}}, "limit", "100 keys"),
        ({"config": {"x": math.inf}}, "bad-event", "finite"),
        ({"seed": 2**64 - 1}, "limit", "<= 9223372036854775807"),
    ],
)
def test_run_events_over_a_limit_are_refused_before_a_model_is_built(
    change: dict[str, Any], reason: str, words: str
) -> None:
    with pytest.raises(protocol.ProtocolError, match=words.replace("*", r"\*")) as info:
        protocol.decode_event(protocol.encode({**event_to_dict(RUN), **change}), "f", "run")
    assert info.value.reason == reason


def test_an_observation_with_a_huge_raw_is_refused() -> None:
    obs = {**event_to_dict(ObsEvent(run="fr", agent="f", t=0, s=0)), "raw": [1.0] * 1000}
    with pytest.raises(protocol.ProtocolError, match="raw has 1000 values; allowed: at most 256"):
        protocol.decode_event(protocol.encode(obs), "f", "obs")
    assert protocol.decode_event(protocol.encode(obs), limits=Limits(max_raw=1000))


def test_a_state_reply_nested_too_deep_is_a_protocol_error() -> None:
    with pytest.raises(protocol.ProtocolError, match="nested too deep"):
        protocol.decode(b"\x81\xa1a" + deep(100_000))


# -- the fuzz test ------------------------------------------------------------------------
_ODD_VALUES: list[Any] = [
    None,
    True,
    -1,
    0,
    2**31,
    2**63 - 1,
    -(2**63),
    1.5,
    -0.0,
    math.nan,
    math.inf,
    "",
    "x" * 300,
    "a/b",
    "*",
    [],
    [1, [2]],
    {},
    {"a": {"b": {}}},
    b"bytes",
    [None] * 3,
]
_AGENTS = st.sampled_from(["f", "g", "normal", "_service", "x" * 150]) | st.from_regex(
    r"[a-z0-9_.-]{1,12}", fullmatch=True
)
_TOPICS = st.sampled_from([*protocol.INBOUND, "action", "state", "run", "obs"])
_SCALARS = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**64), max_value=2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20)
    | st.binary(max_size=20)
)
_TREES = st.recursive(
    _SCALARS,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)


def _encode_any(value: Any) -> bytes:
    try:
        return msgspec.msgpack.encode(value)
    except (OverflowError, TypeError):  # ints beyond what MessagePack holds
        return b"\xc1"


@st.composite
def mutated_event(draw: st.DrawFn) -> bytes:
    """A valid event or control message with one to three fields changed, removed or added."""
    message = dict(draw(st.sampled_from(valid_dicts())))
    for _ in range(draw(st.integers(1, 3))):
        how = draw(st.sampled_from(["change", "remove", "add", "kind"]))
        name = draw(st.sampled_from(sorted(message))) if message else "kind"
        if how == "change":
            message[name] = draw(st.sampled_from(_ODD_VALUES) | _TREES)
        elif how == "remove":
            message.pop(name, None)
        elif how == "add":
            message[draw(st.text(max_size=8))] = draw(_TREES)
        else:
            message["kind"] = draw(st.sampled_from(["run", "obs", "action", "phase", "end", "x"]))
    return _encode_any(message)


_PAYLOADS = (
    st.binary(max_size=64)
    | _TREES.map(_encode_any)
    | mutated_event()
    | st.integers(1, 3000).map(deep)
    | st.sampled_from(valid_dicts()).map(protocol.encode)
)


def test_fuzz_thousands_of_messages_leave_a_working_service(
    session: zenoh.Session, live: SMCService, sql_log: SqlLog
) -> None:
    send(session, live, [("sct/f/run", protocol.encode(event_to_dict(RUN)))])
    sent: list[int] = []

    @settings(
        max_examples=150,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )
    @given(st.lists(st.tuples(_AGENTS, _TOPICS, _PAYLOADS), min_size=10, max_size=40))
    def burst(messages: list[tuple[str, str, bytes]]) -> None:
        for agent, topic, payload in messages:
            session.put(protocol.key(agent, topic), payload)
        sent.append(sum(topic in protocol.INBOUND for _, topic, _ in messages))

    burst()
    # and structurally wrong messages from a seeded generator, on the live agent's keys
    rng = random.Random(14)
    extra = []
    for _ in range(2500):
        message = dict(rng.choice(valid_dicts()))
        message[rng.choice(sorted(message))] = rng.choice(_ODD_VALUES)
        extra.append((protocol.key("f", rng.choice(protocol.INBOUND)), _encode_any(message)))
    send(session, live, extra)
    total = sum(sent) + len(extra)
    assert total >= 4000  # on the inbound topics (the service ignores the others)
    assert live.stats.received >= total
    assert live.stats.rejected > total // 2
    reasons = live.state()["rejected"]
    assert reasons and "internal" not in reasons, reasons  # each failure has its reason
    serves_and_folds(session, live, sql_log)


def test_a_full_disk_stops_the_service_with_nothing_acknowledged_lost(
    session: zenoh.Session, tmp_path: Path
) -> None:
    """SQLite's max_page_count makes the log's file full, as a full disk would (SQLITE_FULL):
    the worker stops with a clear message, and every action it published is in the log."""
    db = tmp_path / "full.db"
    published: list[int] = []
    with SqlLog.open(str(db)) as sql_log:
        with sql_log.read_tx() as conn:
            pages = conn.exec_driver_sql("PRAGMA page_count").scalar()
            conn.exec_driver_sql(f"PRAGMA max_page_count = {int(pages or 0) + 6}")
        sub = session.declare_subscriber(
            "sct/full/action",
            lambda s: published.append(protocol.decode_event(s.payload.to_bytes()).t),  # type: ignore[attr-defined]
        )
        try:
            with SMCService(session, sql_log, service_id="full") as svc:
                run = {**event_to_dict(RUN), "agent": "full", "run": "fr"}
                session.put("sct/full/run", protocol.encode(run))
                for t in range(3000):
                    obs = ObsEvent(run="fr", agent="full", t=t, s=t % 4, raw=(float(t),) * 200)
                    session.put("sct/full/obs", protocol.encode_event(obs))
                    if svc.failed is not None:
                        break
                svc.wait_idle(CEILING_S)
                failed = svc.failed
        finally:
            sub.undeclare()
    assert failed is not None and "full" in str(failed), failed
    with SqlLog.open(str(db), create=False) as reopened:
        stored = {e.event.t for e in reopened.read() if isinstance(e.event, ActionEvent)}
    assert published and set(published) <= stored

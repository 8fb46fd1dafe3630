"""The wire protocol: keys, codec, control messages, bus settings."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from sct_model.events import ActionEvent, ObsEvent, RewardEvent, event_to_dict
from sensorimotor.cli.busargs import add_bus_arguments, settings_from_args
from sensorimotor.services import protocol
from sensorimotor.services.bus import BusError, BusSettings


def test_events_round_trip_through_the_codec() -> None:
    e = ObsEvent(run="r", agent="a1", t=3, s=2, object="can", raw=(1.5, None))
    assert protocol.decode_event(protocol.encode_event(e), "a1", "obs") == e
    assert protocol.split_key("sct/a1/obs") == ("a1", "obs")
    assert protocol.key("*", "state") == "sct/*/state"


@pytest.mark.parametrize(
    ("payload", "agent", "topic", "message"),
    [
        (b"\xc1", "a1", "obs", "not a MessagePack"),
        (
            protocol.encode({"kind": "obs", "run": "r", "agent": "a1", "t": 0}),
            "a1",
            "obs",
            "missing",
        ),
        (
            protocol.encode_event(ObsEvent(run="r", agent="a2", t=0, s=0)),
            "a1",
            "obs",
            "agent 'a2' on the key of 'a1'",
        ),
        (
            protocol.encode_event(RewardEvent(run="r", agent="a1", t=0, value=1)),
            "a1",
            "obs",
            "reward event on topic 'obs'",
        ),
        (b"\x93\x01\x02\x03", "a1", "obs", "must be a map"),
    ],
)
def test_malformed_messages_are_protocol_errors(
    payload: bytes, agent: str, topic: str, message: str
) -> None:
    with pytest.raises(protocol.ProtocolError, match=message):
        protocol.decode_event(payload, agent, topic)


@pytest.mark.parametrize(
    "message",
    [
        {"kind": "obs", "run": "r", "agent": "a1", "v": 2, "t": 4, "s": 1},
        {"kind": "obs", "run": "r", "agent": "a1", "v": 2, "t": 4, "s": 1, "object": "cup"},
        {"kind": "obs", "run": "r", "agent": "a1", "v": 1, "t": 4, "s": 1},  # upcast
        {"kind": "obs", "run": "r", "agent": "a1", "t": 4, "s": 1},  # no version
        {"kind": "obs", "run": "r", "agent": "a1", "v": 2, "t": 4, "s": 1, "mask": [True, False]},
        {"kind": "obs", "run": "r", "agent": "a1", "v": 2, "t": True, "s": 1},
        {"kind": "obs", "run": "r", "agent": "a1", "v": 2, "t": -1, "s": 1},
        {"kind": "obs", "run": "r", "agent": "a1", "v": 2, "t": 2**63, "s": 1},
        {"kind": "obs", "run": "r", "agent": "a/1", "v": 2, "t": 0, "s": 1},
        {"kind": "obs", "run": "r", "agent": "a1", "v": 9, "t": 0, "s": 1},
        {"kind": "obs", "run": "r", "agent": "a1", "v": 2, "t": 0, "s": 1, "extra": 1},
        {"kind": "reward", "run": "r", "agent": "a1", "v": 2, "t": 0, "value": 1},
    ],
)
def test_the_fast_path_of_observations_decodes_as_the_general_one(
    message: dict[str, object],
) -> None:
    """An observation decoded on the obs topic (the hot path) gives the same event, or the
    same error with the same reason, as the general decoder."""
    payload = protocol.encode(message)

    def outcome(topic: str | None) -> object:
        try:
            return protocol.decode_event(payload, "a1", topic)
        except protocol.ProtocolError as exc:
            return (exc.reason, str(exc))

    general = outcome(None)
    fast = outcome("obs")
    if isinstance(general, ObsEvent):
        assert fast == general
    else:
        assert isinstance(fast, tuple)
        assert fast[0] == ("wrong-key" if message["kind"] != "obs" else general[0])  # type: ignore[index]


@pytest.mark.parametrize("episode", [None, 1, 12])
def test_actions_encode_as_their_dict(episode: int | None) -> None:
    action = ActionEvent(run="r", agent="a1", t=5, a=2, mode="reward", episode=episode)
    assert protocol.encode_event(action) == protocol.encode(event_to_dict(action))
    assert protocol.decode_event(protocol.encode_event(action)) == action


def test_control_messages() -> None:
    c = protocol.Control("a1", "strategy", "hierarchical")
    assert protocol.decode_control(protocol.encode(c.to_message()), "a1") == c
    with pytest.raises(protocol.ProtocolError, match="allowed: phase, strategy"):
        protocol.decode_control(
            protocol.encode({"kind": "control", "agent": "a1", "command": "jump"})
        )
    with pytest.raises(protocol.ProtocolError, match="needs a non-empty string"):
        protocol.decode_control(
            protocol.encode({"kind": "control", "agent": "a1", "command": "phase"})
        )
    with pytest.raises(protocol.ProtocolError, match="not of the form"):
        protocol.split_key("sct/a1")


def test_bus_settings_layering(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    toml = tmp_path / "sct.toml"
    toml.write_text('[bus]\nmode = "client"\nconnect = ["tcp/127.0.0.1:7000"]\n')
    s = settings_from_args(parser.parse_args(["--settings", str(toml)]))
    assert (s.mode, s.connect) == ("client", ("tcp/127.0.0.1:7000",))
    s = settings_from_args(
        parser.parse_args(
            ["--settings", str(toml), "--connect", "tcp/127.0.0.1:7001", "--mode", "peer"]
        )
    )
    assert (s.mode, s.connect) == ("peer", ("tcp/127.0.0.1:7001",))
    assert BusSettings().with_defaults(listen=("tcp/127.0.0.1:1",)).listen == ("tcp/127.0.0.1:1",)
    with pytest.raises(BusError, match="endpoint 'localhost:7447'"):
        BusSettings(connect=("localhost:7447",))
    with pytest.raises(BusError, match="does not exist"):
        BusSettings(zenoh_config=tmp_path / "nope.json5").config()
    bad = tmp_path / "bad.toml"
    bad.write_text("[bus\n")
    with pytest.raises(BusError, match="not valid TOML"):
        settings_from_args(parser.parse_args(["--settings", str(bad)]))
    toml.write_text("[bus]\nport = 1\n")
    with pytest.raises(BusError, match="unknown"):
        settings_from_args(parser.parse_args(["--settings", str(toml)]))


def test_default_config_opens_no_multicast() -> None:
    conf = BusSettings(listen=("tcp/127.0.0.1:7999",)).config()
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert conf.get_json("listen/endpoints") == '["tcp/127.0.0.1:7999"]'
    assert conf.get_json("connect/endpoints") == "[]"

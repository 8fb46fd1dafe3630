"""A --zenoh-config file keeps sct's safe defaults for every key it leaves out."""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from sensorimotor.services.bus import BusSettings


def get(conf: zenoh.Config, key: str) -> object:
    return json.loads(conf.get_json(key))


def test_a_minimal_auth_file_opens_no_scouting_and_only_loopback(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ transport: { auth: { usrpwd: { user: "a1", password: "pw" } } } }')
    conf = BusSettings(zenoh_config=f).with_defaults(listen=("tcp/127.0.0.1:7447",)).config()
    assert get(conf, "scouting/multicast/enabled") is False
    assert get(conf, "scouting/gossip/enabled") is False
    assert get(conf, "mode") == "peer"
    assert get(conf, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert get(conf, "connect/endpoints") == []
    assert get(conf, "transport/auth/usrpwd/user") == "a1"


def test_what_the_file_sets_is_kept_and_flags_win(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text(
        '{ mode: "client", scouting: { multicast: { enabled: true } },'
        ' listen: { endpoints: ["tcp/127.0.0.1:7001"] },'
        ' connect: { endpoints: ["tcp/127.0.0.1:7002"] } }'
    )
    conf = BusSettings(zenoh_config=f).with_defaults(listen=("tcp/127.0.0.1:7447",)).config()
    assert get(conf, "scouting/multicast/enabled") is True
    assert get(conf, "mode") == "client"
    assert get(conf, "listen/endpoints") == ["tcp/127.0.0.1:7001"]
    assert get(conf, "connect/endpoints") == ["tcp/127.0.0.1:7002"]
    flagged = BusSettings(zenoh_config=f, mode="peer", listen=("tcp/127.0.0.1:7003",)).config()
    assert get(flagged, "mode") == "peer"
    assert get(flagged, "listen/endpoints") == ["tcp/127.0.0.1:7003"]

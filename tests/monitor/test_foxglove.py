"""``sct monitor --foxglove``: the foxglove-sdk server, read by a WebSocket client speaking
Foxglove's protocol, while an in-process zenoh publisher sends a run's events."""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Callable
from typing import Any

import pytest
import zenoh

from sct_model.events import ActionEvent, Event, ObsEvent, RewardEvent, RunEvent
from sct_model.fold import Fold
from sensorimotor.cli.main import main as cli_main
from sensorimotor.cli.monitor.foxglove import FoxgloveServer
from sensorimotor.services import protocol
from sensorimotor.store.mcap import DERIVED_SCHEMA, event_schema

pytest.importorskip("foxglove")
ws_client = pytest.importorskip("websockets.sync.client")

SUBPROTOCOL = "foxglove.sdk.v1"
RUN = RunEvent(
    run="r1", agent="pusher", world="pusher", n_actions=4, n_sensors=5, histories=(1, 2), seed=0
)


def steps(t0: int, n: int) -> list[Event]:
    """Observations (with the object in front) and actions of steps t0..t0+n-1."""
    out: list[Event] = []
    for t in range(t0, t0 + n):
        out.append(
            ObsEvent(run="r1", agent="pusher", t=t, s=t % 5, object="can" if t < 6 else "box")
        )
        out.append(ActionEvent(run="r1", agent="pusher", t=t, a=t % 4, episode=1))
        if t % 3 == 0:
            out.append(RewardEvent(run="r1", agent="pusher", t=t, value=1))
    return out


def publish(session: zenoh.Session, events: list[Event]) -> None:
    for event in events:
        topic = protocol.KIND_TOPIC[event.kind]
        session.put(protocol.key(event.agent, topic), protocol.encode_event(event))


def pump_until(server: FoxgloveServer, done: Callable[[], bool], timeout: float = 10.0) -> None:
    assert server.bridge is not None
    deadline = time.monotonic() + timeout
    while not done():
        assert time.monotonic() < deadline, "the bridge did not receive the events in time"
        server.bridge.arrived.wait(0.5)
        server.pump()


class Client:
    """A Foxglove WebSocket client: channels as advertised, messages per topic."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.channels: dict[str, dict[str, Any]] = {}
        self.by_sub: dict[int, str] = {}
        self.messages: dict[str, list[tuple[int, dict[str, Any]]]] = {}
        self.info: dict[str, Any] | None = None

    def read(self, done: Callable[[], bool], timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            left = deadline - time.monotonic()
            assert left > 0, f"the client did not get there; channels: {sorted(self.channels)}"
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                continue
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "serverInfo":
                    self.info = msg
                elif msg["op"] == "advertise":
                    for ch in msg["channels"]:
                        self.channels[ch["topic"]] = ch
            elif frame[0] == 0x01:  # message data: subscription, log time, payload
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                topic = self.by_sub[sub]
                data = json.loads(frame[13:])
                self.messages.setdefault(topic, []).append((log_time, data))

    def subscribe(self, topics: list[str]) -> None:
        subs = []
        for topic in topics:
            sub = len(self.by_sub) + 1
            self.by_sub[sub] = topic
            subs.append({"id": sub, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))


def test_a_client_reads_the_live_channels_with_the_exports_schemas(
    session: zenoh.Session,
) -> None:
    with (
        FoxgloveServer(session, port=0) as server,
        ws_client.connect(f"ws://127.0.0.1:{server.port}", subprotocols=[SUBPROTOCOL]) as ws,
    ):
        client = Client(ws)
        client.read(lambda: client.info is not None)
        first = [RUN, *steps(0, 4)]
        publish(session, first)
        assert server.bridge is not None
        pump_until(server, lambda: server.bridge.received >= len(first))  # type: ignore[union-attr]
        wanted = [
            "/sct/events/obs",
            "/sct/events/action",
            "/sct/events/reward",
            "/sct/pusher/belief/h1/can",
            "/sct/pusher/belief/h2/can",
            "/sct/pusher/smcs/h1",
        ]
        client.read(lambda: all(t in client.channels for t in wanted))
        for topic in wanted:
            ch = client.channels[topic]
            assert ch["encoding"] == "json"
            assert ch["schemaEncoding"] == "jsonschema"
            kind = topic.rsplit("/", 1)[1]
            expected = event_schema(kind) if topic.startswith("/sct/events/") else DERIVED_SCHEMA
            assert json.loads(ch["schema"]) == expected
        client.subscribe(wanted[:4])
        # the server takes the subscription on its own task: wait until it holds before
        # sending what the client must see (a message logged before it would be lost)
        deadline = time.monotonic() + 10
        obs_channel = server.bridge._channels["/sct/events/obs"]
        while not obs_channel.has_sinks():
            assert time.monotonic() < deadline, "the subscription did not arrive"
            client.read(lambda: True, timeout=0.05)
        second = steps(4, 6)
        publish(session, second)
        total = len(first) + len(second)
        pump_until(server, lambda: server.bridge.received >= total)  # type: ignore[union-attr]
        client.read(
            lambda: (
                len(client.messages.get("/sct/events/obs", [])) >= 6
                and len(client.messages.get("/sct/events/action", [])) >= 6
                and len(client.messages.get("/sct/pusher/belief/h1/can", [])) >= 6
            )
        )
    obs = [d for _, d in client.messages["/sct/events/obs"]]
    assert [d["t"] for d in obs] == [4, 5, 6, 7, 8, 9]
    assert all({"seq", "at_ms", "kind", "run", "agent", "t", "s"} <= set(d) for d in obs)
    assert obs[2]["object"] == "box"
    actions = [d for _, d in client.messages["/sct/events/action"]]
    assert [(d["t"], d["a"], d["episode"]) for d in actions] == [
        (t, t % 4, 1) for t in range(4, 10)
    ]
    # the belief is the fold's after each observation, as the export's derived channel has it
    fold = Fold()
    expected: dict[int, float] = {}
    for event in [RUN, *steps(0, 10)]:
        fold.apply(event)
        if isinstance(event, ObsEvent) and event.t >= 4:
            expected[event.t] = fold.state("r1", "pusher").model.belief_values(1)["can"]
    belief = [d for _, d in client.messages["/sct/pusher/belief/h1/can"]]
    assert {d["t"]: d["value"] for d in belief} == expected
    assert all(d["object"] == "can" and d["run"] == "r1" for d in belief)
    # the derived message carries the seq of the observation it follows
    seq_of_obs = {d["t"]: d["seq"] for d in obs}
    assert all(d["seq"] == seq_of_obs[d["t"]] for d in belief)


def test_foxglove_flag_refuses_a_log_and_a_bad_port(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["monitor", "--foxglove", "--log", "x.db"]) == 2
    assert "--foxglove serves the live bus" in capsys.readouterr().err
    assert cli_main(["monitor", "--foxglove", "70000"]) == 2
    assert "--foxglove 70000; allowed: a TCP port" in capsys.readouterr().err


def test_the_shipped_layout_names_the_exports_channels() -> None:
    from pathlib import Path

    from sct_model.events import KINDS
    from sensorimotor.store.mcap import belief_topic, event_topic, smcs_topic

    layout = json.loads((Path(__file__).parents[2] / "docs" / "foxglove-layout.json").read_text())
    topics = set()
    for config in layout["configById"].values():
        for path in config.get("paths", []):
            topics.add(path["value"].split(".", 1)[0])
        if "topicPath" in config:
            topics.add(config["topicPath"])
    known = {event_topic(k) for k in KINDS}
    known |= {belief_topic("pusher", h, o) for h in (1, 2, 3) for o in ("can", "box")}
    known |= {smcs_topic("pusher", h) for h in (1, 2, 3)}
    assert topics and topics <= known, sorted(topics - known)


def test_main_serves_until_its_duration(capsys: pytest.CaptureFixture[str]) -> None:
    from sensorimotor.cli.monitor.foxglove import main
    from sensorimotor.services.bus import BusSettings

    assert main(BusSettings(), 0, duration=0.3) == 0
    assert "Foxglove: open ws://127.0.0.1:" in capsys.readouterr().err

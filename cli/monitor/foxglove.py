"""``sct monitor --foxglove [PORT]``: the live bus in Foxglove, through the foxglove-sdk
WebSocket server.

The channels are those of an MCAP export (:mod:`sensorimotor.store.mcap`), with the same names and
JSON schemas, so one Foxglove layout (docs/foxglove-layout.json) serves a live run and a recorded
one:

* ``/sct/events/<kind>``: every event on the bus (run, obs, action, reward, object, end), its
  contract fields led by ``seq`` and ``at_ms``.  Live, ``seq`` counts the events this server
  has received (the log's seq is the service's) and ``at_ms`` is when it received them;
* ``/sct/<agent>/belief/h<h>/<object>`` and ``/sct/<agent>/smcs/h<h>``: the belief after every
  observation and the number of SMCs after every 100th, computed by a fold of the events
  seen, as the export's derived channels are.  An agent's derived channels start with its
  ``run`` event (a run already going when the server starts shows its events only until
  its next run); an event the fold refuses stops that agent's derived channels until its
  next run, and is counted.

The pusher's pose is not on the bus (the world keeps it in its ``info``), so there is no pose
channel yet.  The server listens on 127.0.0.1 only.  Zenoh's callback only appends samples to
a bounded deque; :meth:`FoxgloveBridge.pump` (the main loop) decodes and logs them.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections import deque
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import zenoh

from sct_model.events import ObsEvent, RunEvent
from sct_model.fold import Fold, FoldError
from sensorimotor.services import protocol
from sensorimotor.services.bus import BusError, BusSettings, Declarations, open_session
from sensorimotor.store.eventjson import encode_event
from sensorimotor.store.mcap import (
    DERIVED_SCHEMA,
    DerivedMessages,
    event_schema,
    event_topic,
)

if TYPE_CHECKING:
    import foxglove

DEFAULT_PORT = 8765
"""Foxglove's default connection (``ws://localhost:8765``)."""
SMCS_EVERY = 100
"""The SMC counts after every 100th observation, as the export writes them."""
BUFFER = 100_000
INSTALL = "the Foxglove server needs foxglove-sdk: pip install 'sensorimotor[foxglove]'"


def import_foxglove() -> Any:
    """The ``foxglove`` module, or :class:`ImportError` saying how to install it."""
    try:
        import foxglove
    except ImportError:
        raise ImportError(INSTALL) from None
    return foxglove


class FoxgloveBridge:
    """Events from the bus onto Foxglove channels of ``context`` (module docstring)."""

    def __init__(self, context: foxglove.Context) -> None:
        self._fg = import_foxglove()
        self._context = context
        self._channels: dict[str, foxglove.Channel] = {}
        self._fold = Fold()
        self._derived: dict[tuple[str, str], tuple[DerivedMessages, list[int]]] = {}
        self._samples: deque[tuple[str, bytes, int]] = deque(maxlen=BUFFER)
        self.arrived = threading.Event()
        """Set when a sample arrives (the main loop waits on it)."""
        self.received = 0
        self.malformed = 0
        self.refused = 0
        self.dropped = 0

    def channel(self, topic: str, schema_name: str, schema: dict[str, Any]) -> foxglove.Channel:
        found = self._channels.get(topic)
        if found is None:
            fg_schema = self._fg.Schema(name=schema_name, encoding="jsonschema", data=_json(schema))
            found = self._fg.Channel(
                topic, schema=fg_schema, message_encoding="json", context=self._context
            )
            self._channels[topic] = found
        return found

    def subscribed(self, topic: str) -> bool:
        """Whether a client subscribes to ``topic`` (False for a channel not made yet)."""
        found = self._channels.get(topic)
        return found is not None and found.has_sinks()

    def close(self) -> None:
        """Close every channel; safe to call twice."""
        for channel in self._channels.values():
            channel.close()
        self._channels.clear()

    # -- zenoh's thread: append only ------------------------------------------------------
    def on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        if len(self._samples) == self._samples.maxlen:
            self.dropped += 1
        self._samples.append((str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))
        self.arrived.set()

    # -- the main loop ----------------------------------------------------------------------
    def pump(self) -> int:
        """Log every sample received so far; how many."""
        n = 0
        self.arrived.clear()
        while self._samples:
            key_expr, payload, now_ns = self._samples.popleft()
            self.take(key_expr, payload, now_ns)
            n += 1
        return n

    def take(self, key_expr: str, payload: bytes, now_ns: int) -> None:
        """Log one bus message (an event; control messages and state replies are skipped)."""
        try:
            _agent, topic = protocol.split_key(key_expr)
        except protocol.ProtocolError:
            return
        if topic not in ("run", "obs", "action", "reward", "object"):
            return
        try:
            event = protocol.decode_event(payload)
        except protocol.ProtocolError:
            self.malformed += 1
            return
        self.received += 1
        seq, at_ms = self.received, now_ns // 1_000_000
        kind = event.kind
        self.channel(event_topic(kind), f"sct.{kind}", event_schema(kind)).log(
            encode_event(event, seq, at_ms), log_time=now_ns
        )
        self._derive(event, seq, now_ns)

    def _derive(self, event: Any, seq: int, now_ns: int) -> None:
        key = (event.run, event.agent)
        if isinstance(event, RunEvent) and not self._fold.knows(event.run, event.agent):
            self._derived[key] = (DerivedMessages(event.run, event.agent), [0])
        entry = self._derived.get(key)
        if entry is None:
            return
        try:
            new = self._fold.apply(event)
        except FoldError:
            self.refused += 1
            del self._derived[key]
            return
        if not new or not isinstance(event, ObsEvent):  # a retry changes nothing
            return
        messages, seen = entry
        n = seen[0]
        seen[0] = n + 1
        model = self._fold.state(event.run, event.agent).model
        for h in model.histories:
            for label, value in model.belief_values(h).items():
                topic = messages.belief_topic(h, label)
                self.channel(topic, "sct.derived", DERIVED_SCHEMA).log(
                    messages.belief(event.t, seq, label, value), log_time=now_ns
                )
            if n % SMCS_EVERY == 0:
                topic = messages.smcs_topic(h)
                self.channel(topic, "sct.derived", DERIVED_SCHEMA).log(
                    messages.smcs(event.t, seq, model.n_smcs(h)), log_time=now_ns
                )


def _json(schema: dict[str, Any]) -> bytes:
    return json.dumps(schema).encode()


class FoxgloveServer(Declarations):
    """The foxglove-sdk WebSocket server on 127.0.0.1:``port`` (0: any free port) and a
    subscriber on ``sct/*/*`` of ``session`` feeding a :class:`FoxgloveBridge`."""

    def __init__(self, session: zenoh.Session, port: int = DEFAULT_PORT) -> None:
        super().__init__()
        self.session = session
        self.requested_port = port
        self.bridge: FoxgloveBridge | None = None
        self._server: Any = None

    @property
    def port(self) -> int:
        assert self._server is not None
        return int(self._server.port)

    def _open(self) -> None:
        fg = import_foxglove()
        context = fg.Context()
        self._server = fg.start_server(
            name="sct", host="127.0.0.1", port=self.requested_port, context=context
        )
        self.bridge = FoxgloveBridge(context)
        self._declared.append(
            self.session.declare_subscriber(protocol.key("*", "*"), self.bridge.on_sample)
        )

    def close(self) -> None:
        """Undeclare the subscriber, close the channels, stop the server; safe twice."""
        super().close()
        if self.bridge is not None:
            self.bridge.close()
        if self._server is not None:
            self._server.stop()
            self._server = None

    def pump(self) -> int:
        assert self.bridge is not None
        return self.bridge.pump()


@contextlib.contextmanager
def serving(settings: BusSettings, port: int) -> Iterator[FoxgloveServer]:
    """A session on the bus of ``settings`` and a :class:`FoxgloveServer` on it."""
    with open_session(settings) as session, FoxgloveServer(session, port) as server:
        yield server


def _wait_for_bus(settings: BusSettings, console: Any) -> None:
    """Retry once a second while a client finds nothing to connect to (zenoh refuses to open
    a client session then), as the terminal monitor does."""
    told = False
    while True:
        try:
            with open_session(settings):
                return
        except BusError:
            if settings.mode != "client":
                raise
            if not told:
                where = ", ".join(settings.connect) or "the configured endpoints"
                console.print(f"[yellow]waiting for `sct serve` at {where} (Ctrl-C quits)[/]")
                told = True
        time.sleep(1.0)


def main(settings: BusSettings, port: int, *, duration: float | None = None) -> int:
    """``sct monitor --foxglove PORT``: serve until Ctrl-C (or ``duration`` seconds)."""
    from rich.console import Console

    console = Console(stderr=True)
    try:
        import_foxglove()
    except ImportError as exc:
        console.print(f"[red]sct monitor: {exc}[/]")
        return 2
    started = time.monotonic()
    try:
        _wait_for_bus(settings, console)
        with serving(settings, port) as server:
            console.print(
                f"Foxglove: open ws://127.0.0.1:{server.port} (Open connection, Foxglove "
                "WebSocket); docs/foxglove-layout.json is a layout for it. Ctrl-C stops."
            )
            assert server.bridge is not None
            while duration is None or time.monotonic() - started < duration:
                server.bridge.arrived.wait(0.5)
                server.pump()
    except KeyboardInterrupt:
        return 130
    return 0

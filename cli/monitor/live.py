"""``sct monitor``, live: the zenoh side of the dashboard, read-only.

:class:`LiveFeed` declares, on one session:

* ONE subscriber on ``sct/*/*`` (every event and control message of every agent, in the order
  each publisher sent them),
* a liveliness subscriber on ``sct/live/**`` with history (the processes already up are
  reported at once), and the monitor's own token ``sct/live/monitor/<id>``,
* and, every ``query_every`` seconds, a ``get`` of ``sct/*/state`` (no consolidation: every
  service answers), or of ``sct/<agent>/state`` when the monitor follows one agent. A reply is
  one page of a service's agents (services/state.py); while a reply names a ``next`` page, the
  pages after the smallest cursor named are asked for, at most :data:`PAGES_PER_S` a second
  (below the service's limit per peer), before the next round begins.

Zenoh's callbacks only append to buffers: samples to a bounded deque (when the render loop falls far
behind, the oldest are dropped and counted, so a flood never blocks zenoh's receive thread),
liveliness changes and state replies to a queue.  :meth:`LiveFeed.pump`, called by the render loop,
drains them into a :class:`~sensorimotor.cli.monitor.state.MonitorState` within a time budget.
:func:`run` redraws at a steady rate however fast events arrive, and stops on ``q`` (stdin in cbreak
mode when it is a terminal), Ctrl-C, or after ``duration`` seconds.  Nothing here fails when the
service goes away: its token's DELETE marks it gone, state queries go unanswered, and when it comes
back (the session reconnects to its endpoints) all resumes.

``sct monitor`` is a zenoh *client* of ``sct serve`` by default (see
:func:`sensorimotor.cli.monitor.monitor_settings`): a peer forwards what other peers (the adapters)
send it to its clients but not to other peers, so a peer monitor would see only the service's own
publications.  Zenoh refuses to open a client session while nothing listens, so :func:`open_bus`
retries once a second until the service is up.
"""

from __future__ import annotations

import contextlib
import queue
import time
import uuid
from collections import deque
from typing import Any

import zenoh
from rich.console import Console
from rich.live import Live

from sensorimotor.cli.monitor.keys import KeyReader
from sensorimotor.cli.monitor.render import dashboard
from sensorimotor.cli.monitor.state import MonitorState
from sensorimotor.services import protocol
from sensorimotor.services.bus import BusError, BusSettings, Declarations, open_session

BUFFER = 200_000
"""Samples held between two frames at most; older ones are dropped (and counted)."""
KEEP = 2_000
"""When the samples left after a frame's budget are more than this, only the newest
``KEEP`` are kept for the next frame: the screen shows the latest, never an old backlog
(the totals come from the service's state replies)."""
INTERRUPTED = 130


PAGES_PER_S = 4.0
"""Follow-up pages of the state reply asked for at most this often (the service answers a peer
five lists a second)."""


class LiveFeed(Declarations):
    """The monitor's subscriptions on ``session`` (see the module docstring)."""

    def __init__(
        self,
        session: zenoh.Session,
        *,
        query_every: float = 1.0,
        query_timeout: float = 0.8,
        buffer: int = BUFFER,
        monitor_id: str | None = None,
    ) -> None:
        self.session = session
        self.query_every = query_every
        self.query_timeout = query_timeout
        self.id = monitor_id or uuid.uuid4().hex[:8]
        self._samples: deque[tuple[str, bytes]] = deque(maxlen=buffer)
        self._other: queue.SimpleQueue[tuple[str, str, Any]] = queue.SimpleQueue()
        super().__init__()
        self._next_query = 0.0
        self._after: str | None = None
        """The cursor of the next page to ask for (None: no paging under way)."""
        self._round_cursors: list[str] = []
        self.dropped = 0

    def _open(self) -> None:
        s = self.session
        self._declared.append(s.liveliness().declare_token(protocol.live_key("monitor", self.id)))
        self._declared.append(s.declare_subscriber(protocol.key("*", "*"), self._on_sample))
        self._declared.append(
            s.liveliness().declare_subscriber(
                f"{protocol.ROOT}/live/**", self._on_liveliness, history=True
            )
        )

    # -- zenoh's threads: append only ------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        if len(self._samples) == self._samples.maxlen:
            self.dropped += 1  # only this subscriber's thread appends: the count is exact
        self._samples.append((str(sample.key_expr), sample.payload.to_bytes()))

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        self._other.put(("live", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def _on_reply(self, reply: zenoh.Reply) -> None:
        ok = reply.ok
        if ok is not None:
            self._other.put(("state", str(ok.key_expr), ok.payload.to_bytes()))

    # -- the render loop's side ------------------------------------------------------------
    def query(self, state: MonitorState, now: float, after: str | None = None) -> None:
        """Ask every service for its state (the page after ``after``; only the followed agent
        where there is one); the replies arrive on zenoh's thread."""
        if after is None:
            state.query_sent(now)
        self.session.get(
            protocol.key(state.focus or "*", "state"),
            self._on_reply,
            payload=None if after is None else protocol.encode({"after": after}),
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=self.query_timeout,
        )

    def _ask(self, state: MonitorState, now: float) -> None:
        """The next page where one is wanted, else a new round when it is due."""
        if self._round_cursors and now >= self._next_query - self.query_every + 1 / PAGES_PER_S:
            self._after = min(self._round_cursors)
            self._round_cursors = []
            self._next_query = now + self.query_every
            self.query(state, now, after=self._after)
        elif now >= self._next_query:
            self._after = None
            self._round_cursors = []
            self._next_query = now + self.query_every
            self.query(state, now)

    def pump(self, state: MonitorState, now: float, budget_s: float = 0.1) -> int:
        """Send the state query when it is due, then move what arrived into ``state``:
        samples for at most ``budget_s`` seconds, then every liveliness change and reply (a
        reply after the samples that came before it, so the totals merge right).  Returns the
        number of items handled."""
        self._ask(state, now)
        handled = 0
        deadline = time.monotonic() + budget_s
        samples = self._samples
        while samples:
            key_expr, payload = samples.popleft()
            state.ingest_message(key_expr, payload, now)
            handled += 1
            if handled % 256 == 0 and time.monotonic() > deadline:
                break
        behind = len(samples) - KEEP
        if behind > 0:  # more than the next frame can take: skip to the newest
            for _ in range(behind):
                samples.popleft()
            state.skip(behind, now)
        while True:
            try:
                what, key_expr, value = self._other.get_nowait()
            except queue.Empty:
                break
            handled += 1
            if what == "live":
                state.ingest_liveliness(key_expr, bool(value), now)
            else:
                try:
                    reply = protocol.decode(value)
                except protocol.ProtocolError as exc:
                    state.malformed += 1
                    state.last_error = f"{key_expr} reply: {exc}"
                    continue
                state.ingest_state(reply, now)
                after = reply.get("next")
                if isinstance(after, str) and state.focus is None:
                    self._round_cursors.append(after)
        state.dropped_here = self.dropped
        return handled


def run(
    session: zenoh.Session,
    state: MonitorState,
    console: Console,
    keys: KeyReader,
    *,
    refresh: float = 4.0,
    duration: float | None = None,
    screen: bool = False,
) -> int:
    """Redraw the dashboard ``refresh`` times a second until ``q``, Ctrl-C or ``duration``."""
    period = 1.0 / refresh
    started = time.monotonic()
    hint = "q quits" if keys.tty else "Ctrl-C quits"
    state.period_s = period
    with (
        LiveFeed(session) as feed,
        Live(console=console, auto_refresh=False, screen=screen, transient=False) as live,
    ):
        state.own_id = feed.id
        next_frame = started
        try:
            while True:
                now = time.monotonic()
                feed.pump(state, now, budget_s=period / 2)
                live.update(dashboard(state, now, keys=hint), refresh=True)
                state.frame_s = time.monotonic() - now
                if duration is not None and now - started >= duration:
                    return 0
                # a frame that took longer than its period drops the frames it overran:
                # the next one starts a quarter period after this one, with the latest state
                next_frame = max(next_frame + period, time.monotonic() + period / 4)
                key = keys.read(max(0.0, next_frame - time.monotonic()))
                if key is not None and key.lower() == "q":
                    return 0
        except KeyboardInterrupt:
            return INTERRUPTED


def open_bus(
    settings: BusSettings,
    stack: contextlib.ExitStack,
    console: Console,
    keys: KeyReader,
    give_up: float | None = None,
) -> zenoh.Session | None:
    """A session, retried once a second while a client finds nothing to connect to (zenoh
    refuses to open a client session then); None if the user quit or ``give_up`` (a
    monotonic time) passed first."""
    told = False
    while True:
        try:
            return stack.enter_context(open_session(settings))
        except BusError:
            if settings.mode != "client":
                raise
            if not told:
                where = ", ".join(settings.connect) or "the configured endpoints"
                console.print(f"[yellow]waiting for `sct serve` at {where} (q or Ctrl-C quits)[/]")
                told = True
        if give_up is not None and time.monotonic() >= give_up:
            return None
        key = keys.read(1.0)
        if key is not None and key.lower() == "q":
            return None


def main(
    settings: BusSettings,
    *,
    agent: str | None = None,
    refresh: float = 4.0,
    duration: float | None = None,
    screen: bool | None = None,
    console: Console | None = None,
) -> int:
    """``sct monitor`` on the bus described by ``settings``."""
    console = console or Console()
    where = ", ".join(settings.connect or settings.listen) or "in-process"
    if settings.zenoh_config is not None:
        where = str(settings.zenoh_config)
    source = f"live {settings.mode} {where}" + (f" · agent {agent}" if agent else "")
    state = MonitorState(agent=agent, source=source)
    give_up = None if duration is None else time.monotonic() + duration
    try:
        with KeyReader() as keys, contextlib.ExitStack() as stack:
            session = open_bus(settings, stack, console, keys, give_up)
            if session is None:
                return 0
            left = None if give_up is None else max(0.0, give_up - time.monotonic())
            full = console.is_terminal if screen is None else screen
            return run(session, state, console, keys, refresh=refresh, duration=left, screen=full)
    except KeyboardInterrupt:
        return INTERRUPTED

"""``sct monitor --log DB``: play a recorded log into the same screen as the live monitor.

The events are read in ``seq`` order and fed to a :class:`~cli.monitor.state.MonitorState` as
if they came off the bus, and folded into a fresh :class:`~sct_model.fold.Fold` (the service's
default settings) whose summaries stand in for the service's state replies, about once a
second.  On a terminal the log plays at ``rate`` events per second with keys: space pauses and
resumes, ``n`` plays one event, ``s`` one step (up to the next observation), ``+`` / ``-``
double or halve the rate, ``q`` quits; at the end of the log the final screen stays until
``q``.  With ``once`` (or when stdin or stdout is not a terminal) the whole log is read at
once, folded with the fast replay of :mod:`store.replay`, and the final screen is printed;
``svg`` also saves it as an SVG image (``Console.save_svg``, 120 columns).
"""

from __future__ import annotations

import io
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.live import Live

from sct_model.events import ObsEvent
from sct_model.fold import Fold, FoldError
from sensorimotor.cli.monitor.keys import KeyReader
from sensorimotor.cli.monitor.render import dashboard
from sensorimotor.cli.monitor.state import MonitorState, ReplayInfo
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import StoredEvent
from sensorimotor.store.replay import replay

KEYS = "space pause · n event · s step · +/- rate · q quits"
SUMMARY_EVERY_S = 1.0
SVG_WIDTH = 120


def fold_reply(fold: Fold, seq: int, where: str) -> dict[str, Any]:
    """A state reply, as the service would answer it, from a replayed fold."""
    return {
        "service": "replay",
        "stats": {"logged": seq, "received": seq},
        "last_seq": seq,
        "agents": [
            {**st.summary(), "paused": False, "running": not st.ended}
            for st in fold.agents.values()
        ],
        "log": where,
    }


def final_state(log: SqlLog, agent: str | None = None) -> MonitorState:
    """The state after the whole log (of one agent), read and folded at once."""
    state = MonitorState(agent=agent, source=f"log {log.where}")
    info = state.replay = ReplayInfo(where=log.where, last_seq=log.last_seq(), done=True)
    for stored in log.read(agent=agent):
        state.ingest_event(stored.event, 0.0)
        info.seq = stored.seq
    result = replay(log, agent=agent, progress=False)
    state.ingest_state(fold_reply(result.fold, result.last_seq, log.where), 0.0)
    return state


def save_svg(state: MonitorState, path: str | Path, now: float = 0.0) -> None:
    """Render ``state`` on a 120-column recording console and save it as SVG."""
    console = Console(record=True, width=SVG_WIDTH, file=io.StringIO(), force_terminal=True)
    console.print(dashboard(state, now, keys=""))
    console.save_svg(str(path), title="sct monitor")


class Player:
    """Plays a log into a state at a rate, one frame at a time (see the module docstring)."""

    def __init__(self, log: SqlLog, state: MonitorState, rate: float, agent: str | None) -> None:
        self.log = log
        self.state = state
        self.rate = rate
        self.fold = Fold()
        self.info = state.replay or ReplayInfo(where=log.where)
        state.replay = self.info
        self.info.last_seq = log.last_seq()
        self.info.rate = rate
        self._events: Iterator[StoredEvent] = iter(log.read(agent=agent))
        self._carry = 0.0
        self._summary_at: float | None = None

    def _next(self, now: float) -> StoredEvent | None:
        stored = next(self._events, None)
        if stored is None:
            self.info.done = True
            self.info.last_seq = max(self.info.last_seq, self.info.seq)
            return None
        try:
            self.fold.apply(stored.event)
        except FoldError as exc:
            self.state.malformed += 1
            self.state.last_error = f"seq {stored.seq}: {exc}"
        self.state.ingest_event(stored.event, now)
        self.info.seq = stored.seq
        return stored

    def play(self, now: float, period: float) -> int:
        """Play the events of one frame of ``period`` seconds (none while paused)."""
        if self.info.paused or self.info.done:
            return 0
        budget = self.rate * period + self._carry
        n = int(budget)
        self._carry = budget - n
        deadline = time.monotonic() + period
        played = 0
        while played < n and self._next(now) is not None:
            played += 1
            if played % 256 == 0 and time.monotonic() > deadline:
                self._carry = 0.0  # falling behind: play what fits, do not pile up
                break
        self.summarize(now)
        return played

    def step(self, now: float, until_obs: bool) -> None:
        """Play one event, or up to and including the next observation."""
        while (stored := self._next(now)) is not None:
            if not until_obs or isinstance(stored.event, ObsEvent):
                break
        self.summarize(now, force=True)

    def summarize(self, now: float, force: bool = False) -> None:
        due = self._summary_at is None or now - self._summary_at >= SUMMARY_EVERY_S
        if force or due or self.info.done:
            self._summary_at = now
            self.state.ingest_state(fold_reply(self.fold, self.info.seq, self.log.where), now)

    def key(self, key: str) -> bool:
        """Handle a key; False to quit."""
        if key in ("q", "Q"):
            return False
        if key in (" ", "p"):
            self.info.paused = not self.info.paused
        elif key in ("n", "s"):
            self.info.paused = True
            self.step(time.monotonic(), until_obs=key == "s")
        elif key in ("+", "="):
            self.rate *= 2
        elif key == "-":
            self.rate = max(1.0, self.rate / 2)
        self.info.rate = self.rate
        return True


def main(
    db: str,
    *,
    rate: float = 500.0,
    once: bool = False,
    agent: str | None = None,
    svg: str | Path | None = None,
    refresh: float = 4.0,
    console: Console | None = None,
) -> int:
    """``sct monitor --log DB`` (see the module docstring)."""
    if rate <= 0:
        raise ValueError(f"--rate {rate}; allowed: events per second > 0")
    console = console or Console()
    with SqlLog.open(db, create=False) as log, KeyReader() as keys:
        if once or svg is not None or not (keys.tty and console.is_terminal):
            state = final_state(log, agent)
            console.print(dashboard(state, 0.0, keys=""))
            if svg is not None:
                save_svg(state, svg)
            return 0
        state = MonitorState(agent=agent, source=f"log {log.where}")
        player = Player(log, state, rate, agent)
        period = 1.0 / refresh
        try:
            with Live(console=console, auto_refresh=False, screen=True) as live:
                while True:
                    now = time.monotonic()
                    player.play(now, period)
                    live.update(dashboard(state, now, keys=KEYS), refresh=True)
                    key = keys.read(max(0.0, period - (time.monotonic() - now)))
                    if key is not None and not player.key(key):
                        return 0
        except KeyboardInterrupt:
            return 0

"""``sct monitor --log DB``: play a recorded log into the same screen as the live monitor.

Like ``ros2 bag play``: the events are played in ``seq`` order at the pace they were recorded (each
event carries the wall-clock time of its commit, the log's ``at`` column), ``rate`` times as fast
(``--rate 10``: ten times, ``0.5``: half), from ``start_offset`` recorded seconds after the first
event, optionally in a ``loop``, and only the events of one run, agent or kinds
(:class:`~sensorimotor.cli.eventfilter.EventFilter`).  They are fed to a
:class:`~sensorimotor.cli.monitor.state.MonitorState` as if they came off the bus, and folded into a
fresh :class:`~sct_model.fold.Fold` (the service's default settings) whose summaries stand in for
the service's state replies, about once a second.  The kind filter chooses what the screen shows;
the fold always takes every event of the runs played, so its figures are the log's. A log written at
once (an import, an experiment) has no time between its events: it plays as if they were a
millisecond apart.  A pause of more than :data:`GAP_S` recorded seconds (the log idle between two
runs) is skipped over.

Keys on a terminal: space pauses and resumes, ``→`` / ``←`` (or ``]`` / ``[``) seek 10 s forward and
back, ``}`` / ``{`` 60 s, ``0`` to the start, ``e`` to the end; ``+`` / ``-`` (or ``↑`` / ``↓``)
double or halve the rate; ``n`` plays one event, ``s`` one step (up to the next observation); ``l``
turns looping on and off; ``q`` quits.  A seek that passes more than :data:`JUMP_EVENTS` events
(back, or far forward) folds the log up to there at once with the fast replay of
:mod:`sensorimotor.store.replay` and shows the last :data:`TAIL_EVENTS` of them, so it takes well
under a second on a log of a million events.  A rate the fold cannot keep up with skips frames in
the same way, never slowing the recorded time; the status line says which rate the playback reaches
where it falls short.  At the end of the log the playback ends and the final screen is printed (as
``ros2 bag play`` exits), unless it loops (``--loop``, ``l``) or is paused.  With ``once`` (or when
stdin or stdout is not a terminal) the whole log is read at once, folded with the fast replay of
:mod:`sensorimotor.store.replay`, and the final screen is printed; ``svg`` also saves it as an SVG
image.
"""

from __future__ import annotations

import bisect
import io
import time
from array import array
from collections import deque
from collections.abc import Iterator
from itertools import pairwise
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.live import Live
from sqlalchemy import bindparam, text

from sct_model.events import ObsEvent
from sct_model.fold import Fold, FoldError
from sensorimotor.cli.eventfilter import EventFilter, require_streams
from sensorimotor.cli.monitor.keys import KeyReader
from sensorimotor.cli.monitor.render import dashboard
from sensorimotor.cli.monitor.state import MonitorState, ReplayInfo
from sensorimotor.store.archive import archived_rows, archived_through, covering
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import StoredEvent
from sensorimotor.store.replay import replay

KEYS = "space pause · ←/→ seek 10 s · +/- rate · n event · s step · l loop · q quits"
SUMMARY_EVERY_S = 1.0
SVG_WIDTH = 120
SEEK_S = 10.0
SEEK_LONG_S = 60.0
GAP_S = 10.0
JUMP_EVENTS = 2000
"""More events than this between the screen and where it is to be: fold them at once."""
TAIL_EVENTS = 500
"""After such a jump, the screen is built from this many events before the target."""
PACE_WINDOW_S = 3.0
"""The wall-clock seconds over which the rate a playback reaches is measured."""
"""A longer pause between two recorded events is skipped over in playback."""
UNTIMED_S = 0.001
"""The time between two events of a log written at once (no time span)."""
INTERRUPTED = 130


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


def describe(wanted: EventFilter) -> str:
    """The filters in words: "run r1, agent a, kinds obs,reward" ("" for none)."""
    parts = []
    if wanted.run is not None:
        parts.append(f"run {wanted.run}")
    if wanted.agent is not None:
        parts.append(f"agent {wanted.agent}")
    if wanted.kinds is not None:
        parts.append(f"kinds {','.join(sorted(wanted.kinds))}")
    return ", ".join(parts)


def final_state(
    log: SqlLog, agent: str | None = None, wanted: EventFilter | None = None
) -> MonitorState:
    """The state after the whole log (of one run / agent / kinds), read and folded at once."""
    wanted = wanted or EventFilter(agent=agent)
    state = MonitorState(agent=wanted.agent, source=f"log {log.where}")
    info = state.replay = ReplayInfo(
        where=log.where, last_seq=log.last_seq(), done=True, filters=describe(wanted)
    )
    for stored in log.read(run=wanted.run, agent=wanted.agent):
        if wanted(stored.event):
            state.ingest_event(stored.event, 0.0)
        info.seq = stored.seq
    result = replay(log, run=wanted.run, agent=wanted.agent, progress=False)
    state.ingest_state(fold_reply(result.fold, result.last_seq, log.where), 0.0)
    return state


def save_svg(
    state: MonitorState,
    path: str | Path,
    now: float = 0.0,
    width: int = SVG_WIDTH,
    height: int | None = None,
) -> None:
    """Render ``state`` on a recording console ``width`` columns wide (and ``height`` rows:
    the screen laid out for that terminal; None: as high as it needs) and save it as SVG."""
    console = Console(
        record=True, width=width, height=height or 25, file=io.StringIO(), force_terminal=True
    )
    console.print(dashboard(state, now, keys="", height=height))
    console.save_svg(str(path), title="sct monitor")


def load_times(log: SqlLog, run: str | None, agent: str | None) -> tuple[array[int], array[int]]:
    """The seq and the commit time (unix ms) of every event of the chosen streams."""
    seqs: array[int] = array("q")
    ats: array[int] = array("q")
    live: list[Any] = []
    with log.read_tx() as conn:
        streams = log.select_streams(conn, run, agent)
        if streams == []:
            return seqs, ats
        through = archived_through(conn)  # the events up to it are in the archive
        found = covering(log, conn, 0, through)
        sql = "SELECT seq, at FROM sct_events WHERE seq > :through"
        if streams is not None:
            sql += " AND stream IN :streams"
        stmt = text(sql + " ORDER BY seq")
        params: dict[str, Any] = {"through": through}
        if streams is not None:
            stmt = stmt.bindparams(bindparam("streams", expanding=True))
            params["streams"] = streams
        live = list(conn.execute(stmt, params))
    for rows in archived_rows(log, 0, through, streams=streams, found=found):
        seqs.extend(rows["seq"].tolist())
        ats.extend(rows["at"].tolist())
    for seq, at in live:
        seqs.append(int(seq))
        ats.append(int(at))
    return seqs, ats


def playback_times(ats: array[int]) -> list[float]:
    """Seconds from the first event to each, as played: the recorded times, a log without a
    time span spread a millisecond apart, pauses longer than GAP_S shortened to GAP_S."""
    if not ats:
        return []
    if ats[-1] == ats[0]:
        return [k * UNTIMED_S for k in range(len(ats))]
    out = [0.0]
    for prev, at in pairwise(ats):
        out.append(out[-1] + min(GAP_S, max(0, at - prev) / 1000.0))
    return out


class Player:
    """Plays a log into a state at a multiple of its recorded pace, one frame at a time
    (see the module docstring); ``now`` is the playback clock, in recorded seconds."""

    def __init__(
        self,
        log: SqlLog,
        state: MonitorState,
        rate: float = 1.0,
        agent: str | None = None,
        *,
        wanted: EventFilter | None = None,
        start_offset: float = 0.0,
        loop: bool = False,
    ) -> None:
        self.log = log
        self.wanted = wanted or EventFilter(agent=agent)
        self.rate = rate
        self.seqs, ats = load_times(log, self.wanted.run, self.wanted.agent)
        self.times = playback_times(ats)
        self.span = self.times[-1] if self.times else 0.0
        self.loops = 0
        self.behind = False
        self.jumps = 0
        """How many times the playback folded ahead at once (seeks and skipped frames)."""
        self.finished = False
        """The playback reached the end, not looping and not paused: it is over."""
        self._pace: deque[tuple[float, float]] = deque()
        self.state = state
        self.info = ReplayInfo(where=log.where)
        self._fresh(state)
        self.info.loop = loop
        self.info.filters = describe(self.wanted)
        if start_offset > 0:
            self.seek(start_offset)

    def _fresh(self, state: MonitorState | None = None) -> None:
        """Start again from the first event: a new fold and a new screen state."""
        if state is not None:
            self.state = state
        else:
            self.state.reset()
        info = self.info
        self.state.replay = info
        info.seq, info.done = 0, not self.seqs
        info.last_seq = self.seqs[-1] if self.seqs else self.log.last_seq()
        info.rate, info.span_s = self.rate, self.span
        info.elapsed_s = 0.0
        self.fold = Fold()
        self.index = 0
        """How many of the events have been played."""
        self.now = 0.0
        self._events: Iterator[StoredEvent] | None = None
        self._summary_at: float | None = None

    # -- playing ----------------------------------------------------------------------------
    def _next(self) -> StoredEvent | None:
        if self.index >= len(self.seqs):
            self._at_end()
            return None
        if self._events is None:
            since = self.seqs[self.index] - 1
            self._events = iter(
                self.log.read(since=since, run=self.wanted.run, agent=self.wanted.agent)
            )
        stored = next(self._events, None)
        if stored is None:  # the log changed under us: what was indexed is all there is
            self.index = len(self.seqs)
            self._at_end()
            return None
        try:
            self.fold.apply(stored.event)
        except FoldError as exc:
            self.state.malformed += 1
            self.state.last_error = f"seq {stored.seq}: {exc}"
        t = self.times[self.index]
        if self.wanted(stored.event):
            self.state.ingest_event(stored.event, t)
        self.index += 1
        self.info.seq = stored.seq
        self.info.elapsed_s = t
        return stored

    def _at_end(self) -> None:
        self.info.done = True
        self.info.elapsed_s = self.span
        self.summarize(force=True)

    def advance(self, wall_s: float, budget_s: float | None = None) -> int:
        """Move the playback clock on by ``wall_s`` wall-clock seconds (times the rate) and
        play the events now due, for at most ``budget_s`` seconds; where more are due than a
        frame can play (:data:`JUMP_EVENTS`), fold them at once and skip the frames between
        (the recorded time keeps its pace).  None while paused or at the end (then, looping,
        it starts again; else the playback is :attr:`finished`)."""
        info = self.info
        if info.paused:
            self._pace.clear()
            return 0
        if info.done:
            if not info.loop or not self.seqs:
                self.finished = True
                return 0
            self.loops += 1
            self._fresh()
        self.now = min(self.span, self.now + wall_s * self.rate)
        due = bisect.bisect_right(self.times, self.now)
        deadline = None if budget_s is None else time.monotonic() + budget_s
        played = 0
        self.behind = False
        if due - self.index > JUMP_EVENTS:
            played = due - self.index
            self._jump(due)
        while self.index < due:
            self._next()
            played += 1
            if deadline is not None and played % 128 == 0 and time.monotonic() > deadline:
                self.behind = True  # the rest is played (or jumped over) next frame
                break
        if self.index >= len(self.seqs) and not info.done:
            self._at_end()
        self._measure_pace()
        self.summarize()
        return played

    def _measure_pace(self) -> None:
        """The rate the playback reaches over the last PACE_WINDOW_S seconds, shown where it
        falls short of the one asked for."""
        wall = time.monotonic()
        self._pace.append((wall, self.info.elapsed_s or 0.0))
        while len(self._pace) > 2 and wall - self._pace[0][0] > PACE_WINDOW_S:
            self._pace.popleft()
        (w0, e0), (w1, e1) = self._pace[0], self._pace[-1]
        reached = (e1 - e0) / (w1 - w0) if w1 - w0 >= 1.0 else None
        short = reached is not None and reached < 0.8 * self.rate and not self.info.done
        self.info.reached = reached if short else None

    def _jump(self, index: int) -> None:
        """Stand just after the first ``index`` events at once: the fold from the fast replay
        of the log up to there, the screen from its last TAIL_EVENTS events and that fold."""
        if index <= 0:
            self._fresh()
            return
        paused, loop, now = self.info.paused, self.info.loop, self.now
        self._fresh()
        self.info.paused, self.info.loop, self.now = paused, loop, now
        seq = self.seqs[index - 1]
        wanted = self.wanted
        result = replay(self.log, upto=seq, run=wanted.run, agent=wanted.agent, progress=False)
        self.fold = result.fold
        first = max(0, index - TAIL_EVENTS)
        at = first
        for stored in self.log.read(self.seqs[first] - 1, seq, run=wanted.run, agent=wanted.agent):
            if wanted(stored.event):
                self.state.ingest_event(stored.event, self.times[min(at, index - 1)])
            at += 1
        self.index = index
        self.info.seq = seq
        self.info.elapsed_s = self.times[index - 1]
        self.jumps += 1
        self.summarize(force=True)

    def seek(self, seconds: float) -> None:
        """Go to ``seconds`` of recorded time from the first event (clamped to the log);
        going back, or far forward, folds at once (:meth:`_jump`)."""
        target = max(0.0, min(self.span, seconds))
        wanted = bisect.bisect_right(self.times, target)
        back = target < self.now or self.info.done
        if (back and wanted > JUMP_EVENTS) or (not back and wanted - self.index > JUMP_EVENTS):
            self._jump(wanted)
        elif back:
            paused, loop = self.info.paused, self.info.loop
            self._fresh()
            self.info.paused, self.info.loop = paused, loop
        while self.index < wanted and self._next() is not None:
            pass
        self.now = target
        self._pace.clear()
        if self.index >= len(self.seqs):
            self._at_end()
        else:
            self.info.elapsed_s = target
        self.summarize(force=True)

    def step(self, until_obs: bool) -> None:
        """Play one event, or up to and including the next observation."""
        while (stored := self._next()) is not None:
            self.now = max(self.now, self.info.elapsed_s or 0.0)
            if not until_obs or isinstance(stored.event, ObsEvent):
                break
        self.summarize(force=True)

    def summarize(self, force: bool = False) -> None:
        wall = time.monotonic()
        due = self._summary_at is None or wall - self._summary_at >= SUMMARY_EVERY_S
        if force or due:
            self._summary_at = wall
            reply = fold_reply(self.fold, self.info.seq, self.log.where)
            self.state.ingest_state(reply, self.now)

    def key(self, key: str) -> bool:
        """Handle a key; False to quit."""
        info = self.info
        if key in ("q", "Q"):
            return False
        if key in (" ", "p"):
            info.paused = not info.paused
        elif key in ("n", "s"):
            info.paused = True
            self.step(until_obs=key == "s")
        elif key in ("+", "=", "up"):
            self.rate = min(1e6, self.rate * 2)
        elif key in ("-", "down"):
            self.rate = max(1 / 64, self.rate / 2)
        elif key in ("right", "]"):
            self.seek(self.now + SEEK_S)
        elif key in ("left", "["):
            self.seek(self.now - SEEK_S)
        elif key == "}":
            self.seek(self.now + SEEK_LONG_S)
        elif key == "{":
            self.seek(self.now - SEEK_LONG_S)
        elif key in ("0", "home"):
            self.seek(0.0)
        elif key in ("e", "end"):
            self.seek(self.span)
        elif key == "l":
            info.loop = not info.loop
        info.rate = self.rate
        return True


def main(
    db: str,
    *,
    rate: float = 1.0,
    once: bool = False,
    agent: str | None = None,
    wanted: EventFilter | None = None,
    start_offset: float = 0.0,
    loop: bool = False,
    svg: str | Path | None = None,
    refresh: float = 4.0,
    console: Console | None = None,
) -> int:
    """``sct monitor --log DB`` (see the module docstring)."""
    if rate <= 0:
        raise ValueError(f"--rate {rate}; allowed: a multiple of the recorded time > 0")
    if start_offset < 0:
        raise ValueError(f"--start-offset {start_offset}; allowed: seconds >= 0")
    wanted = wanted or EventFilter(agent=agent)
    console = console or Console()
    try:
        with SqlLog.open(db, create=False, readonly=True) as log, KeyReader() as keys:
            require_streams(log, wanted.run, wanted.agent)
            if once or svg is not None or not (keys.tty and console.is_terminal):
                state = final_state(log, wanted=wanted)
                console.print(dashboard(state, 0.0, keys="", height=None))
                if svg is not None:
                    save_svg(state, svg)
                return 0
            source = f"log {log.where}"
            player = Player(
                log,
                MonitorState(agent=wanted.agent, source=source),
                rate,
                wanted=wanted,
                start_offset=start_offset,
                loop=loop,
            )
            if _play(player, console, keys, 1.0 / refresh):  # the end: the final screen stays
                player.info.keys = ""
                console.print(dashboard(player.state, player.now, keys="", height=None))
            return 0
    except KeyboardInterrupt:
        return INTERRUPTED


def _play(player: Player, console: Console, keys: KeyReader, period: float) -> bool:
    """Play until ``q`` (False) or the end of the log (True)."""
    with Live(console=console, auto_refresh=False, screen=True) as live:
        last = time.monotonic()
        while True:
            now = time.monotonic()
            player.advance(now - last, budget_s=period / 2)
            if player.finished:
                return True
            last = now
            player.state.period_s = period
            player.info.keys = KEYS
            live.update(dashboard(player.state, player.now, keys=""), refresh=True)
            player.state.frame_s = time.monotonic() - now
            key = keys.read(max(0.0, period - (time.monotonic() - now)))
            if key is not None and not player.key(key):
                return False

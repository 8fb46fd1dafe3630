"""Rich renderables of a :class:`~sensorimotor.cli.monitor.state.MonitorState`: no I/O, no clock.

:func:`dashboard` is the whole screen: a header, the health panel (services, adapters,
observers and monitors by their liveliness tokens; the service's log size and counters; the
message rate the monitor sees) and one panel per agent (or, with more agents than fit, one
table row each).  See docs/monitor.md for what each panel shows.

The screen fits the terminal it is drawn on, whatever its size: it is laid out when rich
renders it, for the width and height it is given.  Every line is built here to that width
(a line never wraps: what does not fit is cut with an ellipsis), pieces reflow onto more lines
when there is room, tables drop their least needed columns first, and when the height runs
out the least needed parts of a panel fold away (sparklines, then the last steps, then the
streaks) before its key figures do.  From about 110 columns an agent's panel has two columns
(the run on the left, its SMCs and belief on the right); below that, one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from rich.console import Console, ConsoleOptions, RenderableType, RenderResult
from rich.panel import Panel
from rich.text import Text

from sensorimotor.cli.monitor.lines import (
    BAR_WIDTH,
    Part,
    bar,
    binned,
    box,
    clip,
    first_rest,
    fit,
    labelled,
    labelled_pack,
    sparkline,
    text_table,
)
from sensorimotor.cli.monitor.state import ROWS, AgentView, MonitorState, Peer

__all__ = ["AUTO", "NO_EVIDENCE", "Dashboard", "bar", "binned", "dashboard", "sparkline"]

RECENT_ROWS = 8
"""Rows of the last-steps table at the usual sizes (more on a tall terminal)."""
TWO_COLUMNS = 104
"""Inner width of an agent panel from which it has two columns."""
AUTO = -1
"""``height`` of :func:`dashboard`: the height rich gives it, or the console's."""
NO_EVIDENCE = "no evidence yet"
"""What the belief shows while no object predicts the steps (a uniform belief)."""


# -- small pieces -----------------------------------------------------------------------------
def most_believed(values: dict[str, float]) -> str | None:
    """The object with the largest belief; None when there is none or a tie at the top."""
    ranked = sorted(values.items(), key=lambda item: item[1], reverse=True)
    if not ranked or (len(ranked) > 1 and ranked[0][1] == ranked[1][1]):
        return None
    return ranked[0][0]


def no_evidence(values: dict[str, float]) -> bool:
    """True for a belief that is the same for every object: no object has predicted any of
    the steps yet (the model's belief is uniform then), so it says nothing."""
    return len(values) > 1 and max(values.values()) - min(values.values()) < 1e-9


def age(seconds: float) -> str:
    s = max(0, int(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def rate(value: float | None, unit: str) -> str:
    return "–" if value is None else f"{value:,.0f} {unit}".rstrip()


def _peer(peer: Peer, now: float) -> Text:
    if peer.alive:
        return Text.assemble(("● ", "green"), (peer.id, "bold"))
    return Text.assemble(("○ ", "red"), (peer.id, "dim"), (f" gone {age(now - peer.since)}", "dim"))


# -- fitting parts into a height --------------------------------------------------------------
# -- health -----------------------------------------------------------------------------------
def _service_pieces(state: MonitorState, ident: str, now: float) -> list[Text | str]:
    peer = state.peers.get(("service", ident))
    view = state.services.get(ident)
    pieces: list[Text | str] = []
    pieces.append(_peer(peer, now) if peer is not None else Text.assemble(("● ", "green"), ident))
    if view is None or view.replied_at is None:
        return pieces
    if not state.service_answering(ident, now):
        pieces.append(Text(f"no state reply for {age(now - view.replied_at)}", "yellow"))
        return pieces
    stats = view.stats
    up = stats.get("uptime_s")
    if isinstance(up, int | float):
        pieces.append(f"up {age(float(up))}")
    logged = "" if view.logged_per_s is None else f" (+{view.logged_per_s:,.0f}/s)"
    pieces.append(f"log {view.last_seq:,} events{logged}")
    rejected = view.rejected
    pieces.append(f"received {int(stats.get('received', 0)):,}")
    pieces.append(Text(f"rejected {rejected:,}", "red" if rejected else ""))
    pieces.append(f"duplicates {int(stats.get('duplicates', 0)):,}")
    pieces.append(f"retries {int(stats.get('retries', 0)):,}")
    return pieces


def _replay_pieces(state: MonitorState) -> list[Text | str]:
    r = state.replay
    assert r is not None
    status = "end of log" if r.done else ("paused" if r.paused else "playing")
    pieces: list[Text | str] = [r.where, f"seq {r.seq:,} of {r.last_seq:,}", Text(status, "bold")]
    if r.elapsed_s is not None and r.span_s is not None:
        pieces.append(f"at {clock(r.elapsed_s)} of {clock(r.span_s)}")
    if r.rate is not None and not r.done:
        pieces.append(f"{r.rate:g}× recorded time")
        if r.reached is not None:
            pieces.append(Text(f"reaching {r.reached:.3g}×", "yellow"))
    if r.loop:
        pieces.append("looping")
    if r.filters:
        pieces.append(f"only {r.filters}")
    return pieces


def clock(seconds: float) -> str:
    s = max(0, int(seconds))
    return (
        f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"
    )


def health_lines(state: MonitorState, now: float, width: int, rows: int | None) -> list[Text]:
    """The health panel's lines, ``width`` wide, folded into ``rows`` lines."""
    parts: list[Part] = []
    if state.replay is not None:
        parts.append(Part(0, labelled_pack("log", _replay_pieces(state), width, 8)))
        if state.malformed:
            refused = Text(f"{state.malformed:,} events the fold refused", "red")
            parts.append(Part(1, labelled("refused", refused, width, 8)))
        if state.replay.keys:
            parts.append(Part(2, labelled_pack("keys", state.replay.keys.split(" · "), width, 8)))
    else:
        services = state.service_ids()
        if not services:
            waiting = "no service seen yet" if state.queries else "waiting for the bus"
            line = Text(f"○ {waiting}: is `sct serve` running?", "yellow")
            parts.append(Part(0, labelled("service", line, width, 9)))
        for ident in services:
            lines = labelled_pack("service", _service_pieces(state, ident, now), width, 9)
            parts.extend(first_rest(lines, 0, 2))
        roles = (("adapter", "adapters"), ("observer", "observers"), ("monitor", "monitors"))
        per_role = [
            Part(
                2,
                labelled_pack(
                    title,
                    [_peer(p, now) for p in state.live_peers(role)] or [Text("none", "dim")],
                    width,
                    9,
                ),
                keep=1,
            )
            for role, title in roles
            if state.live_peers(role) or role == "adapter"
        ]
        together: list[Text | str] = []
        for role, title in roles:
            peers = state.live_peers(role)
            if peers:
                together.append(
                    Text(f"{title} ", "dim") + Text("  ").join(_peer(p, now) for p in peers)
                )
        if rows is not None and rows <= 3:
            parts.append(
                Part(
                    2,
                    labelled_pack("peers", together or [Text("no adapter", "dim")], width, 9),
                    keep=1,
                )
            )
        else:
            parts.extend(per_role)
        bus: list[Text | str] = [
            f"{rate(state.bus_rate.per_second(now), 'msg/s')} in",
            f"{state.messages:,} messages",
            Text(f"malformed {state.malformed:,}", "red" if state.malformed else ""),
        ]
        if state.dropped_here:
            bus.append(Text(f"dropped here {state.dropped_here:,}", "red"))
        parts.append(Part(1, labelled_pack("bus", bus, width, 9), keep=1))
    if state.last_error:
        parts.append(Part(3, [clip(Text(state.last_error, "dim red"), width)]))
    return fit(parts, rows)


def health(state: MonitorState, now: float, width: int = 120, rows: int | None = None) -> Panel:
    """Services, other processes and the bus as the monitor sees them (or the replay)."""
    title = Text("replay" if state.replay is not None else "health")
    style = "blue"
    return box(title, health_lines(state, now, width - 4, rows), width, style)


# -- one agent --------------------------------------------------------------------------------
def _title(view: AgentView) -> Text:
    parts = [("agent ", ""), (view.agent, "bold cyan")]
    if view.run:
        parts += [("  run ", "dim"), (view.run, "")]
    if view.world:
        parts += [("  world ", "dim"), (view.world, "")]
    parts += [("  phase ", "dim"), (view.phase or "–", "bold")]
    parts += [("  strategy ", "dim"), (view.strategy or "–", "bold")]
    if view.owner:
        parts += [("  owner ", "dim"), (view.owner, "")]
    if view.paused:
        parts.append(("  PAUSED", "bold yellow"))
    if view.ended:
        parts.append(("  ended", "bold magenta"))
    return Text.assemble(*parts)


def progress_parts(view: AgentView, now: float, width: int) -> list[Part]:
    """Step, rates, totals, streaks, the observation now and the sparklines."""
    where = f"t={view.t}" + (f" of episode {view.episode}" if view.episode else "")
    step: list[Text | str] = [
        f"{view.steps:,} ({where})",
        rate(view.step_rate.per_second(now), "steps/s"),
    ]
    if view.last_event_at is not None and now - view.last_event_at > 2:
        step.append(Text(f"idle {age(now - view.last_event_at)}", "yellow"))
    parts = [Part(0, labelled_pack("step", step, width), keep=1)]
    feedback: list[Text | str] = [
        Text.assemble(
            "rewards ",
            (f"{view.rewards:,}", "bold green"),
            "  penalties ",
            (f"{view.penalties:,}", "bold red"),
        )
    ]
    parts.append(Part(0, labelled_pack("feedback", feedback, width)))
    recent = view.recent_rate()
    if recent is not None:
        line = Text.assemble(
            (f"{recent[0]:.1f}", "green"),
            (" rewards · ", ""),
            (f"{recent[1]:.1f}", "red"),
            (" penalties /100 steps", ""),
            (f" (last {min(ROWS, len(view.rows))})", "dim"),
        )
        parts.append(Part(3, labelled("recent", line, width)))
    best = view.streaks.best
    streaks = ", ".join(f"{label} {n}" for label, n in sorted(best.items())) or "–"
    parts.append(
        Part(
            3,
            labelled_pack(
                "streak", [f"now {view.streaks.current}", f"longest per object: {streaks}"], width
            ),
        )
    )
    if view.modes:
        modes = [f"{m} {n:,}" for m, n in sorted(view.modes.items())]
        parts.append(Part(5, labelled_pack("modes", modes, width)))
    now_line = Text.assemble(
        ("s(t) ", "dim"),
        (view.labels.sensor(view.s) or "–", "bold"),
        ("  object in front ", "dim"),
        (view.object or "none", "bold magenta"),
    )
    parts.append(Part(1, labelled("now", now_line, width)))
    spark = max(8, min(width - 11, 120))
    rows_ = [r for r in view.recent(ROWS) if r.a is not None]
    if rows_:
        parts.append(
            Part(
                6,
                [
                    *labelled(
                        "rewards",
                        Text(
                            sparkline(binned([r.rewarded for r in rows_], spark), top=1.0), "green"
                        ),
                        width,
                    ),
                    *labelled(
                        "penalties",
                        Text(
                            sparkline(binned([r.penalized for r in rows_], spark), top=1.0), "red"
                        ),
                        width,
                    ),
                ],
            )
        )
    traces = [
        labelled(f"belief h={h}", Text(sparkline(list(trace)[-spark:], top=1.0), "magenta"), width)[
            0
        ]
        for h, trace in sorted(view.belief_trace.items())
        if len(trace) > 1
    ]
    if traces:
        parts.append(Part(7, traces))
    return parts


def recent_lines(view: AgentView, width: int, n: int = RECENT_ROWS) -> list[Text]:
    """The last steps: a(t) with its mode, the s(t+1) it gave, the feedback, the object."""
    rows: list[list[Text | str]] = []
    for row in view.recent(n):
        fb = Text("+1", "bold green") if row.rewarded else Text("")
        if row.penalized:
            fb = Text("-1", "bold red") if not row.rewarded else Text("±", "bold yellow")
        rows.append(
            [
                str(row.t),
                view.labels.action(row.a),
                row.mode or "",
                view.labels.sensor(row.s_next),
                fb,
                row.object or "",
            ]
        )
    if not rows:
        return []
    return text_table(
        ("t", "action a(t)", "mode", "s(t+1)", "fb", "object"),
        rows,
        width,
        right=(0,),
        min_width=8,
        plan=(("shrink", 1), ("shrink", 3), ("drop", 2), ("drop", 5), ("shrink", 2)),
    )


def smc_lines(view: AgentView, width: int) -> list[Text]:
    """SMCs per history length: distinct (c^h, a, s) seen, contexts, share of the possible,
    and the SMCs counted with each object in front."""
    objects = view.object_smcs()
    rows: list[list[Text | str]] = []
    for h, figures in view.histories_table().items():
        possible = figures.get("possible_smcs", 0)
        smcs = figures.get("smcs", 0)
        rows.append(
            [
                str(h),
                f"{smcs:,}",
                f"{figures.get('contexts', 0):,}",
                f"{smcs / possible:.3%}" if possible else "–",
                *(f"{objects[label].get(h, 0):,}" for label in objects),
            ]
        )
    if not rows:
        return []
    headers = ("h", "SMCs", "contexts", "of possible", *objects)
    n = len(headers)
    return [
        clip(Text("SMCs per history length h", "bold"), width),
        *text_table(
            headers,
            rows,
            width,
            right=range(n),
            plan=[("drop", i) for i in (*range(n - 1, 3, -1), 2, 3)],
        ),
    ]


def belief_lines(view: AgentView, width: int, compact: bool = False) -> list[Text]:
    """Fig. 5: the belief in each object per history length, the object in front marked.
    Wide: a bar per object; narrow: every object of a history length on one line."""
    belief = view.belief()
    if not belief:
        return []
    out = [clip(Text("belief per object (Fig. 5; ◀ in front)", "bold"), width)]
    labels = max((len(label) for values in belief.values() for label in values), default=3)
    wide = not compact and width >= labels + BAR_WIDTH + 16
    for h, values in belief.items():
        if no_evidence(values):
            out.append(
                clip(
                    Text.assemble(
                        (f"SMC{h} ", "dim"),
                        (NO_EVIDENCE, "dim italic"),
                        (" (no object predicts these steps)", "dim"),
                    ),
                    width,
                )
            )
            continue
        top = most_believed(values)
        ranked = sorted(values.items())
        if wide:
            for k, (label, p) in enumerate(ranked):
                truth = label == view.object
                style = "green" if truth and label == top else ("magenta" if truth else "cyan")
                out.append(
                    clip(
                        Text.assemble(
                            ((f"SMC{h}" if k == 0 else "").ljust(5), "dim"),
                            " ",
                            (label.ljust(labels), "bold" if label == top else ""),
                            " ",
                            (bar(p), style),
                            f" {p:.2f}",
                            (" ◀" if truth else "", "magenta"),
                        ),
                        width,
                    )
                )
            continue
        size = max(3, min(BAR_WIDTH, (width - 6) // max(1, len(ranked)) - labels - 10))
        pieces = [Text(f"SMC{h} ", "dim")]
        for label, p in ranked:
            truth = label == view.object
            pieces.append(
                Text.assemble(
                    (label, "bold" if label == top else ""),
                    " ",
                    (bar(p, size), "magenta" if truth else "cyan"),
                    f" {p:.2f}",
                    (" ◀" if truth else "  ", "magenta"),
                )
            )
        out.append(clip(Text(" ").join(pieces), width))
    return out


def agent_panel(view: AgentView, now: float, width: int = 120, rows: int | None = None) -> Panel:
    """One agent in a panel ``width`` wide and at most ``rows`` + 2 high (None: as high as
    its parts are)."""
    inner = width - 4
    recent_n = RECENT_ROWS if rows is None else max(RECENT_ROWS, min(30, rows - 14))
    if view.summary is None:
        right = [Part(1, [clip(Text("no state reply for this run yet", "dim"), inner)])]
    else:
        right = []
    if inner >= TWO_COLUMNS:
        right_w = min(60, int(inner * 0.42))
        left_w = inner - right_w - 2
        left = progress_parts(view, now, left_w)
        recent = recent_lines(view, left_w, recent_n)
        if recent:
            left.insert(
                len(left) - sum(p.rank >= 6 for p in left),
                Part(4, [Text(""), *recent], keep=4, top=2),
            )
        if view.summary is not None:
            right = [
                Part(1, smc_lines(view, right_w)),
                Part(1, [Text(""), *belief_lines(view, right_w)]),
            ]
        l_lines, r_lines = fit(left, rows), fit(right, rows)
        height = max(len(l_lines), len(r_lines))
        lines = []
        for k in range(height):
            a = l_lines[k] if k < len(l_lines) else Text("")
            b = r_lines[k] if k < len(r_lines) else Text("")
            lines.append(a + Text(" " * (left_w - a.cell_len + 2)) + b)
        return box(_title(view), lines, width, "cyan")
    parts = progress_parts(view, now, inner)
    if view.summary is not None:
        tight = rows is not None and rows < 20
        parts.insert(2, Part(1, belief_lines(view, inner, compact=tight)[1:]))
        parts.insert(3, Part(2, smc_lines(view, inner)[1:]))
    else:
        parts[2:2] = right
    recent = recent_lines(view, inner, recent_n)
    if recent:
        parts.append(Part(4, recent, keep=3, top=1))
    return box(_title(view), fit(parts, rows), width, "cyan")


def agents_lines(
    views: Sequence[AgentView], now: float, width: int, rows: int | None
) -> list[Text]:
    """One row per agent, when there are too many for a panel each (the columns that fit)."""
    table = []
    for v in views:
        hs = v.histories_table()
        smcs = " ".join(f"{f.get('smcs', 0):,}" for f in hs.values())
        belief = v.belief()
        guess = ""
        if belief:
            top = belief[max(belief)]
            label = most_believed(top)
            guess = (
                NO_EVIDENCE
                if no_evidence(top)
                else ("–" if label is None else f"{label} {top[label]:.2f}")
            )
        table.append(
            [
                v.agent,
                f"{v.steps:,}",
                f"{v.rewards:,}",
                f"{v.penalties:,}",
                str(v.streaks.longest),
                guess,
                rate(v.step_rate.per_second(now), ""),
                v.phase or "–",
                v.run or "",
                v.strategy or "–",
                v.world or "",
                smcs,
            ]
        )
    headers = (
        "agent",
        "steps",
        "rewards",
        "penalties",
        "streak",
        "belief",
        "steps/s",
        "phase",
        "run",
        "strategy",
        "world",
        "SMCs (h)",
    )
    plan = [("shrink", 8), *(("drop", i) for i in (11, 10, 9, 8, 7, 6, 5)), ("shrink", 0)]
    lines = text_table(headers, table, width, right=(1, 2, 3, 4, 6), plan=plan, min_width=6)
    if rows is not None and len(lines) > rows:
        more = len(lines) - rows + 1
        lines = [
            *lines[: rows - 1],
            clip(Text(f"… {more} more agents (--agent ID shows one)", "dim"), width),
        ]
    return lines


# -- the screen -------------------------------------------------------------------------------
def header(state: MonitorState, now: float, n_agents: int, keys: str, width: int) -> Text:
    pieces: list[tuple[str, str]] = [
        ("sct monitor", "bold"),
        ("  " + state.source if state.source else "", "dim"),
        (f"  {n_agents} agent{'s' if n_agents != 1 else ''}", ""),
    ]
    lag = state.lag_note(now)
    if lag:
        pieces.append((f"  {lag}", "bold yellow"))
    line = Text.assemble(*pieces)
    hint = Text(f"  ({keys})", "dim") if keys else Text("")
    if line.cell_len + hint.cell_len <= width:
        line += hint
    return clip(line, width)


@dataclass
class Dashboard:
    """The whole screen, laid out for the size rich renders it at (see the module docstring)."""

    state: MonitorState
    now: float
    keys: str = "q quits"
    full_agents: int = 3
    height: int | None = AUTO

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        width = max(20, options.max_width)
        height: int | None = self.height
        if height == AUTO:
            height = options.height or console.height
        yield from self.layout(width, height)

    def layout(self, width: int, height: int | None) -> list[RenderableType]:
        state, now = self.state, self.now
        views = state.views()
        out: list[RenderableType] = [header(state, now, len(views), self.keys, width)]
        left = None if height is None else height - 1
        health_rows = None if left is None else max(1, min(8, (left - 2) // 4 if left < 40 else 8))
        panel = health(state, now, width, health_rows)
        out.append(panel)
        used = len(health_lines(state, now, width - 4, health_rows)) + 2
        left = None if left is None else left - used
        if not views:
            out.append(clip(Text("no agents yet: start one with `sct sim pusher`", "dim"), width))
            return out
        k = len(views)
        per = None if left is None else left // k - 2
        if k <= self.full_agents and (per is None or per >= 5):
            for v in views:
                out.append(agent_panel(v, now, width, per))
            return out
        rows = None if left is None else max(1, left - 1)
        out.append(clip(Text("agents", "bold"), width))
        out.extend(agents_lines(views, now, width, rows))
        return out


def dashboard(
    state: MonitorState,
    now: float,
    full_agents: int = 3,
    keys: str = "q quits",
    height: int | None = AUTO,
) -> Dashboard:
    """The whole screen; ``keys`` is the hint on the keys the header shows; ``height`` the
    rows it may take (``AUTO``: the terminal's; None: as many as it needs)."""
    return Dashboard(state, now, keys, full_agents, height)

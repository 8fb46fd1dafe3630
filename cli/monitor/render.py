"""Rich renderables of a :class:`~cli.monitor.state.MonitorState`: no I/O, no clock.

:func:`dashboard` is the whole screen: a header, the health panel (services, adapters,
observers and monitors by their liveliness tokens; the service's log size and counters; the
message rate the monitor sees) and one panel per agent (or, with more than
``full_agents`` agents, one table row each).  See docs/monitor.md for what each panel shows.
"""

from __future__ import annotations

from collections.abc import Sequence

from rich.console import Group, RenderableType
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from sensorimotor.cli.monitor.state import ROWS, AgentView, MonitorState, Peer

SPARK = " ▁▂▃▄▅▆▇█"
EIGHTHS = " ▏▎▍▌▋▊▉█"
RECENT_ROWS = 8
SPARK_WIDTH = 50
BAR_WIDTH = 16
RIGHT_WIDTH = 50


# -- small pieces -----------------------------------------------------------------------------
def sparkline(values: Sequence[float], top: float | None = None) -> str:
    """One character per value, 0 as a blank, ``top`` (default: the largest) as a full block."""
    if not values:
        return ""
    high = top if top is not None else max(values)
    if high <= 0:
        return " " * len(values)
    out = []
    for v in values:
        if v <= 0:
            out.append(SPARK[0])
        else:
            out.append(SPARK[max(1, min(8, round(8 * v / high)))])
    return "".join(out)


def binned(flags: Sequence[bool], bins: int) -> list[float]:
    """The share of True in each of ``bins`` equal stretches of ``flags`` (oldest first)."""
    if not flags or bins <= 0:
        return []
    size = max(1, -(-len(flags) // bins))
    return [sum(flags[i : i + size]) / size for i in range(0, len(flags), size)]


def bar(p: float, width: int = BAR_WIDTH) -> str:
    """A horizontal bar of ``p`` in [0, 1], ``width`` characters, eighths of a cell."""
    cells = max(0.0, min(1.0, p)) * width
    full = int(cells)
    part = round((cells - full) * 8)
    if part == 8:
        full, part = full + 1, 0
    text = "█" * full + (EIGHTHS[part] if part and full < width else "")
    return text.ljust(width, "·")


def most_believed(values: dict[str, float]) -> str | None:
    """The object with the largest belief; None when there is none or a tie at the top."""
    ranked = sorted(values.items(), key=lambda item: item[1], reverse=True)
    if not ranked or (len(ranked) > 1 and ranked[0][1] == ranked[1][1]):
        return None
    return ranked[0][0]


def age(seconds: float) -> str:
    s = max(0, int(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def rate(value: float | None, unit: str) -> str:
    return "–" if value is None else f"{value:,.0f} {unit}"


def _peer(peer: Peer, now: float) -> Text:
    if peer.alive:
        return Text.assemble(("● ", "green"), (peer.id, "bold"))
    return Text.assemble(("○ ", "red"), (peer.id, "dim"), (f" gone {age(now - peer.since)}", "dim"))


# -- health -----------------------------------------------------------------------------------
def health(state: MonitorState, now: float) -> Panel:
    """Services, other processes and the bus as the monitor sees them."""
    grid = Table.grid(padding=(0, 1))
    grid.add_column(style="bold", no_wrap=True)
    grid.add_column()
    if state.replay is not None:
        r = state.replay
        status = "end of log" if r.done else ("paused" if r.paused else "playing")
        line = f"{r.where} · seq {r.seq:,} of {r.last_seq:,} · {status}"
        if r.rate is not None and not r.done:
            line += f" · {r.rate:,.0f} events/s"
        grid.add_row("log", Text(line))
        if state.malformed:
            grid.add_row("refused", Text(f"{state.malformed:,} events the fold refused", "red"))
        if state.last_error:
            grid.add_row("", Text(state.last_error[:110], style="dim red"))
        return Panel(grid, title="replay", title_align="left", border_style="blue")
    services = state.service_ids()
    if not services:
        waiting = "no service seen yet" if state.queries else "waiting for the bus"
        grid.add_row("service", Text(f"○ {waiting}: is `sct serve` running?", style="yellow"))
    for ident in services:
        peer = state.peers.get(("service", ident))
        view = state.services.get(ident)
        parts: list[Text | str] = []
        if peer is not None:
            parts.append(_peer(peer, now))
        else:
            parts.append(Text.assemble(("● ", "green"), (ident, "bold")))
        if view is not None and view.replied_at is not None:
            if state.service_answering(ident, now):
                stats = view.stats
                up = stats.get("uptime_s")
                logged = "" if view.logged_per_s is None else f" (+{view.logged_per_s:,.0f}/s)"
                parts.append(
                    (f" up {age(float(up))} ·" if isinstance(up, int | float) else "")
                    + f" log {view.last_seq:,} events{logged}"
                    + f" · received {int(stats.get('received', 0)):,}"
                    + f" · rejected {int(stats.get('rejected', 0)):,}"
                    + f" · duplicates {int(stats.get('duplicates', 0)):,}"
                    + f" · retries {int(stats.get('retries', 0)):,}"
                )
            else:
                parts.append(
                    Text(f" no state reply for {age(now - view.replied_at)}", style="yellow")
                )
        grid.add_row("service", Text.assemble(*parts))
    for role, title in (
        ("adapter", "adapters"),
        ("observer", "observers"),
        ("monitor", "monitors"),
    ):
        peers = state.live_peers(role)
        if peers or role == "adapter":
            listed = Text("  ").join(_peer(p, now) for p in peers) if peers else Text("none", "dim")
            grid.add_row(title, listed)
    bus = (
        f"{rate(state.bus_rate.per_second(now), 'msg/s')} in · {state.messages:,} messages"
        f" · malformed {state.malformed:,}"
    )
    if state.dropped_here:
        bus += f" · dropped here {state.dropped_here:,}"
    grid.add_row("bus", Text(bus, style="red" if state.malformed else ""))
    if state.last_error:
        grid.add_row("", Text(state.last_error[:110], style="dim red"))
    return Panel(grid, title="health", title_align="left", border_style="blue")


# -- one agent --------------------------------------------------------------------------------
def _title(view: AgentView) -> Text:
    parts = [("agent ", ""), (view.agent, "bold cyan")]
    if view.run:
        parts += [("  run ", "dim"), (view.run, "")]
    if view.world:
        parts += [("  world ", "dim"), (view.world, "")]
    parts += [("  phase ", "dim"), (view.phase or "–", "bold")]
    parts += [("  strategy ", "dim"), (view.strategy or "–", "bold")]
    if view.paused:
        parts.append(("  PAUSED", "bold yellow"))
    if view.ended:
        parts.append(("  ended", "bold magenta"))
    return Text.assemble(*parts)


def progress(view: AgentView, now: float) -> Table:
    """Step, rates, totals, streaks, the observation now and the sparklines."""
    grid = Table.grid(padding=(0, 1))
    grid.add_column(style="dim", no_wrap=True)
    grid.add_column()
    where = f"t={view.t}" + (f" of episode {view.episode}" if view.episode else "")
    idle = ""
    if view.last_event_at is not None and now - view.last_event_at > 2:
        idle = f" · idle {age(now - view.last_event_at)}"
    grid.add_row(
        "step",
        Text(f"{view.steps:,} ({where}) · {rate(view.step_rate.per_second(now), 'steps/s')}{idle}"),
    )
    grid.add_row(
        "feedback",
        Text.assemble(
            ("rewards ", ""),
            (f"{view.rewards:,}", "bold green"),
            ("  penalties ", ""),
            (f"{view.penalties:,}", "bold red"),
        ),
    )
    recent = view.recent_rate()
    if recent is not None:
        grid.add_row(
            "recent",
            Text.assemble(
                (f"{recent[0]:.1f}", "green"),
                (" rewards · ", ""),
                (f"{recent[1]:.1f}", "red"),
                (" penalties /100 steps", ""),
                (f" (last {min(ROWS, len(view.rows))})", "dim"),
            ),
        )
    best = view.streaks.best
    streaks = ", ".join(f"{label} {n}" for label, n in sorted(best.items())) or "–"
    grid.add_row("streak", Text(f"now {view.streaks.current} · longest per object: {streaks}"))
    if view.modes:
        grid.add_row("modes", Text(" · ".join(f"{m} {n:,}" for m, n in sorted(view.modes.items()))))
    grid.add_row(
        "now",
        Text.assemble(
            ("s(t) ", "dim"),
            (view.labels.sensor(view.s) or "–", "bold"),
            ("  object in front ", "dim"),
            (view.object or "none", "bold magenta"),
        ),
    )
    rows = [r for r in view.recent(ROWS) if r.a is not None]
    if rows:
        grid.add_row(
            "rewards",
            Text(sparkline(binned([r.rewarded for r in rows], SPARK_WIDTH), top=1.0), "green"),
        )
        grid.add_row(
            "penalties",
            Text(sparkline(binned([r.penalized for r in rows], SPARK_WIDTH), top=1.0), "red"),
        )
    for h, trace in sorted(view.belief_trace.items()):
        if len(trace) > 1:
            grid.add_row(
                f"belief h={h}", Text(sparkline(list(trace)[-SPARK_WIDTH:], top=1.0), "magenta")
            )
    return grid


def recent_steps(view: AgentView, n: int = RECENT_ROWS) -> Table:
    """The last steps: a(t) with its mode, the s(t+1) it gave, the feedback, the object."""
    table = Table(box=None, padding=(0, 1), header_style="dim", expand=False)
    table.add_column("t", justify="right")
    table.add_column("action a(t)")
    table.add_column("mode")
    table.add_column("s(t+1)")
    table.add_column("fb", justify="center")
    table.add_column("object")
    for row in view.recent(n):
        fb = Text("+1", "bold green") if row.rewarded else Text("")
        if row.penalized:
            fb = Text("-1", "bold red") if not row.rewarded else Text("±", "bold yellow")
        table.add_row(
            str(row.t),
            view.labels.action(row.a),
            row.mode or "",
            view.labels.sensor(row.s_next),
            fb,
            row.object or "",
        )
    return table


def smc_table(view: AgentView) -> Table:
    """SMCs per history length: distinct (c^h, a, s) seen, contexts, share of the possible,
    and the SMCs counted with each object in front."""
    table = Table(box=None, padding=(0, 1), header_style="dim", title_justify="left")
    table.add_column("h", justify="right")
    table.add_column("SMCs", justify="right")
    table.add_column("contexts", justify="right")
    table.add_column("of possible", justify="right")
    objects = view.object_smcs()
    for label in objects:
        table.add_column(label, justify="right")
    for h, figures in view.histories_table().items():
        possible = figures.get("possible_smcs", 0)
        smcs = figures.get("smcs", 0)
        share = f"{smcs / possible:.3%}" if possible else "–"
        table.add_row(
            str(h),
            f"{smcs:,}",
            f"{figures.get('contexts', 0):,}",
            share,
            *(f"{objects[label].get(h, 0):,}" for label in objects),
        )
    return table


def belief_bars(view: AgentView) -> Table:
    """Fig. 5: the belief in each object per history length, the object in front marked."""
    table = Table.grid(padding=(0, 1))
    table.add_column(style="dim", no_wrap=True)
    table.add_column(no_wrap=True)
    table.add_column(no_wrap=True)
    table.add_column(justify="right", no_wrap=True)
    table.add_column(no_wrap=True)
    for h, values in view.belief().items():
        top = most_believed(values)
        for k, (label, p) in enumerate(sorted(values.items())):
            truth = label == view.object
            style = "green" if truth and label == top else ("magenta" if truth else "cyan")
            table.add_row(
                f"SMC{h}" if k == 0 else "",
                Text(label, style="bold" if label == top else ""),
                Text(bar(p), style=style),
                f"{p:.2f}",
                Text("◀", "magenta") if truth else "",
            )
    return table


def agent_panel(view: AgentView, now: float) -> Panel:
    left = Group(progress(view, now), Text(""), recent_steps(view))
    right_parts: list[RenderableType] = []
    if view.summary is not None:
        right_parts += [Text("SMCs per history length h", style="bold"), smc_table(view)]
        if view.belief():
            right_parts += [Text(""), Text("belief per object (Fig. 5; ◀ in front)", style="bold")]
            right_parts.append(belief_bars(view))
    else:
        right_parts.append(Text("no state reply for this run yet", style="dim"))
    grid = Table.grid(padding=(0, 2), expand=True)
    grid.add_column(ratio=1)
    grid.add_column(width=RIGHT_WIDTH)
    grid.add_row(left, Group(*right_parts))
    return Panel(grid, title=_title(view), title_align="left", border_style="cyan")


def agents_table(views: Sequence[AgentView], now: float) -> Table:
    """One row per agent, when there are too many for a panel each."""
    table = Table(title="agents", title_justify="left", header_style="bold", expand=True)
    for name in ("agent", "run", "world", "phase", "strategy"):
        table.add_column(name, no_wrap=True)
    for name in ("steps", "steps/s", "rewards", "penalties", "streak"):
        table.add_column(name, justify="right")
    table.add_column("SMCs (h)")
    table.add_column("belief")
    for v in views:
        hs = v.histories_table()
        smcs = " ".join(f"{f.get('smcs', 0):,}" for f in hs.values())
        belief = v.belief()
        guess = ""
        if belief:
            top = belief[max(belief)]
            label = most_believed(top)
            guess = "–" if label is None else f"{label} {top[label]:.2f}"
        table.add_row(
            v.agent,
            v.run or "",
            v.world or "",
            v.phase or "–",
            v.strategy or "–",
            f"{v.steps:,}",
            rate(v.step_rate.per_second(now), ""),
            f"{v.rewards:,}",
            f"{v.penalties:,}",
            str(v.streaks.longest),
            smcs,
            guess,
        )
    return table


def dashboard(
    state: MonitorState, now: float, full_agents: int = 3, keys: str = "q quits"
) -> RenderableType:
    """The whole screen; ``keys`` is the hint on the keys the header shows."""
    views = state.views()
    header = Text.assemble(
        ("sct monitor", "bold"),
        ("  " + state.source if state.source else "", "dim"),
        (f"  {len(views)} agent{'s' if len(views) != 1 else ''}", ""),
        (f"  ({keys})" if keys else "", "dim"),
    )
    parts: list[RenderableType] = [header, health(state, now)]
    if not views:
        parts.append(Text("no agents yet: start one with `sct sim pusher`", style="dim"))
    elif len(views) <= full_agents:
        parts.extend(agent_panel(v, now) for v in views)
    else:
        parts.append(agents_table(views, now))
    return Group(*parts)

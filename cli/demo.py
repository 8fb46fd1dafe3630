"""``sct demo``: the main job in one process, the in-process zenoh, the service, the simulated
pusher and the monitor (what it does: :data:`sensorimotor.cli.demoflags.DESCRIPTION`, the text of
``sct demo --help``; the flags live there, so ``--help`` imports none of this)."""

from __future__ import annotations

import argparse
import sys
import threading
import time
import uuid
from typing import Any

import zenoh
from rich.console import Console
from rich.live import Live
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from sct_model.fold import Fold
from sensorimotor.adapters.sim.pusher import PusherWorld
from sensorimotor.cli.dbarg import ready_to_write
from sensorimotor.cli.monitor.live import LiveFeed
from sensorimotor.cli.monitor.render import dashboard
from sensorimotor.cli.monitor.state import MonitorState
from sensorimotor.experiments.common import EventLog
from sensorimotor.experiments.fig5 import recognition_test, score_presentations
from sensorimotor.experiments.pusher import PushTally, accuracy
from sensorimotor.experiments.training import correct_sides
from sensorimotor.services.bridge import BridgeReport, run_world
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.inprocess import InProcessBrain
from sensorimotor.services.link import AgentLink
from sensorimotor.services.service import SMCService
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay
from sensorimotor.store.snapshots import save_snapshot


def recognition(fold: Fold, run: str, agent: str, seed: int) -> float:
    """Fig. 5's recognition test (:func:`~sensorimotor.experiments.fig5.recognition_test`, the one
    the experiments run), on a copy of the learned agent: 20 presentations of a random object, 10
    steps each, unlabelled, the agent deciding as it learned to (``Fold.act``); the share in which
    the belief at the longest history length names the presented object at the end. Its events stay
    in memory: the demo's log holds the run only."""
    copy = InProcessBrain.resume(EventLog().add, fold.copy(), run, agent)
    world = PusherWorld()
    try:
        test = recognition_test(
            copy,
            world,
            seed=seed,
            presentations=20,
            presentation_steps=10,
            classes=("can", "box"),
        )
    finally:
        world.close()
    h = copy.model.histories[-1]
    score = score_presentations(test, (h,), skip_first=False)[str(h)]
    return float(score["accuracy"] or 0.0)


def main(
    steps: int = 60_000,
    seed: int = 0,
    db: str = "sct.db",
    console: Console | None = None,
) -> dict[str, Any]:
    console = console or Console()
    run_id = f"demo-{uuid.uuid4().hex[:8]}"
    window = max(1, steps // 3)
    started = time.perf_counter()
    try:
        return _main(steps, seed, db, console, run_id, window, started)
    except KeyboardInterrupt:  # Ctrl-C: the log keeps what was logged; no summary
        console.print(f"stopped by Ctrl-C; run {run_id} is in the log {db}", style="yellow")
        raise


def _main(
    steps: int,
    seed: int,
    db: str,
    console: Console,
    run_id: str,
    window: int,
    started: float,
) -> dict[str, Any]:
    with SqlLog.open(db) as log:
        result = replay(log, progress=False)
        resumed = result.fold
        earlier = sorted({run for run, _agent in resumed.agents})
        if earlier:  # a demo run before: say what this one does with the log
            shown = ", ".join(earlier[:3]) + (", ..." if len(earlier) > 3 else "")
            console.print(
                f"{log.where} holds {len(earlier)} earlier run(s) ({shown}); this demo adds "
                f"run {run_id} to it, learning from nothing (--db NEW.db for a log of its own)",
                style="yellow",
            )
        with (
            open_session(BusSettings()) as session,
            # one session, one process: hand messages over without polling (polling pays
            # across processes, docs/performance.md; here it would contend for the GIL)
            # seen: the fold holds the log up to there; a serve or another demo beside this
            # one is a second writer, under the write discipline (services/commit.py)
            SMCService(
                session, log, resumed, service_id="demo", spin_s=0, seen=result.last_seq
            ) as service,
            AgentLink(session, "pusher", spin_s=0) as link,
        ):
            world = PusherWorld()
            # the sorting tally of the experiments, with the world's rules (III-B-3: cans to
            # the right, boxes to the left)
            sorting = PushTally(correct_sides(world))
            try:
                if console.is_terminal:
                    report = _with_monitor(
                        console, session, world, link, steps, seed, run_id, sorting
                    )
                else:
                    with _progress(console, steps) as advance:

                        def on_step(t: int, info: dict[str, Any]) -> None:
                            sorting.add(t, info)
                            advance(t)

                        report = run_world(
                            world, link, steps=steps, seed=seed, run=run_id, on_step=on_step
                        )
            except KeyboardInterrupt:
                world.close()
                service.wait_idle(10)  # what was sent is logged (and answered) before it closes
                raise
            world.close()
            service.wait_idle(30)
        fold = replay(log, progress=False).fold  # (the ended run left the service's memory)
        st = fold.state(run_id, "pusher")
        # it covers each stream as far as this demo folded it: no other writer's row hidden
        save_snapshot(log, fold, log.last_seq(), positions=service.committer.positions_for(fold))
        where = log.where
    seconds = time.perf_counter() - started
    model = st.model
    late, overall = accuracy(sorting.pushes, since=steps - window), accuracy(sorting.pushes)
    late_share, late_pushes = late["share"] or 0.0, late["pushes"]
    all_share, all_pushes = overall["share"] or 0.0, overall["pushes"]
    recognised = recognition(fold, run_id, "pusher", seed)
    table = Table(title=f"sct demo: the pusher robot (III-B), run {run_id}")
    table.add_column("history length h", justify="right")
    table.add_column("SMCs observed", justify="right")
    table.add_column("contexts", justify="right")
    table.add_column("share of possible SMCs", justify="right")
    for h in model.histories:
        n = model.n_smcs(h)
        table.add_row(
            str(h), f"{n:,}", f"{model.n_contexts(h):,}", f"{n / model.possible_smcs(h):.4%}"
        )
    console.print(table)
    console.print(
        f"{report.steps:,} steps in {seconds:.1f} s ({report.steps / seconds:,.0f} steps/s), "
        f"{st.rewards:,} rewards, {st.penalties:,} penalties, modes {report.modes}"
    )
    console.print(
        f"sorting: {late_share:.0%} of {late_pushes} pushes to the correct side in the last "
        f"{window:,} steps ({all_share:.0%} of {all_pushes} overall; chance is 50%)"
    )
    console.print(
        f"recognition: belief at h={model.histories[-1]} names the presented object after 10 "
        f"steps in {recognised:.0%} of 20 presentations (Fig. 5's test, on a copy of the agent)"
    )
    again = f" --run {run_id}" if earlier else ""
    console.print(f"log: {where}   replay it: sct replay --db {db}{again} --verify")
    return {
        "run": run_id,
        "steps": report.steps,
        "rewards": st.rewards,
        "penalties": st.penalties,
        "sorting_late": late_share,
        "pushes_late": late_pushes,
        "recognition": recognised,
        "smcs": {h: model.n_smcs(h) for h in model.histories},
        "db": db,
    }


def _with_monitor(
    console: Console,
    session: zenoh.Session,
    world: PusherWorld,
    link: AgentLink,
    steps: int,
    seed: int,
    run_id: str,
    sorting: PushTally,
) -> BridgeReport:
    """Run the world in a thread while the monitor's dashboard redraws in this one."""
    stop = threading.Event()
    outcome: dict[str, Any] = {}

    def work() -> None:
        try:
            outcome["report"] = run_world(
                world,
                link,
                steps=steps,
                seed=seed,
                run=run_id,
                stop=stop,
                on_step=lambda t, info: sorting.add(t, info),
            )
        except BaseException as exc:  # handed to the main thread below
            outcome["error"] = exc

    state = MonitorState(source="sct demo: in-process zenoh")
    worker = threading.Thread(target=work, name="sct-demo-world", daemon=True)
    interrupted = False
    with LiveFeed(session) as feed, Live(console=console, auto_refresh=False) as live:
        state.own_id = feed.id
        worker.start()
        try:
            while worker.is_alive():
                now = time.monotonic()
                feed.pump(state, now, budget_s=0.05)
                live.update(dashboard(state, now, keys="Ctrl-C stops"), refresh=True)
                worker.join(0.25)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            stop.set()  # the world stops at its next step; a second Ctrl-C stops waiting
            worker.join(10.0)
        if not interrupted:
            now = time.monotonic()
            feed.pump(state, now, budget_s=0.5)
            live.update(dashboard(state, now, keys=""), refresh=True)
    if interrupted:
        raise KeyboardInterrupt
    if "error" in outcome:
        raise outcome["error"]
    report: BridgeReport = outcome["report"]
    return report


class _progress:
    """A rich progress bar on a terminal, a plain progress line every 10 % otherwise."""

    def __init__(self, console: Console, total: int) -> None:
        self.console = console
        self.total = total
        self.tty = console.is_terminal
        self._progress: Progress | None = None
        self._task: Any = None
        self._next = 0

    def __enter__(self) -> Any:
        if self.tty:
            self._progress = Progress(
                TextColumn("[bold]learning"),
                BarColumn(),
                TextColumn("{task.completed:,}/{task.total:,} steps"),
                TimeElapsedColumn(),
                console=self.console,
            )
            self._progress.__enter__()
            self._task = self._progress.add_task("steps", total=self.total)
        return self.advance

    def advance(self, t: int) -> None:
        if self._progress is not None:
            if t % 100 == 0 or t == self.total:
                self._progress.update(self._task, completed=t)
        elif t >= self._next:
            print(f"learning: {t:,}/{self.total:,} steps", file=sys.stderr, flush=True)
            self._next = t + max(1, self.total // 10)

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.__exit__(None, None, None)


def run(args: argparse.Namespace) -> int:
    """``sct demo`` (its flags: :mod:`sensorimotor.cli.demoflags`)."""
    ready_to_write(args.db)
    main(args.steps, args.seed, args.db)
    return 0

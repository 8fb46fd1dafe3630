"""Make docs/monitor.svg: the screen of ``sct monitor`` during a real, short pusher run.

Everything in one process, as ``sct demo`` does it: one in-process zenoh session, the SMC
service writing a SQLite log in a temporary folder, the simulated pusher robot of section III-B
as the adapter, and the monitor's live feed (the same :class:`~cli.monitor.live.LiveFeed` and
:class:`~cli.monitor.state.MonitorState` as ``sct monitor``).  After ``--steps`` steps, while
the run goes on, the dashboard is laid out for each terminal size asked for (as ``sct monitor``
lays it out in a terminal of that size) on a recording console and saved as SVG:
``docs/monitor.svg`` at 160x50 and ``docs/monitor-80x24.svg`` at 80x24 by default.

    .venv/bin/python docs/make_monitor_screenshot.py [--steps 20000] [--sizes 160x50,80x24]
"""

from __future__ import annotations

import argparse
import io
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from rich.console import Console

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sensorimotor.adapters.sim.pusher import PusherWorld  # noqa: E402
from sensorimotor.cli.monitor.live import LiveFeed  # noqa: E402
from sensorimotor.cli.monitor.render import dashboard  # noqa: E402
from sensorimotor.cli.monitor.state import MonitorState  # noqa: E402
from sensorimotor.services.bridge import run_world  # noqa: E402
from sensorimotor.services.bus import DEFAULT_ENDPOINT, BusSettings, open_session  # noqa: E402
from sensorimotor.services.link import AgentLink  # noqa: E402
from sensorimotor.services.service import SMCService  # noqa: E402
from sensorimotor.store.log import SqlLog  # noqa: E402

SIZES = ((160, 50), (80, 24))
"""The terminal sizes shot by default; the first is docs/monitor.svg."""


def svg_path(folder: Path, size: tuple[int, int], first: bool) -> Path:
    return folder / ("monitor.svg" if first else f"monitor-{size[0]}x{size[1]}.svg")


def screenshot(
    steps: int,
    folder: Path,
    seed: int = 0,
    refresh: float = 4.0,
    sizes: tuple[tuple[int, int], ...] = SIZES,
) -> MonitorState:
    """Run the pusher with the monitor watching; save its screen once ``steps`` are done.

    The monitor runs in its own thread at ``refresh`` frames a second, as ``sct monitor``
    does.  At step ``steps`` the adapter waits until the monitor has a state reply from after
    that step and has taken the shot (so the same seed gives the same model on the screen),
    then the run ends: the screen shows a running agent."""
    state = MonitorState(source=f"live client {DEFAULT_ENDPOINT}")
    reached, shot = threading.Event(), threading.Event()
    at: list[float] = []

    def watch(feed: LiveFeed) -> None:
        while not shot.is_set():
            now = time.monotonic()
            feed.pump(state, now)
            view = state.agents.get("pusher")
            fresh = view is not None and (view.summary_at or 0.0) > (at[0] if at else now)
            if reached.is_set() and fresh:
                for k, size in enumerate(sizes):
                    save(state, svg_path(folder, size, k == 0), size)
                shot.set()
            time.sleep(1.0 / refresh)

    with tempfile.TemporaryDirectory() as scratch:
        log_path = str(Path(scratch) / "sct.db")
        with (
            SqlLog.open(log_path) as log,
            open_session(BusSettings()) as session,
            LiveFeed(session) as feed,
            SMCService(session, log, service_id="8f3a1c2e") as service,
            AgentLink(session, "pusher") as link,
        ):
            state.own_id = feed.id
            monitor = threading.Thread(target=watch, args=(feed,), daemon=True)
            monitor.start()
            world = PusherWorld()

            def on_step(t: int, _info: dict[str, Any]) -> None:
                if t == steps:
                    service.wait_idle()  # all of this step folded: the reply is the same
                    at.append(time.monotonic())
                    reached.set()
                    shot.wait(10.0)

            try:
                run_world(
                    world,
                    link,
                    steps=steps + 100,
                    seed=seed,
                    run="pusher-2011icra",
                    config={"strategy": "schema", "phase": "learn"},
                    stop=shot,
                    on_step=on_step,
                )
            finally:
                shot.set()
                monitor.join()
                world.close()
    return state


def save(state: MonitorState, out: Path, size: tuple[int, int]) -> None:
    width, height = size
    console = Console(
        record=True, width=width, height=height, file=io.StringIO(), force_terminal=True
    )
    console.print(dashboard(state, time.monotonic(), keys="q quits", height=height))
    print(console.export_text(clear=False))
    out.parent.mkdir(parents=True, exist_ok=True)
    console.save_svg(str(out), title="sct monitor")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="steps before the shot")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--folder", type=Path, default=ROOT / "docs", help="where to write")
    parser.add_argument(
        "--sizes", default="160x50,80x24", help="terminal sizes COLSxROWS (the first: monitor.svg)"
    )
    args = parser.parse_args()
    try:
        sizes = tuple(
            (int(w), int(h)) for w, h in (item.split("x") for item in args.sizes.split(","))
        )
    except ValueError:
        parser.error(f"--sizes {args.sizes!r}; allowed: COLSxROWS,... e.g. 160x50,80x24")
    started = time.perf_counter()
    screenshot(args.steps, args.folder, args.seed, sizes=sizes)
    for k, size in enumerate(sizes):
        print(f"{svg_path(args.folder, size, k == 0)} written")
    print(f"after {args.steps:,} steps in {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark of the monitor: how long a frame takes to draw per terminal size, and how many
bus messages a frame can ingest per second (what decides whether it keeps up).

    .venv/bin/python bench/bench_monitor.py [--quick] [--out bench/results/monitor.json]

Prints JSON and writes it to ``--out``.  The state is a real pusher run's logged events (the
service and the simulated pusher in one process) and a fold of them, so the panels are full:
the last steps, the SMC table and the belief of three history lengths.
"""

from __future__ import annotations

import argparse
import io
import json
import platform
import time
from pathlib import Path
from typing import Any

from rich.console import Console

from sct_model.fold import Fold
from sensorimotor.cli.monitor.render import dashboard
from sensorimotor.cli.monitor.replay import fold_reply
from sensorimotor.cli.monitor.state import MonitorState
from sensorimotor.services import protocol
from sensorimotor.store.recorder import InMemoryRecorder

SIZES = ((80, 24), (120, 40), (160, 50), (240, 70))


def pusher_events(steps: int) -> list[Any]:
    """The logged events of a pusher run of ``steps`` steps (service, adapter, in-process)."""
    from sensorimotor.adapters.sim.pusher import PusherWorld
    from sensorimotor.services.bridge import run_world
    from sensorimotor.services.bus import BusSettings, open_session
    from sensorimotor.services.link import AgentLink
    from sensorimotor.services.service import SMCService

    recorder = InMemoryRecorder()
    with (
        open_session(BusSettings()) as session,
        SMCService(session, recorder, service_id="bench", spin_s=0) as service,
        AgentLink(session, "pusher", spin_s=0) as link,
    ):
        world = PusherWorld()
        run_world(world, link, steps=steps, seed=0, run="bench")
        world.close()
        service.wait_idle(30)
    return [s.event for s in recorder.read()]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("bench/results/monitor.json"))
    args = parser.parse_args()
    steps = 2_000 if args.quick else 20_000
    events = pusher_events(steps)
    payloads = [(protocol.key(e.agent, "event"), protocol.encode_event(e)) for e in events]
    state = MonitorState(source="bench")
    started = time.perf_counter()
    for k, (key, payload) in enumerate(payloads):
        state.ingest_message(key, payload, k * 1e-4)
    ingest_s = time.perf_counter() - started
    fold = Fold()
    for e in events:
        fold.apply(e)
    state.ingest_state(fold_reply(fold, len(events), "bench"), len(events) * 1e-4)
    frames: dict[str, float] = {}
    for width, height in SIZES:
        console = Console(width=width, height=height, file=io.StringIO(), force_terminal=True)
        n = 10 if args.quick else 40
        t0 = time.perf_counter()
        for _ in range(n):
            console.print(dashboard(state, len(events) * 1e-4))
        frames[f"{width}x{height}"] = round((time.perf_counter() - t0) / n * 1000, 2)
    result = {
        "bench": "monitor",
        "python": platform.python_version(),
        "events": len(events),
        "ingest_messages_per_s": round(len(events) / ingest_s),
        "frame_ms": frames,
    }
    text = json.dumps(result, indent=1)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""A robot of your own as an adapter: it drives the SMC service over zenoh, nothing else.

    python examples/custom_adapter.py --steps 400

An adapter owns its world: it executes the action the service sends, measures, classifies the
measurement into a discrete sensor value and publishes it (with a reward where its observer
gives one); the service folds, decides, logs and answers with the next action. Here the world
is a light-seeking robot on a track of 10 cells with a lamp in cell 7 (3 actions: left, stay,
right; 4 brightness readings; a reward for every step that ends under the lamp), and the
service runs in the same process, on its own zenoh session listening on a free loopback port
that the adapter's session connects to, as it would across machines. The log is an SQLite file
(a temporary one unless --db is given).
"""

from __future__ import annotations

import argparse
import socket
import tempfile
from pathlib import Path

import numpy as np

from sct_model.events import ObsEvent, RunEvent
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.link import AgentLink
from sensorimotor.services.service import SMCService
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay

ACTIONS = ("left", "stay", "right")
LAMP, CELLS = 7, 10


def brightness(cell: int) -> int:
    """The light sensor's reading, classified: 3 under the lamp, 0 far from it."""
    return max(0, 3 - abs(cell - LAMP))


def drive(endpoint: str, steps: int, seed: int) -> dict[str, int]:
    """The adapter: a session of its own, connected to the service's endpoint."""
    rng = np.random.default_rng(seed)
    with (
        open_session(BusSettings(connect=(endpoint,))) as session,
        AgentLink(session, "lamp-robot") as link,
    ):
        link.wait_for_service()
        link.start(
            RunEvent(
                run="lamp-1",
                agent="lamp-robot",
                world="lamp track",
                n_actions=len(ACTIONS),
                n_sensors=4,
                histories=(1, 2),
                seed=seed,
                config={"strategy": "schema"},
            )
        )
        cell = int(rng.integers(CELLS))
        rewards = 0
        for t in range(steps):
            action = link.observe(
                ObsEvent(run="lamp-1", agent="lamp-robot", t=t, s=brightness(cell))
            )
            if rng.random() < 0.9:  # the wheels slip now and then
                cell = min(max(cell + action.a - 1, 0), CELLS - 1)
            if cell == LAMP:
                link.reward(t, +1)  # our observer: under the lamp is good
                rewards += 1
        link.observe(ObsEvent(run="lamp-1", agent="lamp-robot", t=steps, s=brightness(cell)))
        link.end()
    return {"steps": steps, "rewards": rewards}


def free_loopback_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def main(steps: int, seed: int, db: str | None) -> dict[str, object]:
    endpoint = free_loopback_endpoint()
    with tempfile.TemporaryDirectory() as tmp:
        db = db or str(Path(tmp) / "lamp.db")
        with (
            SqlLog.open(db) as log,
            open_session(BusSettings(listen=(endpoint,))) as session,
            SMCService(session, log) as service,
        ):
            report = drive(endpoint, steps, seed)
            service.wait_idle()
        # the model is a fold of the log: refold it and check every recorded decision
        result = replay(db, verify=True, progress=False)
    return {
        **report,
        "rewarded share": round(report["rewards"] / steps, 3),  # a random walk: about 0.1
        "determinism": result.fold.verify_stats(),
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--db", default=None, help="keep the log in this SQLite file")
    args = parser.parse_args()
    for key, value in main(args.steps, args.seed, args.db).items():
        print(f"{key}: {value}")

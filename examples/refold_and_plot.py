"""Refold a log with other history lengths, and plot belief over time.

    python examples/refold_and_plot.py --db sct.db --out belief.png   # a log of sct demo
    python examples/refold_and_plot.py --out belief.png               # records a short one

The learned model is a fold of the event log: the same events folded into a fresh model with
history lengths the run never used (here 1..5) give its SMCs for those h, and the belief in
the object in front can be followed step by step for each of them. Plotting needs the
``figures`` extra (matplotlib).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from sct_model import Fold
from sct_model.events import ObsEvent
from sensorimotor.adapters.sim import PusherWorld
from sensorimotor.experiments.common import EventLog
from sensorimotor.experiments.pusher import logged_pusher
from sensorimotor.experiments.training import train_pusher
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay


def record(db: str, steps: int, seed: int = 0) -> None:
    """A short run of the pusher, every event appended to the log at ``db``."""
    with SqlLog.open(db) as log:
        events = EventLog(sink=log.append)
        world = PusherWorld()
        agent = logged_pusher(events, world, run="example", seed=seed, histories=(1, 2, 3))
        train_pusher(steps, seed, world=world, agent=agent)
        agent.end()  # flushes the last events into the log


def belief_over_time(db: str, histories: tuple[int, ...]) -> dict[int, list[float]]:
    """Fold the log event by event; after every observation with an object in front, the
    belief in that object (the right answer) at each history length."""
    fold = Fold(histories)
    series: dict[int, list[float]] = {h: [] for h in histories}
    with SqlLog.open(db, create=False) as log:
        for stored in log.read():
            event = stored.event
            fold.apply(event)  # the very function the live service folds with
            if isinstance(event, ObsEvent) and event.object is not None:
                model = fold.state(event.run, event.agent).model
                for h in histories:
                    series[h].append(model.belief_values(h).get(event.object, 0.0))
    return series


def plot(series: dict[int, list[float]], out: Path, window: int = 200) -> Path:
    import matplotlib

    matplotlib.use("Agg")  # no window: write a file
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(8, 3))
    for h, values in series.items():
        if len(values) >= window:  # a running mean over ``window`` observations
            smooth = np.convolve(values, np.ones(window) / window, mode="valid")
            ax.plot(np.arange(window, len(values) + 1), smooth, label=f"h = {h}")
    ax.set_xlabel("observation")
    ax.set_ylabel("belief in the object in front")
    ax.set_ylim(0, 1)
    ax.legend(loc="lower right", ncols=len(series))
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def main(db: str | None, out: Path, steps: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        if db is None:
            db = str(Path(tmp) / "example.db")
            record(db, steps)
        refolded = replay(db, histories=(1, 2, 3, 4, 5), progress=False).fold
        for (run, agent), state in refolded.agents.items():
            smcs = {h: state.model.n_smcs(h) for h in state.model.histories}
            print(f"{run}/{agent}: SMCs per history length {smcs}")
        series = belief_over_time(db, histories=(1, 2, 3, 4, 5))
    means = {h: round(sum(v) / len(v), 3) for h, v in series.items() if v}
    print(f"mean belief in the object in front per h: {means}; plotted in {plot(series, out)}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", default=None, help="a log (default: record a short run)")
    parser.add_argument("--out", type=Path, default=Path("belief.png"))
    parser.add_argument("--steps", type=int, default=3000, help="steps to record (3000)")
    args = parser.parse_args()
    main(args.db, args.out, args.steps)

"""Group commit: the observations of many agents handled in one burst go to the log in one
transaction, and each action is published only after the commit that stored it."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import zenoh

from sct_model.events import ActionEvent, Event, ObsEvent, RunEvent
from sensorimotor.services import protocol
from sensorimotor.services.bus import BusSettings, open_session
from sensorimotor.services.service import SMCService
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import Receipt, Stream
from sensorimotor.store.replay import replay
from tests.waiting import CEILING_S, wait_until

AGENTS = 40


class CountingLog(SqlLog):
    """The SQLite log, counting its transactions and what each held."""

    sizes: list[int]

    def append(
        self, events: Sequence[Event], *, expected: Mapping[Stream, int] | None = None
    ) -> Receipt:
        self.sizes.append(len(events))
        return super().append(events, expected=expected)


def test_one_burst_of_many_agents_is_one_transaction(tmp_path: Path) -> None:
    published: list[tuple[str, int, int]] = []
    with (
        open_session(BusSettings()) as session,
        CountingLog.open(str(tmp_path / "log.db")) as log,
        SqlLog.open(str(tmp_path / "log.db")) as reader,
    ):
        assert isinstance(log, CountingLog)
        log.sizes = []

        def on_action(sample: zenoh.Sample) -> None:
            action = protocol.decode_event(sample.payload.to_bytes())
            assert isinstance(action, ActionEvent)
            stored = [  # published after its commit: it is in the log already
                e.seq
                for e in reader.read(agent=action.agent)
                if isinstance(e.event, ActionEvent) and e.event.t == action.t
            ]
            published.append((action.agent, action.t, len(stored)))

        sub = session.declare_subscriber("sct/*/action", on_action)
        try:
            with SMCService(session, log, service_id="g") as svc:
                svc.lock.acquire()  # hold the worker while all the messages queue up
                try:
                    for i in range(AGENTS):
                        run = RunEvent(
                            run="g",
                            agent=f"a{i}",
                            world="toy",
                            n_actions=3,
                            n_sensors=4,
                            histories=(1, 2),
                            seed=i,
                        )
                        session.put(f"sct/a{i}/run", protocol.encode_event(run))
                        obs = ObsEvent(run="g", agent=f"a{i}", t=0, s=i % 4)
                        session.put(f"sct/a{i}/obs", protocol.encode_event(obs))
                finally:
                    svc.lock.release()
                assert svc.wait_idle(CEILING_S)
                wait_until(lambda: len(published) >= AGENTS, f"{AGENTS} actions published")
        finally:
            sub.undeclare()
    # 40 runs, 40 observations and 40 actions: far fewer transactions than messages
    assert sum(log.sizes) == 3 * AGENTS
    assert len(log.sizes) <= 4, log.sizes
    assert sorted(a for a, _t, _s in published) == sorted(f"a{i}" for i in range(AGENTS))
    result = replay(str(tmp_path / "log.db"), verify=True, progress=False)
    assert result.fold.verify_stats()["share"] == 1.0
    assert all(found == 1 for _a, _t, found in published)

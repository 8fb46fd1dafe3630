"""The service's memory budget (issue 24, item 4): ended and replaced runs leave memory,
new runs are limited per key, per peer and by ``max_memory``, and the state reply is a bounded
page.  Driven through ``handle`` with a stub session (no zenoh) on a SQLite log."""

from __future__ import annotations

import gc
import tracemalloc
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from sct_model.events import EndEvent, ObsEvent, RunEvent
from sensorimotor.services import protocol
from sensorimotor.services.agent import AgentHost
from sensorimotor.services.limits import DEFAULT_LIMITS, Buckets, Limits
from sensorimotor.services.service import SMCService
from sensorimotor.services.state import PAGE, RUN_PAGE
from sensorimotor.store.log import SqlLog
from sensorimotor.store.replay import replay
from tests.services.test_service_edges import Query, Session

UNLIMITED = replace(DEFAULT_LIMITS, runs_per_key_s=0.0, runs_per_peer_s=0.0)
MIB = 1 << 20
BUDGET = 100 * MIB


def run_event(run: str, agent: str = "a", **sizes: Any) -> RunEvent:
    shape: dict[str, Any] = {"n_actions": 4, "n_sensors": 3, "histories": (1, 2), "seed": 1}
    return RunEvent(run=run, agent=agent, world="w", **(shape | sizes))


def send(svc: SMCService, event: Any) -> None:
    topic = protocol.KIND_TOPIC[event.kind]
    svc.handle(protocol.key(event.agent, topic), protocol.encode_event(event))


def test_ended_and_replaced_runs_leave_memory_and_answer_from_the_log(tmp_path: Path) -> None:
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        svc = SMCService(Session(), log, limits=UNLIMITED)  # type: ignore[arg-type]
        send(svc, run_event("one"))
        send(svc, ObsEvent(run="one", agent="a", t=0, s=1))
        send(svc, run_event("two"))  # replaces "one", which never ended
        send(svc, ObsEvent(run="two", agent="a", t=0, s=2))
        send(svc, EndEvent(run="two", agent="a"))
        assert svc.fold.agents == {}  # neither is in memory
        send(svc, run_event("two"))  # a retried announcement of an ended run: a duplicate
        send(svc, EndEvent(run="two", agent="a"))  # so is a repeated end
        assert svc.stats.duplicates == 2
        send(svc, run_event("two", seed=9))  # the same id with other settings: refused
        send(svc, ObsEvent(run="one", agent="a", t=1, s=0))  # a replaced run takes nothing
        assert svc.rejections.count("bad-event") == 1 and svc.rejections.count("no-run") == 1
        runs = {a["run"]: a for a in svc.state("a")["agents"]}  # folded from the log
        assert runs["two"]["ended"] and not runs["one"]["ended"] and runs["one"]["t"] == 0
        assert svc.state("a", run="one")["agents"][0]["steps"] == runs["one"]["steps"]
        assert replay(log, verify=True, use_snapshots=False).fold.verify_stats()["share"] == 1.0


@pytest.mark.parametrize(
    ("runs", "sizes", "steps"),
    [
        (10_000, {}, 2),
        # the largest shape the limits allow (2**60 keys of 2**62), 2,000 times
        (2_000, {"n_actions": 4096, "n_sensors": 4096, "histories": (1,)}, 1),
    ],
    ids=["10000-small", "2000-largest"],
)
def test_runs_on_one_key_stay_within_the_memory_budget(
    tmp_path: Path, runs: int, sizes: dict[str, Any], steps: int
) -> None:
    """Python's own allocations (tracemalloc: the fold, the slots, what is left of gone runs)
    after many runs on one key, each started, stepped and (every other one but the last) ended."""
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        svc = SMCService(Session(), log, limits=UNLIMITED)  # type: ignore[arg-type]
        svc._worker.in_burst = True  # as the worker does: bursts of messages, one commit each
        gc.collect()
        tracemalloc.start()
        try:
            before = tracemalloc.get_traced_memory()[0]
            for i in range(runs):
                run = f"run-{i:06d}"
                send(svc, run_event(run, **sizes))
                for t in range(steps):
                    send(svc, ObsEvent(run=run, agent="a", t=t, s=t % 3))
                if i % 2 == 0:
                    send(svc, EndEvent(run=run, agent="a"))
                if i % 128 == 0:
                    svc.committer.flush()
            svc.committer.flush()
            gc.collect()
            grown = tracemalloc.get_traced_memory()[0] - before
        finally:
            tracemalloc.stop()
        assert svc.stats.actions == runs * steps and svc.stats.rejected == 0
        assert svc.stats.logged == runs * (1 + 2 * steps) + runs // 2
        assert len(svc.fold.agents) == 1 and len(svc.host.gone) == runs - 1
        assert grown < BUDGET, f"{grown / MIB:.1f} MiB for {runs} runs"
        # the bound is far below what runs held in memory cost: the old service's growth
        per_run = grown / runs
        assert per_run < 2048, f"{per_run:.0f} bytes a gone run"


def test_new_runs_are_limited_per_key_and_per_peer() -> None:
    limits = replace(DEFAULT_LIMITS, runs_per_key_s=2.0, runs_burst=3, runs_per_peer_s=4.0)
    limits = replace(limits, peer_runs_burst=5)
    host = AgentHost(limits=limits, forgets=True)
    taken = [host.take(run_event(f"r{i}"), now=0.0).refusal is None for i in range(5)]
    assert taken == [True, True, True, False, False]  # a burst of 3, then the rate
    refusal = host.take(run_event("r9"), now=0.0).refusal
    assert refusal is not None and refusal.reason == "run-rate" and "2 a second" in refusal.why
    assert host.take(run_event("r10"), now=0.5).refusal is None  # a token a half second
    # a peer's runs over many keys: its own bucket (5), whatever each key has left
    by_peer = [
        host.take(run_event("p", agent=f"k{i}"), now=10.0, peer="z1").refusal is None
        for i in range(7)
    ]
    assert by_peer == [True] * 5 + [False] * 2
    assert host.take(run_event("p", agent="k9"), now=10.0, peer="z2").refusal is None


def test_buckets_are_bounded_and_refill() -> None:
    b = Buckets(rate=1.0, burst=2, max_keys=3)
    assert [b.take("x", 0.0) for _ in range(3)] == [True, True, False]
    assert b.take("x", 1.0) and not b.take("x", 1.0)
    for i in range(10):
        b.take(f"k{i}", 2.0)
    assert len(b) == 3
    with pytest.raises(ValueError, match="burst"):
        Buckets(rate=1.0, burst=0)
    with pytest.raises(ValueError, match="peer_runs_burst"):
        Limits(peer_runs_burst=0)


def test_a_full_memory_budget_refuses_new_runs_only(tmp_path: Path) -> None:
    limits = replace(UNLIMITED, max_memory=1)  # any process holds more than a byte
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        svc = SMCService(Session(), log, limits=limits)  # type: ignore[arg-type]
        send(svc, run_event("before"))
        svc._sweep()  # where the service looks at its memory
        send(svc, ObsEvent(run="before", agent="a", t=0, s=1))  # a running run goes on
        send(svc, run_event("after", agent="b"))
        assert svc.stats.actions == 1 and svc.rejections.count("memory") == 1
        assert "memory budget" in svc.rejections.as_dict()["memory"]["why"]


def test_the_state_reply_is_a_bounded_page_with_a_cursor(tmp_path: Path) -> None:
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        svc = SMCService(Session(), log, limits=UNLIMITED)  # type: ignore[arg-type]
        agents = [f"ag{i:03d}" for i in range(PAGE + 30)]
        for agent in agents:
            send(svc, run_event("r", agent=agent))
        first = svc.state()
        assert [a["agent"] for a in first["agents"]] == agents[:PAGE]
        assert first["next"] == agents[PAGE - 1]
        rest = svc.state(after=first["next"])
        assert [a["agent"] for a in rest["agents"]] == agents[PAGE:] and rest["next"] is None
        assert [a["agent"] for a in svc.state(limit=7)["agents"]] == agents[:7]
        # one agent's runs, the running one first, then those out of memory (the latest first)
        for i in range(RUN_PAGE + 4):
            send(svc, run_event(f"x{i:02d}", agent="many"))
        page = svc.state("many")
        runs = [a["run"] for a in page["agents"]]
        assert runs[0] == f"x{RUN_PAGE + 3:02d}" and page["agents"][0]["running"]
        assert len(runs) == RUN_PAGE and runs[1] == f"x{RUN_PAGE + 2:02d}"
        more = svc.state("many", after=page["next"])["agents"]
        assert [a["run"] for a in more] == ["x03", "x02", "x01", "x00"]
        # too large a page, a bad cursor or a bad payload: counted, not answered
        for payload in ({"limit": PAGE + 1}, {"limit": 0}, {"after": 5}, {"run": ["x"]}):
            query = Query("sct/*/state", protocol.encode(payload))
            svc.desk.answer(query)  # type: ignore[arg-type]
            assert query.replies == []
        assert svc.rejections.count("bad-query") == 4


def test_state_queries_are_rate_limited_per_peer(tmp_path: Path) -> None:
    limits = replace(UNLIMITED, state_per_peer_s=1.0)
    with SqlLog.open(str(tmp_path / "log.db")) as log:
        svc = SMCService(Session(), log, limits=limits)  # type: ignore[arg-type]
        send(svc, run_event("r"))
        queries = [Query("sct/a/state") for _ in range(5)]
        for query in queries:
            svc.desk.answer(query)  # type: ignore[arg-type]
        answered = sum(bool(q.replies) for q in queries)
        assert answered == 2  # a burst of two, then one a second
        assert svc.rejections.count("state-rate") == 3
        # another agent, and the list of agents, have allowances of their own
        others = [Query("sct/b/state"), Query("sct/*/state"), Query("sct/*/state")]
        others.append(Query("sct/*/state"))
        for query in others:
            svc.desk.answer(query)  # type: ignore[arg-type]
        assert [bool(q.replies) for q in others] == [True, True, True, False]


def test_serve_takes_a_memory_budget_and_refuses_a_bad_one(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from sensorimotor.cli.main import build_parser
    from sensorimotor.cli.serve import memory_size

    assert memory_size("2G") == 2 << 30 and memory_size("512MiB") == 512 << 20
    args = build_parser().parse_args(["serve", "--max-memory", "1.5G", "--runs-per-key", "0"])
    assert args.max_memory == 3 << 29 and args.runs_per_key == 0.0
    for bad, why in (("12M", "too small"), ("lots", "not a memory size"), ("nan", "not a")):
        with pytest.raises(SystemExit) as exit_:
            build_parser().parse_args(["serve", "--max-memory", bad])
        assert exit_.value.code == 2 and why in capsys.readouterr().err
    with pytest.raises(SystemExit):
        build_parser().parse_args(["serve", "--runs-per-key", "-1"])
    assert "out of range" in capsys.readouterr().err

"""MCAP export: read back with the MCAP reader, every event is there, with its schema, its
time and the derived belief and SMC channels; slices cut by kind, seq and time."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import pytest
from mcap.reader import make_reader

from sct_model import Fold
from sct_model.events import event_from_dict, event_to_dict
from sensorimotor.cli.main import main
from sensorimotor.store.log import SqlLog
from sensorimotor.store.logslice import LogSlice, read_slice
from tests.synthetic import decided_events, walk_events

STEPS = 300


@pytest.fixture
def db(tmp_path: Path) -> str:
    path = str(tmp_path / "log.db")
    with SqlLog.open(path) as log:
        events = list(walk_events(STEPS, episode=100, label_obs=True))
        for i in range(0, len(events), 50):  # several commits: several commit times
            log.append(events[i : i + 50])
        log.append(list(decided_events(60, run="decided", agent="agent2")))
    return path


def read_back(path: Path) -> tuple[dict[str, list[tuple[int, int, dict[str, object]]]], object]:
    """Messages per topic as (log_time, sequence, data), and the summary."""
    topics: dict[str, list[tuple[int, int, dict[str, object]]]] = defaultdict(list)
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            json.loads(schema.data)  # every schema is JSON
            topics[channel.topic].append(
                (message.log_time, message.sequence, json.loads(message.data))
            )
    return topics, summary


def test_every_event_is_there_with_its_time(db: str, tmp_path: Path) -> None:
    out = tmp_path / "log.mcap"
    assert main(["log", "export", "--db", db, "--out", str(out)]) == 0  # .mcap: MCAP
    topics, summary = read_back(out)
    with SqlLog.open(db, create=False) as log:
        stored = list(read_slice(log))
    exported = sorted(
        (
            data
            for name, msgs in topics.items()
            if name.startswith("/sct/events/")
            for _, _, data in msgs
        ),
        key=lambda d: d["seq"],  # type: ignore[arg-type,return-value]
    )
    assert len(exported) == len(stored)
    for item, data in zip(stored, exported, strict=True):
        assert data["seq"] == item.seq and data["at_ms"] == item.at_ms
        body = {k: v for k, v in data.items() if k not in ("seq", "at_ms")}
        assert event_from_dict(body) == item.event and body == event_to_dict(item.event)
    for name, msgs in topics.items():
        if name.startswith("/sct/events/"):
            kind = name.rsplit("/", 1)[1]
            assert all(d["kind"] == kind for _, _, d in msgs)
            # log time is the commit time; the MCAP sequence is the seq
            assert all(t == d["at_ms"] * 1_000_000 and q == d["seq"] for t, q, d in msgs)
    kinds = {name.rsplit("/", 1)[1] for name in topics if name.startswith("/sct/events/")}
    assert kinds == {"run", "obs", "action", "reward", "object", "phase", "end"}
    assert summary.statistics.message_count == sum(len(m) for m in topics.values())


def test_derived_channels_follow_the_fold(db: str, tmp_path: Path) -> None:
    out = tmp_path / "log.mcap"
    assert main(["log", "export", "--db", db, "--out", str(out)]) == 0
    topics, _ = read_back(out)
    for h in (1, 2, 3):
        for label in ("cup", "ball"):
            assert f"/sct/agent1/belief/h{h}/{label}" in topics
        assert f"/sct/agent1/smcs/h{h}" in topics
    # belief of the last observation: what the fold of the whole log says
    with SqlLog.open(db, create=False) as log:
        fold = Fold()
        for item in read_slice(log, LogSlice(run="run1")):
            fold.apply(item.event)
    model = fold.state("run1", "agent1").model
    for h in (1, 2, 3):
        for label, value in model.belief_values(h).items():
            assert topics[f"/sct/agent1/belief/h{h}/{label}"][-1][2]["value"] == value
    # a belief message per observation and object met (both by the second episode)
    obs = [d["seq"] for *_, d in topics["/sct/events/obs"] if d["agent"] == "agent1"]
    for label in ("cup", "ball"):
        seqs = [d["seq"] for *_, d in topics[f"/sct/agent1/belief/h1/{label}"]]
        assert set(seqs) <= set(obs) and set(obs[-200:]) <= set(seqs)
    # SMC counts after every 100th observation, growing
    counts = [d["value"] for _, _, d in topics["/sct/agent1/smcs/h1"]]
    assert counts == sorted(counts) and counts[-1] > 0


def test_a_slice_keeps_only_its_events(db: str, tmp_path: Path) -> None:
    out = tmp_path / "part.mcap"
    code = main(
        [
            "log",
            "export",
            "--db",
            db,
            "--out",
            str(out),
            "--kind",
            "obs,reward",
            "--first-seq",
            "100",
            "--last-seq",
            "400",
            "--agent",
            "agent1",
        ]
    )
    assert code == 0
    topics, _ = read_back(out)
    events = [d for k, m in topics.items() if k.startswith("/sct/events/") for *_, d in m]
    assert events and {d["kind"] for d in events} == {"obs", "reward"}
    assert all(100 <= d["seq"] <= 400 and d["agent"] == "agent1" for d in events)  # type: ignore[operator]
    belief = topics["/sct/agent1/belief/h1/cup"]
    assert {d["seq"] for *_, d in belief} <= {d["seq"] for d in events if d["kind"] == "obs"}

    plain = tmp_path / "plain.mcap"
    assert main(["log", "export", "--db", db, "--out", str(plain), "--no-derived"]) == 0
    assert all(k.startswith("/sct/events/") for k in read_back(plain)[0])


def test_jsonl_export_filters_by_time_and_kind(
    db: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with SqlLog.open(db, create=False) as log:
        stored = list(read_slice(log))
    middle = stored[len(stored) // 2].at_ms
    capsys.readouterr()
    assert main(["log", "export", "--db", db, "--since", str(middle / 1000), "--kind", "obs"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    expected = [s.seq for s in stored if s.at_ms >= middle and s.event.kind == "obs"]
    assert [d["seq"] for d in lines] == expected and expected


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--kind", "obs,,reward"], "--kind 'obs,,reward'; allowed: comma-separated kinds"),
        (["--kind", "step"], "event kind(s) step; allowed: obs, action"),
        (["--since", "soon"], "--since 'soon'; allowed: an ISO 8601 time"),
        (["--first-seq", "9", "--last-seq", "3"], "seq range 9..3 is empty"),
        (["--format", "mcap"], "--format mcap writes a binary file; give it with --out"),
    ],
)
def test_bad_export_flags_say_what_is_allowed(
    db: str, argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["log", "export", "--db", db, *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_a_bad_number_is_refused_as_the_flags_are_parsed(
    db: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["log", "export", "--db", db, "--out", "x.mcap", "--derive-every", "0"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "argument --derive-every: 0 is out of range; allowed: an integer >= 1" in err


def test_info_gives_durations_and_rates_per_run(
    db: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["log", "info", "--db", db, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    runs = {r["run"]: r for r in info["run_rates"]}
    assert set(runs) == {"run1", "decided"}
    run1 = runs["run1"]
    assert run1["steps"] == STEPS + 3  # an obs per step, and one closing each episode
    assert run1["duration_s"] == (run1["last_at_ms"] - run1["first_at_ms"]) / 1000
    if run1["duration_s"] > 0:
        assert run1["steps_per_s"] == pytest.approx(run1["steps"] / run1["duration_s"])
    assert main(["log", "info", "--db", db]) == 0
    assert "steps/s" in capsys.readouterr().out


def test_in_memory_export_keeps_seq_and_filters_by_kind() -> None:
    import io

    from sensorimotor.store.errors import LogError
    from sensorimotor.store.jsonl import export_jsonl
    from sensorimotor.store.recorder import InMemoryRecorder

    recorder = InMemoryRecorder()
    recorder.append(list(walk_events(20, label_obs=True)))
    out = io.StringIO()
    n = export_jsonl(recorder, out, part=LogSlice(kinds=frozenset({"action"}), first_seq=10))
    lines = [json.loads(x) for x in out.getvalue().splitlines()]
    assert n == len(lines) > 0 and all(d["kind"] == "action" and d["seq"] >= 10 for d in lines)
    assert all("at_ms" not in d for d in lines)  # this recorder keeps no commit times
    with pytest.raises(LogError, match="time filters need an SQL log"):
        export_jsonl(recorder, io.StringIO(), part=LogSlice(since_ms=0))


def test_object_names_with_spaces_make_plain_topics(tmp_path: Path) -> None:
    db = str(tmp_path / "spaces.db")
    with SqlLog.open(db) as log:
        log.append(list(walk_events(120, episode=40, objects=("small can", "box"), label_obs=True)))
    out = tmp_path / "spaces.mcap"
    assert main(["log", "export", "--db", db, "--out", str(out)]) == 0
    topics, _ = read_back(out)
    messages = topics["/sct/agent1/belief/h2/small_can"]
    assert messages and all(d["object"] == "small can" for *_, d in messages)

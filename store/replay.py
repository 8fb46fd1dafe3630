"""Replay: fold a log (all of it, a prefix up to seq N, one run, one agent) into a fresh
:class:`~sct_model.fold.Fold` with any history lengths and belief settings.

The fast path reads the log as numpy columns (:mod:`store.scan`) and folds each stretch of
obs/action/reward events of one agent with ``Fold.apply_columns``; every other event goes
through ``Fold.apply`` at its place.  Agents are independent, so each agent's events are
folded in seq order, agent after agent (in the order of their first event).  With
``verify=True`` every event goes through ``Fold.apply``, which recomputes each recorded
decision from the state before it (the determinism check).  A snapshot of the same fold
version and scope, when there is one, replaces the prefix it covers.

An event the fold refuses (in a log written before the write-time rule, or by raw SQL) is
skipped and counted (``ReplayResult.skipped``), so that a log never keeps a replay or the
service from starting; ``strict=True`` raises :class:`LogError` naming it instead.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from sct_model.belief import BeliefConfig
from sct_model.events import Kind, ObjectEvent
from sct_model.fold import Fold, FoldError, StepColumns
from sensorimotor.store.codec import COLUMN_VERSIONS
from sensorimotor.store.errors import BrokenEvent, LogError
from sensorimotor.store.log import SqlLog
from sensorimotor.store.recorder import Recorder
from sensorimotor.store.scan import NotPacked, Scan, scan_log, stream_scan
from sensorimotor.store.snapshots import load_snapshot, save_snapshot, scope_of

DEFAULT_BELIEF = BeliefConfig()
MIN_CHUNK = 20_000
"""Fewest steps folded between two timeline samples (each cut costs the fold a merge)."""


@dataclass
class ReplayResult:
    """A replayed fold and how it was made."""

    fold: Fold
    last_seq: int
    """The last seq covered (the log's last, or ``upto``)."""
    folded: int
    """Events folded by this replay (those after the snapshot, if one was used)."""
    snapshot_seq: int | None
    """The seq of the snapshot the replay started from, None for a full replay."""
    vectorized: bool
    seconds: float
    timeline: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    skipped: list[tuple[int, str]] = field(default_factory=list)
    """(seq, reason) of every event the fold refused and the replay skipped."""
    """Per agent ("run/agent"): coarse belief samples, each {events (folded so far by this
    replay), episode, t, object (the current object label), belief: {h: {label: p}}, and
    with a mixture belief belief_mix: {label: p}}."""

    def report(self) -> dict[str, Any]:
        """A JSON-ready summary: per agent and h the distinct SMCs and contexts, the belief
        timeline, the determinism share (when verified)."""
        out: dict[str, Any] = {
            "last_seq": self.last_seq,
            "folded_events": self.folded,
            "snapshot_seq": self.snapshot_seq,
            "seconds": round(self.seconds, 3),
            "version_tag": self.fold.version_tag,
            "agents": self.fold.summary()["agents"],
            "timeline": self.timeline,
        }
        if self.fold.verify:
            out["determinism"] = self.fold.verify_stats()
        if self.skipped:
            out["skipped"] = {
                "count": len(self.skipped),
                "first": [{"seq": seq, "reason": why} for seq, why in self.skipped[:10]],
            }
        return out


def replay(
    source: SqlLog | Recorder | str | None = None,
    *,
    histories: Sequence[int] | None = None,
    belief: BeliefConfig | None = DEFAULT_BELIEF,
    upto: int | None = None,
    run: str | None = None,
    agent: str | None = None,
    verify: bool = False,
    use_snapshots: bool = True,
    save: bool = False,
    vectorized: bool = True,
    progress: bool | None = None,
    timeline_points: int = 0,
    strict: bool = False,
    overlap: bool = True,
) -> ReplayResult:
    """Fold the events of ``source`` (a log, a recorder, or a ``--db`` value) with
    ``upto``/``run``/``agent`` as filters into ``Fold(histories, belief, verify)``.

    ``use_snapshots``: start from the latest valid snapshot (never with ``verify``, which
    must see every decision); ``save``: store a snapshot of the result.  ``progress``: a
    rich progress bar (None: only when stdout is a terminal).  ``timeline_points``: record
    about that many belief samples per agent (0: none; sampling cuts the vectorized fold
    into more pieces, so it costs a little).  ``strict``: an event the fold refuses raises
    :class:`LogError` (default: it is skipped and listed in ``ReplayResult.skipped``); a
    strict replay ignores snapshots, which may cover skipped events.  ``overlap``: the rows of
    a log (or selection) of one stream in a SQLite file are folded while a thread reads the
    next ones (:class:`~store.scan.StreamScan`); the result is the same."""
    if isinstance(source, str) or source is None:
        with SqlLog.open(source, create=False) as log:
            return replay(
                log,
                histories=histories,
                belief=belief,
                upto=upto,
                run=run,
                agent=agent,
                verify=verify,
                use_snapshots=use_snapshots,
                save=save,
                vectorized=vectorized,
                progress=progress,
                timeline_points=timeline_points,
                strict=strict,
                overlap=overlap,
            )
    started = time.perf_counter()
    if strict:  # a snapshot may cover events a replay skipped: look at every event
        use_snapshots = False
    fresh = Fold(histories, belief, verify)
    if isinstance(source, SqlLog) and vectorized and not verify:
        scope = scope_of(run, agent)
        fold, since = fresh, 0
        if use_snapshots:
            found = load_snapshot(source, fresh.version_tag, scope=scope, upto=upto)
            if found is not None:
                since, fold = found
        show = sys.stdout.isatty() if progress is None else progress
        with _progress(show) as bar:
            try:
                result = None
                if overlap:
                    try:
                        result = _replay_stream(
                            source, fold, since, upto, run, agent, bar, timeline_points
                        )
                    except NotPacked:  # fold it again, from its start, the ordinary way
                        fold, since = Fold(histories, belief, verify), 0
                        if use_snapshots:
                            found = load_snapshot(source, fold.version_tag, scope=scope, upto=upto)
                            if found is not None:
                                since, fold = found
                if result is None:
                    result = _replay_columns(
                        source, fold, since, upto, run, agent, bar, timeline_points
                    )
            except (FoldError, BrokenEvent):
                result = None  # find the failing event (and its seq) the slow way
        if result is not None:
            result.seconds = time.perf_counter() - started
            if save and result.folded:
                save_snapshot(source, result.fold, result.last_seq, scope=scope)
            return result
    fold = Fold(histories, belief, verify)
    result = _replay_events(source, fold, upto, run, agent, timeline_points, strict)
    result.seconds = time.perf_counter() - started
    if save and isinstance(source, SqlLog) and not verify and result.folded:
        save_snapshot(source, result.fold, result.last_seq, scope=scope_of(run, agent))
    return result


def _replay_events(
    source: SqlLog | Recorder,
    fold: Fold,
    upto: int | None,
    run: str | None,
    agent: str | None,
    timeline_points: int,
    strict: bool = False,
) -> ReplayResult:
    """Every event through ``Fold.apply``; one the fold refuses is skipped (``strict``: an
    error naming its seq)."""
    end = source.last_seq() if upto is None else min(upto, source.last_seq())
    timeline = _Timeline(fold, timeline_points, end)
    folded = 0
    skipped: list[tuple[int, str]] = []
    if isinstance(source, SqlLog) and not strict:  # a row raw SQL made: skipped alike
        events = source.read(
            0, upto, run=run, agent=agent, on_broken=lambda seq, why: skipped.append((seq, why))
        )
    else:
        events = source.read(0, upto, run=run, agent=agent)
    for stored in events:
        event = stored.event
        try:
            fold.apply(event)
        except FoldError as exc:
            if strict:
                raise LogError(f"event seq {stored.seq}: {exc}") from None
            skipped.append((stored.seq, str(exc)))
            continue
        folded += 1
        if folded % timeline.every == 0:
            timeline.sample(event.run, event.agent, folded)
    points = timeline.finish(folded)
    return ReplayResult(fold, max(end, 0), folded, None, False, 0.0, points, skipped)


def _replay_columns(
    log: SqlLog,
    fold: Fold,
    since: int,
    upto: int | None,
    run: str | None,
    agent: str | None,
    bar: _Bar,
    timeline_points: int,
) -> ReplayResult:
    total = max(0, (log.last_seq() if upto is None else upto) - since)
    bar.start("reading", total)
    scan = scan_log(log, since=since, upto=upto, run=run, agent=agent, progress=bar.advance)
    bar.start("folding", len(scan))
    timeline = _Timeline(fold, timeline_points, len(scan))
    event_index = np.cumsum(scan.decoded) - 1
    done = 0
    # object events of a column version fold inside a stretch (their label is a
    # column); every other decoded event ends the stretch and goes through Fold.apply
    breaks = scan.decoded & ~_object_rows(scan)
    for rows in _stream_rows(scan):
        decoded_at = rows[breaks[rows]]
        bounds = np.searchsorted(rows, decoded_at)
        lo = 0
        for b, row in zip(bounds.tolist(), decoded_at.tolist(), strict=True):
            done = _fold_stretch(fold, scan, rows[lo:b], done, bar, timeline)
            fold.apply(scan.events[int(event_index[row])].event)
            done += 1
            bar.advance(1)
            lo = b + 1
        done = _fold_stretch(fold, scan, rows[lo:], done, bar, timeline)
    points = timeline.finish(done)
    return ReplayResult(fold, scan.last_seq, len(scan), since or None, True, 0.0, points)


def _replay_stream(
    log: SqlLog,
    fold: Fold,
    since: int,
    upto: int | None,
    run: str | None,
    agent: str | None,
    bar: _Bar,
    timeline_points: int,
) -> ReplayResult | None:
    """:func:`_replay_columns` for one stream, folding the rows read so far while a thread
    reads the next (None where that does not apply): the same cuts, so the same fold and
    timeline.  A stretch of step rows is folded in chunks of ``timeline.every`` rows counted
    from its start; a decoded row other than an object event ends it and goes through
    ``Fold.apply``."""
    scan = stream_scan(log, since=since, upto=upto, run=run, agent=agent)
    if scan is None:
        return None
    try:
        n = scan.rows
        bar.start("folding", n)
        timeline = _Timeline(fold, timeline_points, n)
        every = timeline.every
        run_name, agent_name = scan.stream
        done = pos = 0  # rows folded, the next row
        seen = 0  # decoded rows (kinds 4-7) before pos
        decoded = np.zeros(0, np.int64)  # positions of the decoded rows read so far
        taken = 0  # windows whose decoded rows are in ``decoded``
        object_code = Kind.OBJECT
        while pos < n:
            end = min(n, pos + every)  # stretches are cut every `every` rows from their start
            scan.wait(end)
            new = scan.decoded_parts(taken)
            if new:
                decoded = np.concatenate([decoded, *new])
                taken += len(new)
            ahead = decoded[seen:]
            ahead = ahead[ahead < end]
            breaks = ahead[scan.kind[ahead] != object_code]
            stop = int(breaks[0]) if len(breaks) else end
            if stop > pos:
                cols = _columns_of(scan.kind, scan.t, scan.x, scan.label, scan.labels, pos, stop)
                fold.apply_columns(run_name, agent_name, cols)
                done += stop - pos
                bar.advance(stop - pos)
                timeline.sample(run_name, agent_name, done)
            seen += int(np.count_nonzero(ahead < stop))
            if len(breaks):
                fold.apply(scan.events[seen].event)
                seen += 1
                done += 1
                bar.advance(1)
                pos = stop + 1
            else:
                pos = stop
        if scan.finish() != n or len(decoded) + sum(map(len, scan.decoded_parts(taken))) != len(
            scan.events
        ):
            raise LogError(f"{log.where}: the log changed while it was being read")
        points = timeline.finish(done)
        return ReplayResult(fold, scan.last_seq, n, since or None, True, 0.0, points)
    finally:
        scan.close()


def _stream_rows(scan: Scan) -> Iterator[npt.NDArray[np.intp]]:
    """Row positions of each stream, streams in the order of their first row."""
    n = len(scan)
    if n == 0:
        return
    stream = scan.stream
    if int(stream.min()) == int(stream.max()):
        yield np.arange(n)
        return
    order = np.argsort(stream, kind="stable")
    sorted_streams = stream[order]
    cuts = np.flatnonzero(np.diff(sorted_streams)) + 1
    groups = np.split(order, cuts)
    groups.sort(key=lambda g: int(g[0]))
    yield from groups


def _fold_stretch(
    fold: Fold,
    scan: Scan,
    rows: npt.NDArray[np.intp],
    done: int,
    bar: _Bar,
    timeline: _Timeline,
) -> int:
    """Fold step rows (one stream, no decoded row among them) with ``apply_columns``, in
    chunks of ``timeline.every`` rows; the number of rows folded so far after them."""
    if len(rows) == 0:
        return done
    run, agent = scan.streams[int(scan.stream[rows[0]])]
    for lo in range(0, len(rows), timeline.every):
        part = rows[lo : lo + timeline.every]
        fold.apply_columns(run, agent, _columns(scan, part))
        done += len(part)
        bar.advance(len(part))
        timeline.sample(run, agent, done)
    return done


def _object_rows(scan: Scan) -> npt.NDArray[np.bool_]:
    """Rows of object events whose stored columns say all there is to say about them."""
    rows: npt.NDArray[np.bool_] = np.asarray(scan.kind == Kind.OBJECT, dtype=bool)
    if rows.any():
        index = np.cumsum(scan.decoded) - 1
        for row in np.flatnonzero(rows).tolist():
            event = scan.events[int(index[row])].event
            if not isinstance(event, ObjectEvent) or event.v not in COLUMN_VERSIONS:
                rows[row] = False
    return rows


def _columns(scan: Scan, rows: npt.NDArray[np.intp]) -> StepColumns:
    return _step_columns(scan.kind[rows], scan.t[rows], scan.x[rows], scan.label[rows], scan.labels)


def _columns_of(
    kind: npt.NDArray[np.int8],
    t: npt.NDArray[np.int64],
    x: npt.NDArray[np.int64],
    label: npt.NDArray[np.int32],
    labels: dict[int, str],
    lo: int,
    hi: int,
) -> StepColumns:
    return _step_columns(kind[lo:hi].copy(), t[lo:hi].copy(), x[lo:hi].copy(), label[lo:hi], labels)


def _step_columns(
    kind: npt.NDArray[np.int8],
    t: npt.NDArray[np.int64],
    x: npt.NDArray[np.int64],
    label: npt.NDArray[np.int32],
    labels: dict[int, str],
) -> StepColumns:
    obj = np.full(len(kind), -1, dtype=np.int32)
    named = ((kind == Kind.OBS) | (kind == Kind.OBJECT)) & (label > 0)
    names: tuple[str, ...] = ()
    if named.any():
        ids = label[named]
        unique = np.unique(ids)
        obj[named] = np.searchsorted(unique, ids).astype(np.int32)
        names = tuple(labels[int(i)] for i in unique.tolist())
    return StepColumns(
        kind=kind,  # the stored codes are the model's kinds
        t=t,
        value=x,
        obj=obj,
        labels=names,
    )


class _Timeline:
    """Coarse belief samples per agent: at the end of every stretch of steps (before each
    object, phase, ... event), every ``every`` folded events, and at the end; thinned to
    about ``points`` per agent.  ``points`` = 0 records nothing."""

    def __init__(self, fold: Fold, points: int, total: int) -> None:
        self.fold = fold
        self.wanted = max(0, points)
        self.every = max(MIN_CHUNK, total // points) if points > 0 else max(total, 1)
        self._series: dict[str, list[dict[str, Any]]] = {}

    def sample(self, run: str, agent: str, events: int) -> None:
        if not self.wanted:
            return
        state = self.fold.agents.get((run, agent))
        if state is None:
            return
        model = state.model
        belief = {str(h): model.belief_values(h) for h in model.histories}
        if not any(belief.values()):
            return  # no object met yet: nothing to believe
        series = self._series.setdefault(f"{run}/{agent}", [])
        if series and series[-1]["events"] == events:
            return
        series.append(
            {
                "events": events,
                "episode": model.episodes,
                "t": state.t,
                "object": state.object,
                "belief": belief,
                **({"belief_mix": model.belief_values("mix")} if model.mixture_belief else {}),
            }
        )

    def finish(self, events: int) -> dict[str, list[dict[str, Any]]]:
        for run, agent in self.fold.agents:
            self.sample(run, agent, events)
        out = {}
        for name, series in self._series.items():
            if len(series) > self.wanted:
                keep = np.unique(np.linspace(0, len(series) - 1, self.wanted).round().astype(int))
                series = [series[i] for i in keep.tolist()]
            out[name] = series
        return out


class _Bar:
    """A rich progress bar, or nothing."""

    def __init__(self, progress: Any | None) -> None:
        self._progress = progress
        self._task: Any = None

    def start(self, what: str, total: int) -> None:
        if self._progress is None:
            return
        if self._task is not None:
            self._progress.remove_task(self._task)
        self._task = self._progress.add_task(what, total=max(total, 1))

    def advance(self, n: int) -> None:
        if self._progress is not None and self._task is not None:
            self._progress.advance(self._task, n)


@contextmanager
def _progress(show: bool) -> Iterator[_Bar]:
    if not show:
        yield _Bar(None)
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
    )

    with Progress(
        TextColumn("{task.description:>8}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        transient=True,
    ) as progress:
        yield _Bar(progress)

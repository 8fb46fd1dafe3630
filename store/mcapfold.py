"""The values of an export's derived channels (``store/mcap.py``), from a log's rows by the
column fold: per stream, each stretch of obs, action, reward and object rows that folds from
its columns exactly as its events do goes through ``Fold.apply_columns_traced`` (the belief
and distinct SMCs after every observation in one batch); every other row, and a stretch that
does not fold so, is made an event and goes through ``Fold.apply``, the model read after each
observation, as the export by events does.

A stretch folds from its columns where its rows are of a column version
(:func:`~sensorimotor.store.codec.column_versions`), every action is one the mask of the
observation before it allows (the column fold reads no masks), an action that names its
episode names the one the stream is in, and ``Fold.apply_columns_traced`` takes it.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np
import numpy.typing as npt

from sct_model.counts import distinct
from sct_model.events import Kind, ObsEvent
from sct_model.fold import Fold, FoldError, Position, StepColumns
from sct_model.trajectory import Trajectory
from sensorimotor.store.codec import column_versions
from sensorimotor.store.mcaptopics import DerivedMessages
from sensorimotor.store.recorder import stored_from_row

IntArray = npt.NDArray[np.int64]

_STEP_KINDS = (int(Kind.OBS), int(Kind.ACTION), int(Kind.REWARD), int(Kind.OBJECT))
MOST_MASKS = 4096
"""Payloads whose masks are kept (an observation's raw values make most payloads new)."""


@dataclass
class PageDerived:
    """The derived messages of a page's observations: per observation row that has any (the
    rows of one stream in order, stream after stream), how many; then every message's topic
    and bytes, in the same order (:class:`~sensorimotor.store.mcaptopics.DerivedMessages`)."""

    rows: list[int] = field(default_factory=list)
    counts: list[int] = field(default_factory=list)
    topics: list[str] = field(default_factory=list)
    data: list[bytes] = field(default_factory=list)


@dataclass
class _Stream:
    messages: DerivedMessages
    seen: int = 0
    """Observations of the stream written so far."""
    smcs: list[int] | None = None
    """``n_smcs(h)`` per h while only column stretches folded since it was read."""
    layouts: dict[tuple[int, bool, bool], list[str]] = field(default_factory=dict)
    """The topics of the messages after an observation, by objects known, belief, SMCs."""

    def topics(
        self, histories: Sequence[int], labels: Sequence[str], belief: bool, smcs: bool
    ) -> list[str]:
        """The topics of :meth:`DerivedMessages.after`'s messages, in its order."""
        key = (len(labels), belief, smcs)
        out = self.layouts.get(key)
        if out is None:
            out = self.layouts[key] = []
            for h in histories:
                if belief:
                    out.extend(self.messages.belief_topic(h, label) for label in labels)
                if smcs:
                    out.append(self.messages.smcs_topic(h))
        return out


@dataclass
class DerivedFold:
    """The fold of an export's rows, page after page, and what it derives."""

    derive_every: int
    smcs_every: int
    fold: Fold = field(default_factory=Fold)
    _streams: dict[tuple[str, str], _Stream] = field(default_factory=dict)
    _masks: dict[str, tuple[bool, ...] | None] = field(default_factory=dict)

    def _mask(self, payload: str) -> tuple[bool, ...] | None:
        """The mask of an observation's payload (None: not a list of booleans, which the
        event's own checks name)."""
        if payload in self._masks:
            return self._masks[payload]
        found = self._parse_mask(payload)
        if len(self._masks) < MOST_MASKS:
            self._masks[payload] = found
        return found

    @staticmethod
    def _parse_mask(payload: str) -> tuple[bool, ...] | None:
        try:
            fields = msgspec.json.decode(payload)
        except msgspec.DecodeError:
            fields = None
        mask = fields.get("mask") if isinstance(fields, dict) else None
        if isinstance(mask, list) and all(type(b) is bool for b in mask):
            return tuple(mask)
        return None

    def page(
        self,
        rows: Sequence[Sequence[Any]],
        names: Mapping[int, tuple[str, str]],
        labels: Mapping[int, str],
        kept: Sequence[bool],
    ) -> PageDerived:
        """Fold the rows of a page; the derived messages after its observation rows (of
        those ``kept``, the written ones).  A row the fold refuses raises :class:`Refused`
        with its seq (the first in seq order)."""
        n = len(rows)
        out = PageDerived()
        if n == 0:
            return out
        seq_c, sid_c, kind_c, v_c, t_c, x_c, lid_c, payload_c, ep_c, _at = zip(*rows, strict=True)
        sid = np.fromiter(sid_c, dtype=np.int64, count=n)
        kind = np.fromiter(kind_c, dtype=np.int64, count=n)
        v = np.fromiter(v_c, dtype=np.int64, count=n)
        columnar = np.isin(kind, _STEP_KINDS) & np.isin(v, column_versions())
        mask_id = np.full(n, -1, dtype=np.int64)
        distinct: dict[tuple[bool, ...], int] = {}
        for i, p in enumerate(payload_c):
            if p is not None and kind_c[i] == Kind.OBS and "mask" in p:
                mask = self._mask(p)
                if mask is None:
                    columnar[i] = False
                else:
                    mask_id[i] = distinct.setdefault(mask, len(distinct))
        cols = _PageColumns(
            seq=np.fromiter(seq_c, dtype=np.int64, count=n),
            kind=kind,
            v=v,
            t=np.fromiter(t_c, dtype=np.int64, count=n),
            x=np.fromiter(x_c, dtype=np.int64, count=n),
            label=np.fromiter((lid or 0 for lid in lid_c), dtype=np.int64, count=n),
            ep=np.fromiter(ep_c, dtype=np.int64, count=n),
            kept=np.asarray(kept, dtype=bool),
            mask_id=mask_id,
            masks=list(distinct),
        )
        errors: list[tuple[int, FoldError]] = []
        order = np.argsort(sid, kind="stable")
        cuts = np.flatnonzero(np.diff(sid[order])) + 1
        for at in np.split(order, cuts):
            stream = names.get(int(sid[at[0]]))
            if stream is None:  # (the export's lines named it already)
                continue
            try:
                self._stream(stream, at, columnar[at], cols, rows, names, labels, out)
            except Refused as refused:
                errors.append((refused.seq, refused.error))
        if errors:
            seq, error = min(errors, key=lambda e: e[0])
            raise Refused(seq, error)
        return out

    def _stream(
        self,
        stream: tuple[str, str],
        at: IntArray,
        columnar: npt.NDArray[np.bool_],
        cols: _PageColumns,
        rows: Sequence[Sequence[Any]],
        names: Mapping[int, tuple[str, str]],
        labels: Mapping[int, str],
        out: PageDerived,
    ) -> None:
        """Fold one stream's rows of a page (``at``: their indices), stretch by stretch."""
        state = self._streams.get(stream)
        if state is None:
            state = self._streams[stream] = _Stream(DerivedMessages(*stream))
        edges = np.flatnonzero(np.diff(columnar.astype(np.int8))) + 1
        bounds = [0, *edges.tolist(), len(at)]
        for lo, hi in itertools.pairwise(bounds):
            part = at[lo:hi]
            if columnar[lo] and self._columns(stream, state, part, cols, rows, names, labels, out):
                continue
            state.smcs = None
            for i in part.tolist():
                self._event(stream, state, i, rows[i], names, labels, bool(cols.kept[i]), out)

    def _columns(
        self,
        stream: tuple[str, str],
        state: _Stream,
        part: IntArray,
        cols: _PageColumns,
        rows: Sequence[Sequence[Any]],
        names: Mapping[int, tuple[str, str]],
        labels: Mapping[int, str],
        out: PageDerived,
    ) -> bool:
        """Fold a stretch of column rows at once, if it folds so (False: nothing done)."""
        fold = self.fold
        try:
            position = fold.position(*stream)
        except FoldError as exc:  # no run event before
            raise Refused(int(cols.seq[part[0]]), exc) from None
        kind, t = cols.kind[part], cols.t[part]
        is_obs = kind == Kind.OBS
        if not self._allowed(position, part, kind, cols):
            return False
        named = (cols.ep[part] != 0) & (kind == Kind.ACTION) & (cols.v[part] >= 2)
        if named.any():
            episode = position.episode + np.cumsum(is_obs & (t == 0))
            if (cols.ep[part][named] != episode[named]).any():
                return False
        trajectory = fold.apply_columns_traced(
            *stream, _step_columns(kind, t, cols.x[part], cols.label[part], labels), state.smcs
        )
        if trajectory is None:
            return False
        obs_rows = part[is_obs]
        if len(obs_rows):
            last = stored_from_row(rows[int(obs_rows[-1])][:9], names, labels).event
            assert isinstance(last, ObsEvent)
            fold.recall(last)  # its raw values and mask, which the columns do not hold
            state.smcs = trajectory.smcs[-1].tolist()
        self._trajectory(stream, state, obs_rows, cols, trajectory, out)
        return True

    @staticmethod
    def _allowed(position: Position, part: IntArray, kind: IntArray, cols: _PageColumns) -> bool:
        """Whether each action of a stretch is one the mask in force allows (that of the
        latest observation before it), and each mask has one entry per action."""
        n_actions = position.run.n_actions
        ids = cols.mask_id[part]
        is_obs = kind == Kind.OBS
        used = distinct(np.sort(ids[is_obs & (ids >= 0)])).tolist()
        if any(len(cols.masks[u]) != n_actions for u in used):
            return False
        acts = np.flatnonzero(kind == Kind.ACTION)
        if not len(acts):
            return True
        a = cols.x[part[acts]]
        if (a < 0).any() or (a >= n_actions).any():
            return False
        # the mask in force at each action: that of the latest observation before it
        latest = np.maximum.accumulate(np.where(is_obs, np.arange(len(part)), -1))[acts]
        early = latest < 0
        mask = position.mask
        if early.any() and mask is not None and not all(mask[x] for x in a[early].tolist()):
            return False
        table = np.ones((len(cols.masks) + 1, n_actions), dtype=bool)  # the last: no mask
        for u in used:
            table[u] = cols.masks[u]
        later = ~early
        return bool(table[ids[latest[later]], a[later]].all())

    def _trajectory(
        self,
        stream: tuple[str, str],
        state: _Stream,
        obs_rows: IntArray,
        cols: _PageColumns,
        trajectory: Trajectory,
        out: PageDerived,
    ) -> None:
        """The derived values of the written observations of a folded stretch."""
        written = np.flatnonzero(cols.kept[obs_rows])
        if not len(written):
            return
        seen = state.seen + np.arange(len(written))
        state.seen += len(written)
        belief = seen % self.derive_every == 0
        smcs = seen % self.smcs_every == 0
        some = belief | smcs
        chosen = written[some]
        if not len(chosen):
            return
        objects = trajectory.objects
        histories = self.fold.state(*stream).model.histories
        columns = [[r[chosen, o].tolist() for o in range(len(objects))] for r in trajectory.belief]
        rows = obs_rows[chosen]
        counts = trajectory.smcs[chosen].tolist()
        after = state.messages.after_many(
            cols.t[rows].tolist(),
            cols.seq[rows].tolist(),
            objects,
            trajectory.known[chosen].tolist(),
            columns,
            belief[some].tolist(),
            counts,
            smcs[some].tolist(),
        )
        for k, b, s in zip(
            trajectory.known[chosen].tolist(),
            belief[some].tolist(),
            smcs[some].tolist(),
            strict=True,
        ):
            topics = state.topics(histories, objects[:k], b, s)
            out.topics.extend(topics)
            out.counts.append(len(topics))
        out.rows.extend(rows.tolist())
        out.data.extend(after)

    def _event(
        self,
        stream: tuple[str, str],
        state: _Stream,
        i: int,
        row: Sequence[Any],
        names: Mapping[int, tuple[str, str]],
        labels: Mapping[int, str],
        kept: bool,
        out: PageDerived,
    ) -> None:
        """Fold one row as its event (the export by events' way)."""
        event = stored_from_row(row[:9], names, labels).event
        try:
            self.fold.apply(event)
        except FoldError as exc:
            raise Refused(int(row[0]), exc) from None
        if not kept or type(event) is not ObsEvent:
            return
        n = state.seen
        state.seen = n + 1
        belief, smcs = n % self.derive_every == 0, n % self.smcs_every == 0
        if not (belief or smcs):
            return
        model = self.fold.state(*stream).model
        beliefs = [model.belief_values(h) for h in model.histories]
        labels_now = tuple(beliefs[0]) if beliefs else ()
        data = state.messages.after(
            event.t,
            int(row[0]),
            labels_now,
            [list(b.values()) for b in beliefs] if belief else None,
            [model.n_smcs(h) for h in model.histories] if smcs else None,
        )
        topics = state.topics(model.histories, labels_now, belief, smcs)
        out.rows.append(i)
        out.counts.append(len(topics))
        out.topics.extend(topics)
        out.data.extend(data)


class Refused(Exception):
    """A row the fold refuses: its seq and the fold's error."""

    def __init__(self, seq: int, error: FoldError) -> None:
        super().__init__(seq, error)
        self.seq = seq
        self.error = error


@dataclass(frozen=True, slots=True)
class _PageColumns:
    seq: IntArray
    kind: IntArray
    v: IntArray
    t: IntArray
    x: IntArray
    label: IntArray
    ep: IntArray
    kept: npt.NDArray[np.bool_]
    mask_id: IntArray
    """Per row, the index in :attr:`masks` of an observation's mask (-1: none)."""
    masks: list[tuple[bool, ...]]


def _step_columns(
    kind: IntArray, t: IntArray, x: IntArray, label: IntArray, labels: Mapping[int, str]
) -> StepColumns:
    """Step columns of a stretch of rows (labels of observations and object rows only)."""
    obj = np.full(len(kind), -1, dtype=np.int32)
    named = ((kind == Kind.OBS) | (kind == Kind.OBJECT)) & (label > 0)
    names: tuple[str, ...] = ()
    if named.any():
        ids = label[named]
        unique = distinct(np.sort(ids))
        obj[named] = np.searchsorted(unique, ids).astype(np.int32)
        names = tuple(labels[int(i)] for i in unique.tolist())
    return StepColumns(kind=kind.astype(np.int8), t=t, value=x, obj=obj, labels=names)

"""The rows an append stores for a batch held as columns
(:class:`~sensorimotor.store.eventcolumns.EventColumns`): the very rows
:meth:`SqlLog.append <sensorimotor.store.log.SqlLog.append>` makes of the same events, made at
once: the same encoding (:func:`~sensorimotor.store.codec.encode` for a row that is an event,
its columns as that encoding puts them for a plain one), streams and labels interned in the
order the events first name them, episodes counted by the store's rule
(:class:`~sensorimotor.store.codec.EpisodeCounter`, :func:`sct_model.fold.next_episode`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from sct_model.events import SCHEMA_VERSION, Kind
from sensorimotor.store.codec import EpisodeCounter, encode
from sensorimotor.store.eventcolumns import EventColumns, Stream, first_seen, groups
from sensorimotor.store.recorder import check_episode

Ints = npt.NDArray[np.int64]
_OBS, _ACTION, _RUN = int(Kind.OBS), int(Kind.ACTION), int(Kind.RUN)


class Placer(Protocol):
    """What an append's transaction gives the rows: ids and episode counts."""

    at: int
    """The rows' commit time (unix ms)."""
    restarted: set[int]
    """Streams numbered afresh from a run event."""

    def stream_id(self, name: Stream) -> int: ...

    def label_id(self, label: str) -> int: ...

    def counter(self, sid: int) -> EpisodeCounter:
        """The stream's episode count, moved on by this append's rows."""


@dataclass(frozen=True, slots=True)
class RowBlock:
    """Rows to insert: the integer columns (stream, ep, kind, v, t, x, label, dig, at) and
    the payloads (None: no row has one)."""

    ints: Ints
    payloads: list[str | None] | None

    def __len__(self) -> int:
        return len(self.ints)


def column_rows(place: Placer, batch: EventColumns, at: Ints) -> RowBlock:
    """The rows of the events ``at`` (row indexes, in order) of ``batch``."""
    n = len(at)
    plain = batch.plain[at]
    kind = batch.kind[at].astype(np.int64)
    t, x = batch.t[at].copy(), batch.x[at].copy()
    label = batch.label[at].astype(np.int64)
    named = batch.named[at]
    v = np.full(n, SCHEMA_VERSION, dtype=np.int64)
    v[plain & (kind == _ACTION) & (named == 0)] = 1  # an action that names no episode
    dig = np.zeros(n, dtype=np.int64)
    payloads: list[str | None] | None = None
    labels = list(batch.labels)
    label_index = {text: i for i, text in enumerate(labels)}
    as_events = np.flatnonzero(~plain).tolist()
    if as_events:
        payloads = [None] * n
    for p in as_events:
        parts = encode(batch[int(at[p])])
        kind[p], v[p], t[p], x[p], dig[p] = parts.kind, parts.v, parts.t, parts.x, parts.dig
        found = label_index.get(parts.label)
        if found is None:
            found = label_index[parts.label] = len(labels)
            labels.append(parts.label)
        label[p] = found
        payloads[p] = parts.payload  # type: ignore[index]
    streams = batch.stream[at]
    sid_of = np.zeros(len(batch.streams), dtype=np.int64)
    each = groups(streams, len(batch.streams))
    for s in each:
        sid_of[s] = place.stream_id(batch.streams[s])
    sid = sid_of[streams]
    lid_of = np.zeros(len(labels), dtype=np.int64)
    for code in first_seen(label, len(labels)):
        text = labels[code]
        if text is not None:
            lid_of[code] = place.label_id(text)
    lid = lid_of[label]
    ident = np.stack((x, lid, dig), axis=1)  # what tells an obs from another
    ep = np.zeros(n, dtype=np.int64)
    for s, rows in each.items():
        one = int(sid_of[s])
        if np.any(kind[rows] == _RUN):
            place.restarted.add(one)
        ep[rows] = _episodes(place.counter(one), kind[rows], t[rows], ident[rows])
    _check_named(batch, at, plain, kind, named, ep, as_events)
    ints = np.stack((sid, ep, kind, v, t, x, lid, dig, np.full(n, place.at)), axis=1)
    return RowBlock(ints, payloads)


def _episodes(counter: EpisodeCounter, kind: Ints, t: Ints, ident: Ints) -> Ints:
    """The episode of each row of one stream (in order), as ``counter.place`` of each
    would number it; ``counter`` moves on past them."""
    n = len(kind)
    out = np.zeros(n, dtype=np.int64)  # a run event is episode 0 and numbers afresh
    ep, opening = counter.ep, counter.opening
    start = 0
    for run in [*np.flatnonzero(kind == _RUN).tolist(), n]:
        if run > start:
            part = slice(start, run)
            out[part], ep, opening = _segment(ep, opening, kind[part], t[part], ident[part])
        if run < n:
            ep, opening = 0, None
        start = run + 1
    counter.ep, counter.opening = ep, opening
    return out


def _segment(
    ep: int, opening: tuple[int, ...] | None, kind: Ints, t: Ints, ident: Ints
) -> tuple[Ints, int, tuple[int, ...] | None]:
    """:func:`_episodes` of rows with no run event: their episodes, and the count's
    (episode, opening) after them.  An obs(0) opens an episode unless it is the opening
    obs(0) of the current one again (the obs before it is that obs(0), or, for the first,
    the count's opening); an obs t >= 1 ends the opening; other kinds change nothing."""
    obs = np.flatnonzero(kind == _OBS)
    if not len(obs):
        return np.full(len(kind), ep, dtype=np.int64), ep, opening
    ot, oid = t[obs], ident[obs]
    again = np.zeros(len(obs), dtype=np.bool_)
    again[1:] = (ot[:-1] == 0) & np.all(oid[1:] == oid[:-1], axis=1)
    if opening is not None:
        again[0] = opening == tuple(oid[0].tolist())
    opens = np.zeros(len(kind), dtype=np.int64)
    opens[obs] = (ot == 0) & ~again
    eps = ep + np.cumsum(opens)
    last = tuple(int(v) for v in oid[-1]) if int(ot[-1]) == 0 else None
    return eps, int(eps[-1]), last


def _check_named(
    batch: EventColumns,
    at: Ints,
    plain: npt.NDArray[np.bool_],
    kind: Ints,
    named: Ints,
    ep: Ints,
    as_events: list[int],
) -> None:
    """:func:`~sensorimotor.store.recorder.check_episode` of every row: the first action
    that names an episode its stream's count does not put it in raises."""
    bad = plain & (kind == _ACTION) & (named != 0) & (named != ep)
    first = [int(p) for p in np.flatnonzero(bad)[:1]]
    for p in as_events:
        if getattr(batch[int(at[p])], "episode", None) not in (None, int(ep[p])):
            first.append(p)
            break
    if first:
        p = min(first)
        check_episode(batch[int(at[p])], int(ep[p]))

"""The derived channels' topics, schema and message bytes, shared by the MCAP export
(:mod:`sensorimotor.store.mcap`) and the live Foxglove server (``sct monitor --foxglove``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import msgspec
import numpy as np
import numpy.typing as npt

IntArray = npt.NDArray[np.int64]

__all__ = [
    "DERIVED_NAME",
    "DERIVED_SCHEMA",
    "DerivedMessages",
    "belief_topic",
    "smcs_topic",
    "topic_part",
]

_ENCODER = msgspec.json.Encoder()
DERIVED_NAME = "sct.derived"
"""The schema name of the derived channels."""
DERIVED_SCHEMA: dict[str, Any] = {
    "title": "sct derived value",
    "description": "A value the fold of the log computes after an observation.",
    "type": "object",
    "properties": {
        "run": {"type": "string"},
        "t": {"type": "integer", "description": "t of the observation s(t)"},
        "seq": {"type": "integer", "description": "seq of the observation in the log"},
        "object": {"type": "string", "description": "the object (belief channels only)"},
        "value": {"type": "number"},
    },
    "required": ["run", "t", "seq", "value"],
}


def topic_part(name: str) -> str:
    """``name`` as one part of a topic: spaces and slashes become ``_`` ("small can" is
    ``small_can``), so that Foxglove's message paths need no quoting."""
    return "".join("_" if c.isspace() or c == "/" else c for c in name)


class DerivedMessages:
    """The derived messages of one agent after an observation (module docstring): channel
    names, schema and JSON bytes, shared by the export and the live Foxglove server."""

    def __init__(self, run: str, agent: str) -> None:
        self.run = run
        self.agent = agent
        self._head = '{"run":' + _ENCODER.encode(run).decode()
        self._agent_part = topic_part(agent)
        self._labels: dict[str, str] = {}

    def belief_topic(self, h: int, label: str) -> str:
        return belief_topic(self.agent, h, label)

    def smcs_topic(self, h: int) -> str:
        return smcs_topic(self.agent, h)

    def belief(self, t: int, seq: int, label: str, value: float) -> bytes:
        lab = self._label(label)
        return f'{self._head},"t":{t},"seq":{seq},"object":{lab},"value":{value!r}}}'.encode()

    def after(
        self,
        t: int,
        seq: int,
        labels: Sequence[str],
        belief: Sequence[Sequence[float]] | None,
        smcs: Sequence[int] | None,
    ) -> list[bytes]:
        """The messages after one observation, per history length (in the model's order)
        :meth:`belief` of each object, then :meth:`smcs`: ``belief[i]`` and ``smcs[i]``
        hold the values of the i-th history length (None: no such messages)."""
        head = f'{self._head},"t":{t},"seq":{seq},'
        out: list[bytes] = []
        rows = len(belief) if belief is not None else len(smcs) if smcs is not None else 0
        if belief is not None:
            objects = [f'{head}"object":{self._label(label)},"value":' for label in labels]
        for i in range(rows):
            if belief is not None:
                out.extend(f"{o}{v!r}}}".encode() for o, v in zip(objects, belief[i], strict=True))
            if smcs is not None:
                out.append(f'{head}"value":{smcs[i]}}}'.encode())
        return out

    def after_many(
        self,
        ts: Sequence[int],
        seqs: Sequence[int],
        labels: Sequence[str],
        known: Sequence[int],
        belief: Sequence[Sequence[Sequence[float]]],
        belief_at: Sequence[bool],
        smcs: Sequence[Sequence[int]],
        smcs_at: Sequence[bool],
    ) -> list[bytes]:
        """:meth:`after` of many observations, one after the other: observation j has t
        ``ts[j]``, seq ``seqs[j]``, knows the first ``known[j]`` of ``labels``; its belief
        in object o at the i-th history length is ``belief[i][o][j]`` (where ``belief_at[j]``),
        its SMC counts ``smcs[j]`` (where ``smcs_at[j]``)."""
        rows = len(belief)
        heads = [f'{self._head},"t":{t},"seq":{seq},' for t, seq in zip(ts, seqs, strict=True)]
        k = np.asarray(known, dtype=np.int64) * np.asarray(belief_at, dtype=bool)
        s = np.asarray(smcs_at, dtype=np.int64)
        per_row = k + s  # messages per history length of each observation
        first = np.cumsum(per_row * rows) - per_row * rows  # its first message
        made: list[bytes] = []
        where: list[IntArray] = []
        for i in range(rows):
            for o, label in enumerate(labels):
                at = np.flatnonzero(k > o)
                if not len(at):
                    break
                mid = f'"object":{self._label(label)},"value":'
                values = belief[i][o]
                made.extend([f"{heads[j]}{mid}{values[j]!r}}}".encode() for j in at.tolist()])
                where.append(first[at] + i * per_row[at] + o)
            at = np.flatnonzero(s)
            made.extend([f'{heads[j]}"value":{smcs[j][i]}}}'.encode() for j in at.tolist()])
            where.append(first[at] + i * per_row[at] + k[at])
        if not made:
            return []
        order = np.empty(len(made), dtype=np.int64)
        order[np.concatenate(where)] = np.arange(len(made))
        return [made[m] for m in order.tolist()]

    def _label(self, label: str) -> str:
        lab = self._labels.get(label)
        if lab is None:
            lab = self._labels[label] = _ENCODER.encode(label).decode()
        return lab

    def smcs(self, t: int, seq: int, value: int) -> bytes:
        return f'{self._head},"t":{t},"seq":{seq},"value":{value}}}'.encode()


def belief_topic(agent: str, h: int, label: str) -> str:
    """The channel of the belief in object ``label`` at history length ``h``."""
    return f"/sct/{topic_part(agent)}/belief/h{h}/{topic_part(label)}"


def smcs_topic(agent: str, h: int) -> str:
    """The channel of the number of SMCs at history length ``h``."""
    return f"/sct/{topic_part(agent)}/smcs/h{h}"

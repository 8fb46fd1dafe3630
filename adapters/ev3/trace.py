"""Brick traces: every direct command sent to the brick and every reply, as JSON lines.

A trace is what a brick said, kept so that it can answer again without the brick: the first
person with a robot records one with ``sct ev3 run --robot robot.toml --trace run.jsonl``, and
it becomes a test fixture that checks the adapter still sends the same frames and still makes
the same observations of the same replies (``sct ev3 replay run.jsonl``).

One JSON object per line, ``kind`` first:

* ``header``: ``format`` (``sct-ev3-trace``), ``version`` (1), ``created`` (UTC), ``robot``
  (the robot file's tables, :func:`~sensorimotor.adapters.ev3.config.robot_to_dict`), ``note``;
* ``channel``: a connection was opened (``description``: which brick, over what);
* ``frame``: one direct command and its answer: ``seq``, ``t`` (seconds since the trace
  began, when the answer came), ``ops`` (the operations, hex), ``local_mem`` and
  ``global_mem`` (bytes; the frame on the wire is ``[length][counter][0x00][global_mem |
  local_mem << 10][ops]``), ``status`` (``ok``, ``error``: the brick's error reply, or
  ``lost``: no answer, the connection was gone), ``reply`` (the reply's global memory, hex;
  empty unless ``ok``) and ``error`` (the message, unless ``ok``);
* ``mark``: what the world did around the frames: ``mark`` is ``reset`` (``seed``, ``obs``,
  ``object``) or ``step`` (``action``, ``obs``, ``feedback``, ``blocked``, ``object``).

:class:`TraceRecorder` writes a trace (:meth:`TraceRecorder.wrap` records a channel);
:class:`ReplayChannel` answers from one, frame by frame, and refuses a frame that differs from
the recorded one (:class:`TraceMismatch`); :func:`replay` drives an
:class:`~sensorimotor.adapters.ev3.robot.EV3PusherWorld` through a trace's marks on a
:class:`ReplayClock` (the recorded timing, without waiting) and reports what differed.
:func:`shipped_trace` is the synthetic trace packaged with sct, recorded from the fake brick
(``python -m sensorimotor.adapters.ev3.synthetic``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import resources
from pathlib import Path
from typing import IO, Any

from sensorimotor.adapters.ev3.config import RobotConfig, robot_from_dict, robot_to_dict
from sensorimotor.adapters.ev3.robot import EV3PusherWorld
from sensorimotor.adapters.ev3.transport import (
    BrickCommandError,
    BrickConnectionError,
    BrickError,
    BrickTransport,
    Channel,
)

__all__ = [
    "TRACE_FORMAT",
    "Exchange",
    "Mark",
    "RecordingChannel",
    "ReplayChannel",
    "ReplayClock",
    "ReplayReport",
    "Trace",
    "TraceError",
    "TraceMismatch",
    "TraceRecorder",
    "replay",
    "shipped_trace",
]

TRACE_FORMAT = "sct-ev3-trace"
TRACE_VERSION = 1
SHIPPED = "synthetic.jsonl"
"""The synthetic trace in the package's ``traces`` folder."""


class TraceError(ValueError):
    """A trace file that cannot be read; the message names the file and line."""


class TraceMismatch(BrickError):
    """The adapter sent a frame that differs from the recorded one."""


@dataclass(frozen=True)
class Exchange:
    """One direct command and its answer."""

    seq: int
    t: float
    ops: bytes
    local_mem: int
    global_mem: int
    status: str
    reply: bytes = b""
    error: str | None = None


@dataclass(frozen=True)
class Mark:
    """What the world did: ``reset`` or ``step``, after ``frames`` frames of the trace."""

    kind: str
    frames: int
    t: float
    data: dict[str, Any]


@dataclass
class Trace:
    """A parsed trace (see the module docstring)."""

    header: dict[str, Any]
    exchanges: list[Exchange] = field(default_factory=list)
    marks: list[Mark] = field(default_factory=list)
    source: str = "trace"

    @property
    def robot(self) -> RobotConfig:
        """The robot file the trace was recorded with."""
        return robot_from_dict(self.header.get("robot", {}), source=f"{self.source} [robot]")

    @classmethod
    def load(cls, path: str | Path) -> Trace:
        path = Path(path)
        try:
            with path.open(encoding="utf-8") as f:
                return cls.parse(f, source=path.name)
        except FileNotFoundError:
            raise TraceError(f"trace {str(path)!r} does not exist") from None
        except UnicodeDecodeError as exc:
            raise TraceError(f"trace {str(path)!r} is not text: {exc}") from None

    @classmethod
    def parse(cls, lines: Iterator[str] | IO[str], source: str = "trace") -> Trace:
        trace: Trace | None = None
        frames = 0
        for number, line in enumerate(lines, 1):
            if not line.strip():
                continue
            where = f"{source}:{number}"
            try:
                item = json.loads(line)
            except json.JSONDecodeError as exc:
                raise TraceError(f"{where}: not JSON ({exc.msg})") from None
            kind = item.get("kind") if isinstance(item, dict) else None
            if trace is None:
                if kind != "header" or item.get("format") != TRACE_FORMAT:
                    raise TraceError(f"{where}: not an sct EV3 trace (no {TRACE_FORMAT} header)")
                if item.get("version") != TRACE_VERSION:
                    raise TraceError(
                        f"{where}: trace version {item.get('version')!r}; "
                        f"this sct reads version {TRACE_VERSION}"
                    )
                trace = cls(header=item, source=source)
                continue
            try:
                if kind == "frame":
                    trace.exchanges.append(_exchange(item))
                    frames += 1
                elif kind == "mark":
                    data = {k: v for k, v in item.items() if k not in ("kind", "mark", "t")}
                    trace.marks.append(Mark(str(item["mark"]), frames, float(item["t"]), data))
                elif kind != "channel":
                    raise ValueError(f"unknown kind {kind!r} (header, channel, frame, mark)")
            except KeyError as exc:
                raise TraceError(f"{where}: a {kind} line needs {exc.args[0]!r}") from None
            except (TypeError, ValueError) as exc:
                raise TraceError(f"{where}: {exc}") from None
        if trace is None:
            raise TraceError(f"{source}: an empty trace")
        return trace


def _exchange(item: dict[str, Any]) -> Exchange:
    status = item["status"]
    if status not in ("ok", "error", "lost"):
        raise ValueError(f"status {status!r} is not ok, error or lost")
    return Exchange(
        seq=int(item["seq"]),
        t=float(item["t"]),
        ops=bytes.fromhex(item["ops"]),
        local_mem=int(item.get("local_mem", 0)),
        global_mem=int(item["global_mem"]),
        status=status,
        reply=bytes.fromhex(item.get("reply", "")),
        error=item.get("error"),
    )


def shipped_trace() -> Trace:
    """The synthetic trace packaged with sct (recorded from the fake brick)."""
    resource = resources.files("sensorimotor.adapters.ev3").joinpath("traces", SHIPPED)
    with resource.open("r", encoding="utf-8") as f:
        return Trace.parse(f, source=SHIPPED)


# -- recording -------------------------------------------------------------------------------
class TraceRecorder:
    """Writes a trace to ``path`` (a ``with`` closes it); ``clock`` is ``time.monotonic``."""

    def __init__(
        self,
        path: str | Path,
        robot: RobotConfig,
        *,
        note: str = "",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.path = Path(path)
        self._clock = clock
        try:
            self._file: IO[str] | None = self.path.open("w", encoding="utf-8")
        except OSError as exc:
            raise TraceError(f"cannot write the trace {str(self.path)!r}: {exc}") from None
        self._t0 = clock()
        self.frames = 0
        self._write(
            kind="header",
            format=TRACE_FORMAT,
            version=TRACE_VERSION,
            created=datetime.now(UTC).isoformat(timespec="seconds"),
            robot=robot_to_dict(robot),
            note=note,
        )

    def _write(self, **item: Any) -> None:
        if self._file is None:
            raise TraceError(f"the trace {str(self.path)!r} is closed")
        self._file.write(json.dumps(item, separators=(",", ":")) + "\n")

    def _now(self) -> float:
        return round(self._clock() - self._t0, 6)

    def channel(self, description: str) -> None:
        self._write(kind="channel", t=self._now(), description=description)

    def exchange(
        self,
        ops: bytes,
        global_mem: int,
        status: str,
        reply: bytes = b"",
        error: str | None = None,
        local_mem: int = 0,
    ) -> None:
        item: dict[str, Any] = {
            "kind": "frame",
            "seq": self.frames,
            "t": self._now(),
            "ops": ops.hex(),
            "local_mem": local_mem,
            "global_mem": global_mem,
            "status": status,
            "reply": reply.hex(),
        }
        if error is not None:
            item["error"] = error
        self._write(**item)
        self.frames += 1

    def mark(self, mark: str, **data: Any) -> None:
        self._write(kind="mark", mark=mark, t=self._now(), **data)

    def wrap(self, channel: Channel) -> RecordingChannel:
        """``channel``, recording every frame it sends and every reply."""
        self.channel(channel.description)
        return RecordingChannel(channel, self)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> TraceRecorder:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class RecordingChannel:
    """A channel that writes each frame and its answer to a :class:`TraceRecorder`."""

    def __init__(self, channel: Channel, recorder: TraceRecorder) -> None:
        self._channel = channel
        self._recorder = recorder
        self.description = channel.description

    def send(self, ops: bytes, global_mem: int = 0) -> bytes:
        try:
            reply = self._channel.send(ops, global_mem)
        except BrickCommandError as exc:
            self._recorder.exchange(ops, global_mem, "error", error=str(exc))
            raise
        except BrickConnectionError as exc:
            self._recorder.exchange(ops, global_mem, "lost", error=str(exc))
            raise
        self._recorder.exchange(ops, global_mem, "ok", reply)
        return reply

    def close(self) -> None:
        self._channel.close()


# -- replaying -------------------------------------------------------------------------------
class ReplayClock:
    """Virtual time for a replay: ``sleep`` moves it on, a reply moves it to its recorded time."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(0.0, seconds)

    def reach(self, t: float) -> None:
        self.now = max(self.now, t)


class ReplayChannel:
    """Answers from a trace, frame by frame; a frame that differs is a :class:`TraceMismatch`.

    Closing and opening again (a reconnect) goes on where the trace is.
    """

    def __init__(self, trace: Trace, clock: ReplayClock | None = None) -> None:
        self.trace = trace
        self.clock = clock if clock is not None else ReplayClock()
        self.description = f"trace {trace.source}"
        self.position = 0
        self.closed = False

    @property
    def left(self) -> int:
        """Frames of the trace not yet asked for."""
        return len(self.trace.exchanges) - self.position

    def send(self, ops: bytes, global_mem: int = 0) -> bytes:
        if self.closed:
            raise BrickConnectionError(f"the connection to the {self.description} is closed")
        if self.position >= len(self.trace.exchanges):
            raise TraceMismatch(
                f"frame {self.position}: the adapter sent {ops.hex()} (global memory "
                f"{global_mem}), but the trace ends after {len(self.trace.exchanges)} frames"
            )
        recorded = self.trace.exchanges[self.position]
        if (recorded.ops, recorded.global_mem) != (ops, global_mem):
            raise TraceMismatch(
                f"frame {self.position} differs from the trace: the adapter sent {ops.hex()} "
                f"(global memory {global_mem}), the brick was sent {recorded.ops.hex()} "
                f"(global memory {recorded.global_mem})"
            )
        self.position += 1
        self.clock.reach(recorded.t)
        if recorded.status == "error":
            raise BrickCommandError(recorded.error or "the brick refused the command")
        if recorded.status == "lost":
            self.closed = True
            raise BrickConnectionError(recorded.error or "the connection was lost")
        return recorded.reply

    def reopen(self) -> ReplayChannel:
        self.closed = False
        return self

    def close(self) -> None:
        self.closed = True


@dataclass
class ReplayReport:
    """What a replay found: steps and frames replayed, and the first difference."""

    source: str
    steps: int = 0
    frames: int = 0
    total_frames: int = 0
    difference: str | None = None

    @property
    def ok(self) -> bool:
        return self.difference is None and self.frames == self.total_frames


@contextmanager
def _replaying(trace: Trace, config: RobotConfig | None) -> Iterator[tuple[Any, ReplayChannel]]:
    clock = ReplayClock()
    channel = ReplayChannel(trace, clock)
    if config is None:  # the trace answers, on its own recorded time
        config = trace.robot
        transport = BrickTransport(config, channel_factory=lambda _config: channel.reopen())
        world = EV3PusherWorld(config, transport=transport, clock=clock, sleep=clock.sleep)
    else:  # a brick (or a ReplayBrick) answers, on the wall clock
        world = EV3PusherWorld(config)
    try:
        yield world, channel
    finally:
        world.close()


def replay(trace: Trace, config: RobotConfig | None = None) -> ReplayReport:
    """Drive an EV3 world through the trace's marks; compare every frame, observation,
    feedback and blocked flag with the recorded ones.

    By default the trace itself answers (:class:`ReplayChannel`, :class:`ReplayClock`); with
    ``config`` the world connects to the brick that file names, e.g. a
    :class:`~sensorimotor.adapters.ev3.fake.ReplayBrick` serving the trace, and ``frames`` stays
    0 (the brick counts them).
    """
    report = ReplayReport(trace.source, total_frames=len(trace.exchanges))
    with _replaying(trace, config) as (world, channel):
        try:
            for mark in trace.marks:
                data = mark.data
                if mark.kind == "reset":
                    obs, _ = world.reset(seed=data.get("seed"), options={"object": data["object"]})
                    got: dict[str, Any] = {"obs": obs}
                elif mark.kind == "step":
                    if world.object_label != data.get("object"):
                        world.place(data.get("object"))
                    obs, feedback, info = world.step(int(data["action"]))
                    got = {"obs": obs, "feedback": feedback, "blocked": info["blocked"]}
                    report.steps += 1
                else:
                    continue
                for key, value in got.items():
                    if data.get(key) != value:
                        report.difference = (
                            f"{mark.kind} {report.steps}: {key} is {value!r}, "
                            f"the trace has {data.get(key)!r}"
                        )
                        break
                if report.difference is not None:
                    break
        except BrickError as exc:
            report.difference = f"step {report.steps}: {exc}"
    if config is not None:
        report.total_frames = 0
        return report
    report.frames = channel.position  # with the stop frame of world.close()
    if report.difference is None and report.frames != report.total_frames:
        report.difference = (
            f"the replay used {report.frames} of the trace's {report.total_frames} frames"
        )
    return report

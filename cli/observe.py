"""``sct observe``: a person rewards or punishes the agent's last step with keys.

The observer subscribes to ``sct/<agent>/action``: the latest action a(t) names the step in
progress, (c(t), a(t), s(t+1)), and its run.  A key publishes ``RewardEvent(run, agent, t,
value)`` on ``sct/<agent>/reward`` with congestion control BLOCK, like any other reward; the
service folds it into step t whenever it arrives, even before the observation that completes
the step (design: rewards).  Keys: ``+`` or ``r`` reward, ``-`` or ``p`` penalty, ``q`` quit.
When stdin is not a terminal, lines are read instead: ``+`` / ``r`` / ``-`` / ``p``, optionally
followed by a step number (``+ 41`` rewards step 41 of the current run), ``q`` or the end of the
input quits.  A step takes one reward and one penalty at most (the fold drops more): a second
one for the same step is refused here.  The process announces itself with the liveliness token
``sct/live/observer/<agent>-<id>``.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
import uuid
from collections.abc import Iterable
from dataclasses import dataclass
from types import TracebackType
from typing import IO, Any

import zenoh
from rich.console import Console

from sct_model.events import ActionEvent, RewardEvent, RunEvent
from sensorimotor.cli.monitor.keys import KeyReader
from sensorimotor.cli.monitor.labels import NUMBERS, Labels, labels_for
from sensorimotor.services import protocol
from sensorimotor.services.bus import (
    DEFAULT_ENDPOINT,
    BusSettings,
    add_bus_arguments,
    open_session,
    settings_from_args,
    undeclare_all,
)

KEYS = {"+": 1, "r": 1, "-": -1, "p": -1}


@dataclass(frozen=True, slots=True)
class Step:
    """The step in progress: run, t and the action a(t)."""

    run: str
    t: int
    a: int
    mode: str


class Observer:
    """Knows the agent's last step and publishes the person's feedback for it."""

    def __init__(self, session: zenoh.Session, agent: str, *, ident: str | None = None) -> None:
        self.session = session
        self.agent = agent
        self.id = ident or f"{agent}-{uuid.uuid4().hex[:6]}"
        self.last: Step | None = None
        self.labels: Labels = NUMBERS
        self.sent: set[tuple[str, int, int]] = set()
        self._changed = threading.Condition()
        self._declared: list[Any] = []
        self._publisher: zenoh.Publisher | None = None

    def __enter__(self) -> Observer:
        s = self.session
        try:
            self._publisher = s.declare_publisher(
                protocol.key(self.agent, "reward"),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            self._declared.append(
                s.declare_subscriber(protocol.key(self.agent, "action"), self._on_action)
            )
            self._declared.append(
                s.declare_subscriber(protocol.key(self.agent, "run"), self._on_run)
            )
            self._declared.append(
                s.liveliness().declare_token(protocol.live_key("observer", self.id))
            )
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything; safe to call twice."""
        entities = [*reversed(self._declared)]
        if self._publisher is not None:
            entities.append(self._publisher)
        undeclare_all(entities)
        self._declared.clear()
        self._publisher = None

    # -- receiving ------------------------------------------------------------------------
    def _on_action(self, sample: zenoh.Sample) -> None:
        try:
            event = protocol.decode_event(sample.payload.to_bytes(), self.agent, "action")
        except protocol.ProtocolError:
            return
        if isinstance(event, ActionEvent):
            with self._changed:
                self.last = Step(event.run, event.t, event.a, event.mode)
                self._changed.notify_all()

    def _on_run(self, sample: zenoh.Sample) -> None:
        try:
            event = protocol.decode_event(sample.payload.to_bytes(), self.agent, "run")
        except protocol.ProtocolError:
            return
        if isinstance(event, RunEvent):
            self.labels = labels_for(event.world, event.n_actions, event.n_sensors, event.config)

    def learn_labels(self, timeout: float = 1.0) -> None:
        """Ask the service which world the agent's run is in, for the action's name (an
        observer started in the middle of a run never sees its run event)."""
        for reply in self.session.get(protocol.key(self.agent, "state"), timeout=timeout):
            if reply.ok is None:
                continue
            try:
                state = protocol.decode(reply.ok.payload.to_bytes())
            except protocol.ProtocolError:
                continue
            for summary in state.get("agents", []):
                if summary.get("running") and isinstance(summary.get("world"), str):
                    self.labels = labels_for(summary["world"], None, None)

    def wait_for_step(self, timeout: float) -> Step | None:
        """The step in progress, waiting up to ``timeout`` s for the first action."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while self.last is None and time.monotonic() < deadline:
                self._changed.wait(max(0.0, deadline - time.monotonic()))
            return self.last

    # -- sending --------------------------------------------------------------------------
    def feedback(self, value: int, t: int | None = None) -> tuple[RewardEvent | None, str]:
        """Publish a reward (+1) or penalty (-1) for step ``t`` (default: the last step) of the
        current run; the event sent (None if nothing was) and a line saying what happened."""
        if value not in (1, -1):
            raise ValueError(f"feedback value {value!r}; allowed: +1 or -1")
        last = self.last
        if last is None:
            return None, f"no step of agent {self.agent!r} seen yet: nothing to reward"
        step = last.t if t is None else t
        if step < 0 or step > last.t:
            return None, f"step {step} is not a step of this run yet (the last is {last.t})"
        word = "reward" if value > 0 else "penalty"
        if (last.run, step, value) in self.sent:
            return None, f"step {step} already has a {word} from here"
        assert self._publisher is not None, "use the observer in a with block"
        event = RewardEvent(run=last.run, agent=self.agent, t=step, value=value)
        self._publisher.put(protocol.encode_event(event))
        self.sent.add((last.run, step, value))
        what = f" ({self.labels.action(last.a)})" if step == last.t else ""
        line = f"{word} {value:+d} for step t={step}{what} of run {last.run}"
        if not _matching(self._publisher):
            line += f" (no service subscribes to {protocol.key(self.agent, 'reward')})"
        return event, line


def _matching(publisher: zenoh.Publisher) -> bool:
    status: Any = publisher.matching_status
    return bool(getattr(status, "matching", status))


def parse_line(line: str) -> tuple[int, int | None] | None:
    """``"+"`` -> (1, None); ``"- 41"`` -> (-1, 41); ``"q"`` or junk -> None; raises
    ValueError for a key with a step that is not a number."""
    parts = line.split()
    if not parts or parts[0] not in KEYS:
        return None
    step = None
    if len(parts) > 1:
        try:
            step = int(parts[1])
        except ValueError:
            raise ValueError(f"step {parts[1]!r}; allowed: a step number t >= 0") from None
    return KEYS[parts[0]], step


def run_lines(observer: Observer, lines: Iterable[str], console: Console) -> int:
    """Feedback from lines (stdin is not a terminal); stops at ``q`` or the end."""
    sent = 0
    for raw in lines:
        line = raw.strip()
        if not line:
            continue
        if line.lower() in ("q", "quit"):
            break
        try:
            parsed = parse_line(line)
        except ValueError as exc:
            console.print(f"[red]{exc}[/]")
            continue
        if parsed is None:
            console.print(f"[yellow]{line!r}: give + or r (reward), - or p (penalty), q[/]")
            continue
        event, message = observer.feedback(*parsed)
        sent += event is not None
        console.print(message, style=None if event is not None else "yellow")
    return sent


def run_keys(observer: Observer, keys: KeyReader, console: Console) -> int:
    """Feedback from single keys on a terminal; stops at ``q`` or Ctrl-C."""
    console.print(
        f"observing agent [bold]{observer.agent}[/]: [green]+[/]/r reward, "
        "[red]-[/]/p penalty the last step, q quits"
    )
    sent = 0
    shown: Step | None = None
    try:
        while True:
            key = keys.read(0.25)
            last = observer.last
            if last != shown and last is not None and key is None:
                shown = last
                console.print(
                    f"[dim]step t={last.t}: {observer.labels.action(last.a)} ({last.mode})[/]",
                    end="\r",
                )
            if key is None:
                continue
            if key.lower() == "q":
                break
            value = KEYS.get(key.lower())
            if value is None:
                continue
            event, message = observer.feedback(value)
            sent += event is not None
            console.print(" " * 60, end="\r")
            console.print(message, style=None if event is not None else "yellow")
    except KeyboardInterrupt:
        pass
    return sent


def main(
    settings: BusSettings,
    agent: str,
    *,
    wait: float = 5.0,
    stdin: IO[str] | None = None,
    console: Console | None = None,
) -> int:
    """``sct observe`` (see the module docstring)."""
    console = console or Console()
    stream = stdin if stdin is not None else sys.stdin
    with open_session(settings) as session, Observer(session, agent) as observer:
        observer.learn_labels()
        with KeyReader(stream) as keys:
            if keys.tty:
                run_keys(observer, keys, console)
            else:
                if observer.wait_for_step(wait) is None:
                    console.print(f"[yellow]no action of agent {agent!r} in {wait:.0f} s[/]")
                run_lines(observer, stream, console)
    return 0


def run(args: argparse.Namespace) -> int:
    bus = settings_from_args(args).with_defaults(connect=(DEFAULT_ENDPOINT,))
    return main(bus, args.agent, wait=args.wait)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "observe",
        help="reward or punish the agent's last step with keys (a human observer)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--agent", default="sim", help="the agent to observe (default: sim)")
    p.add_argument(
        "--wait",
        type=float,
        default=5.0,
        metavar="S",
        help="without a terminal: wait up to S s for the agent's first action (5)",
    )
    add_bus_arguments(p)
    p.epilog = f"Without endpoints or a zenoh config it connects to {DEFAULT_ENDPOINT}."
    p.set_defaults(func=run)

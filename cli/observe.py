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
from typing import IO, TYPE_CHECKING, Any

from sensorimotor.cli.busargs import add_bus_arguments
from sensorimotor.cli.monitor.keys import KeyReader
from sensorimotor.cli.monitor.labels import NUMBERS, Labels, labels_for
from sensorimotor.cli.numbers import number_in
from sensorimotor.services.bus import DEFAULT_ENDPOINT, BusSettings, Declarations

if TYPE_CHECKING:  # the model, the wire protocol and rich are imported when it runs
    import zenoh
    from rich.console import Console
    from rich.text import Text

    from sct_model.events import RewardEvent

KEYS = {"+": 1, "r": 1, "-": -1, "p": -1}


@dataclass(frozen=True, slots=True)
class Step:
    """The step in progress: run, t and the action a(t)."""

    run: str
    t: int
    a: int
    mode: str


class Observer(Declarations):
    """Knows the agent's last step and publishes the person's feedback for it."""

    def __init__(self, session: zenoh.Session, agent: str, *, ident: str | None = None) -> None:
        super().__init__()
        self.session = session
        self.agent = agent
        self.id = ident or f"{agent}-{uuid.uuid4().hex[:6]}"
        self.last: Step | None = None
        self.labels: Labels = NUMBERS
        self.sent: set[tuple[str, int, int]] = set()
        self.actions: dict[tuple[str, int], int] = {}
        """The action of each recent step (run, t) -> a, to name it in any feedback."""
        self._labelled_run: str | None = None
        self._changed = threading.Condition()
        self._publisher: zenoh.Publisher | None = None

    def _open(self) -> None:
        import zenoh

        from sensorimotor.services import protocol

        s = self.session
        self._publisher = s.declare_publisher(
            protocol.key(self.agent, "reward"),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        self._declared.append(self._publisher)
        self._declared.append(
            s.declare_subscriber(protocol.key(self.agent, "action"), self._on_action)
        )
        self._declared.append(s.declare_subscriber(protocol.key(self.agent, "run"), self._on_run))
        self._declared.append(s.liveliness().declare_token(protocol.live_key("observer", self.id)))

    def close(self) -> None:
        """Undeclare everything, the publisher last; safe to call twice."""
        super().close()
        self._publisher = None

    # -- receiving ------------------------------------------------------------------------
    def _on_action(self, sample: zenoh.Sample) -> None:
        from sct_model.events import ActionEvent
        from sensorimotor.services import protocol

        try:
            event = protocol.decode_event(sample.payload.to_bytes(), self.agent, "action")
        except protocol.ProtocolError:
            return
        if isinstance(event, ActionEvent):
            with self._changed:
                self.last = Step(event.run, event.t, event.a, event.mode)
                self.actions[(event.run, event.t)] = event.a
                if len(self.actions) > 10_000:
                    self.actions.pop(next(iter(self.actions)))
                self._changed.notify_all()

    def _on_run(self, sample: zenoh.Sample) -> None:
        from sct_model.events import RunEvent
        from sensorimotor.services import protocol

        try:
            event = protocol.decode_event(sample.payload.to_bytes(), self.agent, "run")
        except protocol.ProtocolError:
            return
        if isinstance(event, RunEvent):
            self.labels = labels_for(event.world, event.n_actions, event.n_sensors, event.config)
            self._labelled_run = event.run

    def learn_labels(self, timeout: float = 1.0) -> None:
        """Ask the service which world the agent's run is in, for the action's name (an
        observer started in the middle of a run never sees its run event)."""
        from sensorimotor.services import protocol

        for reply in self.session.get(protocol.key(self.agent, "state"), timeout=timeout):
            if reply.ok is None:
                continue
            try:
                state = protocol.decode(reply.ok.payload.to_bytes())
            except protocol.ProtocolError:
                continue
            last = self.last
            for summary in state.get("agents", []):
                if not isinstance(summary, dict) or not isinstance(summary.get("world"), str):
                    continue
                mine = last is not None and summary.get("run") == last.run
                if mine or (last is None and summary.get("running")):
                    self.labels = labels_for(summary["world"], None, None)
                    self._labelled_run = str(summary.get("run"))

    def relearn_labels(self) -> None:
        """Ask for the labels again when a run began whose world is not known here yet
        (called from the observer's loop, never from zenoh's callbacks)."""
        last = self.last
        if last is not None and last.run != self._labelled_run:
            self._labelled_run = last.run  # asked once per run
            self.learn_labels(timeout=0.5)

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
        from sct_model.events import RewardEvent
        from sensorimotor.services import protocol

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
        a = last.a if step == last.t else self.actions.get((last.run, step))
        what = "" if a is None else f" ({self.labels.action(a)})"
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


def run_lines(observer: Observer, lines: Iterable[str], console: Console) -> tuple[int, int]:
    """Feedback from lines (stdin is not a terminal); stops at ``q`` or the end.  Returns
    (feedback lines given, feedback sent)."""
    sent = given = 0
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
        given += 1
        event, message = observer.feedback(*parsed)
        sent += event is not None
        console.print(message, style=None if event is not None else "yellow")
    return given, sent


def run_keys(
    observer: Observer, keys: KeyReader, console: Console, wait: float = 5.0
) -> tuple[int, int]:
    """Feedback from single keys on a terminal; stops at ``q`` or Ctrl-C.  A status line at
    the bottom shows the step in progress (redrawn in place by rich); each feedback sent is
    printed above it.  Keys typed before the agent's first step is known wait for it (up to
    ``wait`` s after they were typed).  Returns (feedback keys pressed, feedback sent)."""
    from rich.live import Live

    console.print(
        f"observing agent [bold]{observer.agent}[/]: [green]+[/]/r reward, "
        "[red]-[/]/p penalty the last step, q quits"
    )
    pressed = sent = 0
    pending: list[tuple[int, float]] = []
    with Live(_status(observer, 0, 0), console=console, auto_refresh=False, transient=True) as live:
        while True:
            key = keys.read(0.1)
            observer.relearn_labels()
            if key is not None and key.lower() == "q":
                break
            value = KEYS.get(key.lower()) if key is not None else None
            if value is not None:
                pressed += 1
                pending.append((value, time.monotonic()))
            if observer.last is None:
                stale = [p for p in pending if time.monotonic() - p[1] > wait]
                for _ in stale:
                    live.console.print(
                        f"[yellow]no step of agent {observer.agent!r} seen in {wait:g} s: "
                        "nothing to reward[/]"
                    )
                pending = [p for p in pending if p not in stale]
            else:
                for feedback, _typed in pending:
                    event, message = observer.feedback(feedback)
                    sent += event is not None
                    live.console.print(message, style=None if event is not None else "yellow")
                pending.clear()
            live.update(_status(observer, sent, len(pending)), refresh=True)
    return pressed, sent


def _status(observer: Observer, sent: int, waiting: int) -> Text:
    from rich.text import Text

    last = observer.last
    if last is None:
        line = Text(f"waiting for agent {observer.agent!r} to act…", "dim")
    else:
        line = Text.assemble(
            ("step ", "dim"),
            (f"t={last.t}", "bold"),
            ("  action ", "dim"),
            (observer.labels.action(last.a), "bold cyan"),
            (f" ({last.mode})", "dim"),
            ("  run ", "dim"),
            last.run,
        )
    line.append(f"  · sent {sent}", "dim")
    if waiting:
        line.append(f" · {waiting} key(s) waiting for the first step", "yellow")
    line.no_wrap, line.overflow = True, "ellipsis"
    return line


def main(
    settings: BusSettings,
    agent: str,
    *,
    wait: float = 5.0,
    stdin: IO[str] | None = None,
    console: Console | None = None,
) -> int:
    """``sct observe`` (see the module docstring); 1 when nothing could be rewarded (no step
    of the agent seen, or every feedback refused)."""
    from rich.console import Console

    from sensorimotor.services.bus import open_session

    console = console or Console()
    stream = stdin if stdin is not None else sys.stdin
    # the terminal is put in single-key mode first, so that keys typed while the session
    # opens are kept (and those typed even earlier: the terminal echoed them), then handled
    # in order once a step is known
    with (
        KeyReader(stream) as keys,
        open_session(settings) as session,
        Observer(session, agent) as observer,
    ):
        observer.learn_labels()
        if keys.tty:
            pressed, sent = run_keys(observer, keys, console, wait)
        else:
            if observer.wait_for_step(wait) is None:
                console.print(f"[yellow]no action of agent {agent!r} in {wait:.0f} s[/]")
            pressed, sent = run_lines(observer, stream, console)
        seen = observer.last is not None
    if not seen:
        console.print(
            f"[red]no step of agent {agent!r} was seen: nothing could be rewarded[/] (is it "
            "running, and is --agent its id?)"
        )
        return 1
    if pressed and not sent:
        console.print("[red]no feedback could be sent[/]")
        return 1
    return 0


def run(args: argparse.Namespace) -> int:
    from sensorimotor.cli.busargs import settings_from_args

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
        type=number_in("seconds", 0.0, 3600.0, symbol="s"),
        default=5.0,
        metavar="S",
        help="without a terminal: wait up to S s for the agent's first action (5)",
    )
    add_bus_arguments(p)
    p.epilog = f"Without endpoints or a zenoh config it connects to {DEFAULT_ENDPOINT}."
    p.set_defaults(func=run)

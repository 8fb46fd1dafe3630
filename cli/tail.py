"""``sct tail``: every event as it happens, one JSON line each (like zenoh's ``z_sub``).

From the bus (the default) it subscribes to the keys events travel on (``sct/<agent>/run``,
``obs``, ``reward``, ``object``, ``action``, and ``control`` for phase events) and prints each
event as it goes by, from the adapters and the service alike, also one the service then
refuses; messages that are no event are named on stderr.  Like ``sct monitor`` it is a zenoh
client unless ``--mode`` says otherwise (a peer connected to ``sct serve`` sees only what the
service publishes).  For what the log holds, in its order, follow the log: with ``--db`` (as
``tail -f`` follows a file) from its end, or from ``--since SEQ`` (``--since 0``: from the
start), polling for new events.  Each line is the event as ``sct log export`` writes it (the
events contract's field names: ``sct log import`` reads it back), filtered by ``--run``,
``--agent`` and ``--kind``; ``--count N`` stops after N lines.  Ctrl-C stops it (exit 130); a
reader that goes away (``| head``) stops it quietly.
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any, TextIO

from sensorimotor.cli.busargs import add_bus_arguments
from sensorimotor.cli.dbarg import add_db_argument
from sensorimotor.cli.errors import UsageError
from sensorimotor.cli.eventfilter import EventFilter, add_filter_arguments, filter_from_args
from sensorimotor.cli.numbers import add_duration_argument, integer_in
from sensorimotor.services.bus import DEFAULT_ENDPOINT, BusSettings

if TYPE_CHECKING:  # the model and the wire protocol are imported when events flow
    import zenoh

    from sct_model.events import Event

POLL_S = 0.2
"""How often a followed log is asked for new events."""


def line(event: Event) -> str:
    """One JSON line: the event as the log's export writes it."""
    from sct_model.events import event_to_dict

    return json.dumps(event_to_dict(event), separators=(",", ":"))


def bus_events(
    session: zenoh.Session,
    wanted: EventFilter,
    *,
    duration: float | None = None,
    on_malformed: Callable[[str], None] | None = None,
) -> Iterator[Event]:
    """The events published on the bus (for ``duration`` seconds), as they go by: subscribed
    at once, so what is published after this call returns is seen."""
    from sensorimotor.services import protocol

    inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    agent = wanted.agent or "*"
    kinds = wanted.kinds or frozenset(protocol.KIND_TOPIC)
    topics = sorted({protocol.KIND_TOPIC[kind] for kind in kinds if kind in protocol.KIND_TOPIC})
    subscribers = [
        session.declare_subscriber(
            protocol.key(agent, topic),
            lambda s: inbox.put((str(s.key_expr), s.payload.to_bytes())),
        )
        for topic in topics
    ]
    return _received(inbox, subscribers, wanted, duration, on_malformed)


def _received(
    inbox: queue.SimpleQueue[tuple[str, bytes]],
    subscribers: list[Any],
    wanted: EventFilter,
    duration: float | None,
    on_malformed: Callable[[str], None] | None,
) -> Iterator[Event]:
    from sensorimotor.services import protocol
    from sensorimotor.services.bus import undeclare_all

    end = None if duration is None else time.monotonic() + duration
    try:
        while end is None or time.monotonic() < end:
            wait = 0.25 if end is None else max(0.0, min(0.25, end - time.monotonic()))
            try:
                key_expr, payload = inbox.get(timeout=wait)
            except queue.Empty:
                continue
            try:
                event = protocol.decode_event(payload, *protocol.split_key(key_expr))
            except protocol.ProtocolError as exc:
                if key_expr.endswith("/control") and _is_control(payload):
                    continue  # a control command (pause, strategy): no event
                if on_malformed is not None:
                    on_malformed(f"{key_expr}: {exc}")
                continue
            if wanted(event):
                yield event
    finally:
        undeclare_all(subscribers)


def _is_control(payload: bytes) -> bool:
    from sensorimotor.services import protocol

    try:
        protocol.decode_control(payload)
    except protocol.ProtocolError:
        return False
    return True


def log_events(
    db: str,
    wanted: EventFilter,
    *,
    since: int | None = None,
    follow: bool = True,
    duration: float | None = None,
) -> Iterator[Event]:
    """The log's events after ``since`` (None: its end), then those appended while it is
    followed (for ``duration`` seconds)."""
    from sensorimotor.store.log import SqlLog

    end = None if duration is None else time.monotonic() + duration
    with SqlLog.open(db, create=False, readonly=True, follow=follow) as log:
        position = log.last_seq() if since is None else since
        while True:
            for stored in log.read(since=position, run=wanted.run, agent=wanted.agent):
                position = stored.seq
                if wanted(stored.event):
                    yield stored.event
            if not follow or (end is not None and time.monotonic() >= end):
                return
            time.sleep(POLL_S)


def main(
    events: Iterator[Event],
    out: TextIO | None = None,
    count: int | None = None,
) -> int:
    """Write ``events`` as JSON lines to ``out`` (stdout), each flushed; lines written."""
    out = out or sys.stdout
    written = 0
    for event in events:
        if count is not None and written >= count:
            break
        out.write(line(event) + "\n")
        out.flush()
        written += 1
    return written


def run(args: argparse.Namespace) -> int:
    wanted = filter_from_args(args)
    if args.count is not None and args.count < 1:
        raise UsageError(f"--count {args.count}; allowed: an integer >= 1")
    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration {args.duration}; allowed: seconds > 0")
    if args.since is not None and args.since < 0:
        raise UsageError(f"--since {args.since}; allowed: a seq >= 0")
    if args.db is None:
        if args.since is not None or args.no_follow:
            raise UsageError("--since and --no-follow read a log: give it with --db")
        from sensorimotor.cli.monitor import monitor_settings

        # as the monitor: a zenoh client, which the service's peer routes the adapters' events to
        return _from_bus(monitor_settings(args), wanted, args.count, args.duration)
    events = log_events(
        args.db, wanted, since=args.since, follow=not args.no_follow, duration=args.duration
    )
    main(events, count=args.count)
    return 0


def _from_bus(
    bus: BusSettings, wanted: EventFilter, count: int | None, duration: float | None
) -> int:
    from sensorimotor.services.bus import open_session

    def malformed(text: str) -> None:
        print(f"sct tail: malformed message {text}", file=sys.stderr)

    with open_session(bus) as session:
        main(bus_events(session, wanted, duration=duration, on_malformed=malformed), count=count)
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "tail",
        help="print each event as it goes by, one JSON line (from the bus, or follow a log)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_filter_arguments(p)
    p.add_argument(
        "--count",
        type=integer_in("events", 1),
        default=None,
        metavar="N",
        help="stop after N events",
    )
    add_duration_argument(p)
    log = p.add_argument_group("follow a log instead of the bus")
    add_db_argument(log)  # type: ignore[arg-type]
    log.add_argument(
        "--since",
        type=integer_in("seq", 0),
        default=None,
        metavar="SEQ",
        help="start after this seq (0: from the first event; default: the log's end)",
    )
    log.add_argument(
        "--no-follow", action="store_true", help="stop at the log's end instead of waiting"
    )
    add_bus_arguments(p, mode="client")
    p.epilog = f"Without --db, endpoints or a zenoh config it connects to {DEFAULT_ENDPOINT}."
    p.set_defaults(func=run)

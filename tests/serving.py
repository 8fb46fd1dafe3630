"""A real ``sct serve`` (``services.daemon.main``) in a thread of the test, for as long as a
``with`` lasts: it yields once the service is up, and stops it, checking its exit code, after."""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

from sensorimotor.services.daemon import ServeSettings
from sensorimotor.services.daemon import main as serve
from sensorimotor.services.service import SMCService
from tests.waiting import CEILING_S


@contextlib.contextmanager
def serving(settings: ServeSettings) -> Iterator[tuple[SMCService, str]]:
    """The running service and the endpoint it listens on (the first of ``settings.bus``)."""
    endpoint = settings.bus.listen[0]
    up, stop = threading.Event(), threading.Event()
    held: list[SMCService] = []
    outcome: list[int] = []

    def ready(service: SMCService) -> None:
        held.append(service)
        up.set()

    runner = threading.Thread(target=lambda: outcome.append(serve(settings, stop, ready)))
    runner.start()
    try:
        assert up.wait(CEILING_S), outcome
        yield held[0], endpoint
    finally:
        stop.set()
        runner.join(CEILING_S)
    assert outcome == [0]

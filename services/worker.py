"""The service's worker: one thread that takes the bus's messages in arrival order.

Every inbound topic comes through one zenoh FIFO channel (so a run announcement stays before
its first observation), and so do the worker's own messages (a stop, a sweep, the marks of
:meth:`Worker.wait_idle`), on a key that only this subscriber sees, after what arrived before
them.  The worker handles every message that is waiting, up to ``max_burst``, before it asks
for the burst to be committed (group commit).  After each message it polls the channel for
``spin_s`` (yielding the CPU) before it blocks: in a closed loop the next observation comes
well within that, and a thread that went to sleep in between runs its next step about 2.5
times slower (docs/performance.md).  An idle service does not spin.
"""

from __future__ import annotations

import itertools
import os
import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

import zenoh

from sensorimotor.services import protocol
from sensorimotor.services.commit import Committer

CHANNEL_CAPACITY = 1 << 16
"""Messages the inbound channel holds; a full channel holds up the session's receiving."""
_INBOUND = frozenset(protocol.INBOUND)


class Worker:
    """Calls ``handle(key_expr, payload, peer)`` for each inbound message and ``sweep()`` when asked
    to; has ``committer`` commit each burst once nothing more is waiting."""

    def __init__(
        self,
        session: zenoh.Session,
        handle: Callable[[str, bytes, str | None], None],
        sweep: Callable[[], None],
        committer: Committer,
    ) -> None:
        self.session = session
        self._handle, self._sweep, self._committer = handle, sweep, committer
        self._own_key = f"{protocol.key('_service', uuid.uuid4().hex)}/worker"
        self._marks: dict[int, threading.Event] = {}
        self._mark_ids = itertools.count(1)
        self._inbound: Any = None
        self._thread: threading.Thread | None = None
        self._sweeper: threading.Thread | None = None
        self._sweeping = threading.Event()
        self.in_burst = False
        """Set while a burst is being handled: its events wait for :meth:`end_burst`."""

    def start(self, spin_s: float, max_burst: int) -> Any:
        """Subscribe and start the thread; the subscriber (to undeclare at the end)."""
        self._inbound = self.session.declare_subscriber(
            f"{protocol.ROOT}/**", zenoh.handlers.FifoChannel(CHANNEL_CAPACITY)
        )
        self._thread = threading.Thread(
            target=self._work, args=(spin_s, max_burst), name="sct-service", daemon=True
        )
        self._thread.start()
        return self._inbound

    def sweep_every(self, period: float) -> None:
        """Ask for a sweep every ``period`` seconds (from a thread of its own)."""

        def tick() -> None:
            while not self._sweeping.wait(period):
                self.tell(b"sweep")

        self._sweeping.clear()
        self._sweeper = threading.Thread(target=tick, name="sct-sweeps", daemon=True)
        self._sweeper.start()

    def stop(self) -> bool:
        """Let it handle what came before, and end it; False where it was not running."""
        if self._sweeper is not None:
            self._sweeping.set()
            self._sweeper.join()
            self._sweeper = None
        if self._thread is None:
            return False
        self.tell(b"stop")
        self._thread.join()
        self._thread = None
        return True

    def tell(self, message: bytes) -> None:
        self.session.put(self._own_key, message, allowed_destination=zenoh.Locality.SESSION_LOCAL)

    def wait_idle(self, timeout: float) -> bool:
        """Block until every message that arrived before this call is handled (and its
        actions published); True at once where the worker is not running or has stopped."""
        if self._thread is None or not self._thread.is_alive():
            return True
        n = next(self._mark_ids)
        done = self._marks[n] = threading.Event()
        self.tell(b"mark %d" % n)
        deadline = time.monotonic() + timeout
        while not done.wait(0.02):
            if self._committer.failed is not None:
                return True
            if time.monotonic() > deadline:
                return False
        return True

    def _work(self, spin_s: float, max_burst: int) -> None:
        inbound, burst, committer = self._inbound, 0, self._committer
        while True:
            sample = inbound.try_recv() if burst < max_burst else None
            if sample is None and (burst or committer.pending):
                burst, self.in_burst = 0, False
                committer.commit()  # nothing more waiting: commit, then publish
                continue
            if sample is None and spin_s > 0 and not committer.busy:
                # (while the log thread commits, the next messages wait for its answers: the
                # worker sleeps and leaves the CPU to it, the bus and the agents)
                sample = _spin(inbound, spin_s)
            if sample is None:
                try:
                    sample = inbound.recv()
                except zenoh.ZError:  # undeclared under us: nothing more will come
                    return
            key_expr = str(sample.key_expr)
            if key_expr == self._own_key:
                burst, self.in_burst = 0, False
                committer.commit()  # a mark means handled and published; a stop, all of it
                committer.drain()
                if self._own(sample.payload.to_bytes()):
                    return
                continue
            if committer.failed is not None or key_expr.count("/") != 2:
                continue  # not sct/<agent>/<topic>; anything after a failure
            topic = key_expr.rpartition("/")[2]
            if topic not in _INBOUND:
                continue  # actions (ours), monitor traffic
            try:
                self.in_burst = True
                burst += 1
                peer = None
                if topic == "run":  # the sending peer, where the bus names it (new runs are
                    source = sample.source_info  # limited per peer)
                    peer = None if source is None else str(source.source_id.zid)
                self._handle(key_expr, sample.payload.to_bytes(), peer)
            except Exception as exc:  # the store or the bus failed: the fold may be ahead
                committer.fail(exc)

    def _own(self, message: bytes) -> bool:
        """A stop (True), a sweep, or a mark of :meth:`wait_idle`."""
        if message == b"stop":
            return True
        if message == b"sweep":
            try:
                self._sweep()
            except Exception as exc:  # the store failed (a lost ownership among others)
                self._committer.fail(exc)
            return False
        done = self._marks.pop(int(message.split()[1]), None)
        if done is not None:
            done.set()
        return False


def _spin(inbound: Any, spin_s: float) -> Any:
    """Poll for the next message for ``spin_s``, giving up the CPU between polls."""
    deadline = time.perf_counter() + spin_s
    while time.perf_counter() < deadline:
        os.sched_yield()
        sample = inbound.try_recv()
        if sample is not None:
            return sample
    return None

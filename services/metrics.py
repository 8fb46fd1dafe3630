"""Prometheus metrics of ``sct serve`` (``--metrics PORT``), with prometheus-client.

The interface the service uses is small and explicit:

* ``observe_step(n=1)``: steps answered (an action published for an observation);
* ``observe_rejection(reason)``: a message refused, by its reason (``too-large``, ...);
* ``observe_commit(seconds)``: one commit of events to the log, how long it took;
* gauges read when Prometheus scrapes, from callbacks given to :class:`Metrics`: the log's
  and the archive's size in bytes, the agents in memory.

Counters that a service already keeps can be read instead of pushed: ``steps`` and
``rejections`` callbacks (a total, and a count per reason) are exported as the same counters,
so a service need not call ``observe_step``/``observe_rejection`` at all where it counts them
itself.  The process's resident memory, CPU time and open files come from
prometheus-client's own process collector (``process_resident_memory_bytes``, ...).

Every metric lives in a registry of the :class:`Metrics` object (not the library's global
one), served on 127.0.0.1 by :meth:`Metrics.serve`.  Metric names (docs/deploy.md has the
Grafana queries): ``sct_steps_total``, ``sct_rejections_total{reason}``,
``sct_commit_seconds`` (a histogram), ``sct_log_bytes``, ``sct_archive_bytes``, ``sct_agents``.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Iterator, Mapping
from typing import Any

__all__ = ["COMMIT_BUCKETS", "INSTALL", "Metrics"]

INSTALL = "metrics need prometheus-client: pip install 'sensorimotor[metrics]'"
COMMIT_BUCKETS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5)
"""Seconds: a commit of a burst to SQLite takes about a millisecond, to PostgreSQL a few."""


def _prometheus() -> Any:
    try:
        import prometheus_client
    except ImportError:
        raise ImportError(INSTALL) from None
    return prometheus_client


class Metrics:
    """The service's metrics (module docstring)."""

    def __init__(
        self,
        *,
        log_bytes: Callable[[], float] | None = None,
        archive_bytes: Callable[[], float] | None = None,
        agents: Callable[[], float] | None = None,
        steps: Callable[[], float] | None = None,
        rejections: Callable[[], Mapping[str, float]] | None = None,
    ) -> None:
        pc = _prometheus()
        self.registry = pc.CollectorRegistry()
        pc.ProcessCollector(registry=self.registry)
        self._lock = threading.Lock()
        self._steps = 0.0
        self._rejections: dict[str, float] = {}

        self._read_steps, self._read_rejections = steps, rejections
        self.registry.register(_Counted(self))
        self.commit = pc.Histogram(
            "sct_commit_seconds",
            "Time to commit one burst of events to the log",
            buckets=COMMIT_BUCKETS,
            registry=self.registry,
        )
        for name, doc, read in (
            ("sct_log_bytes", "Size of the live log (database files)", log_bytes),
            ("sct_archive_bytes", "Size of the archived segments", archive_bytes),
            ("sct_agents", "Agents in memory", agents),
        ):
            gauge = pc.Gauge(name, doc, registry=self.registry)
            gauge.set_function(read if read is not None else (lambda: 0.0))

    def counted(self) -> tuple[float, dict[str, float]]:
        """Steps and rejections by reason: pushed counts plus what the callbacks read."""
        with self._lock:
            total = self._steps
            by_reason = dict(self._rejections)
        if self._read_steps is not None:
            total += float(self._read_steps())
        if self._read_rejections is not None:
            for reason, n in self._read_rejections().items():
                by_reason[reason] = by_reason.get(reason, 0.0) + float(n)
        return total, by_reason

    # -- what the service calls ------------------------------------------------------------
    def observe_step(self, n: int = 1) -> None:
        with self._lock:
            self._steps += n

    def observe_rejection(self, reason: str) -> None:
        with self._lock:
            self._rejections[reason] = self._rejections.get(reason, 0.0) + 1.0

    def observe_commit(self, seconds: float) -> None:
        self.commit.observe(seconds)

    # -- exposition ------------------------------------------------------------------------
    def exposition(self) -> bytes:
        """The metrics in Prometheus's text format (what a scrape gets)."""
        return bytes(_prometheus().generate_latest(self.registry))

    @contextlib.contextmanager
    def serve(self, port: int, host: str = "127.0.0.1") -> Iterator[int]:
        """Serve ``/metrics`` on ``host:port`` (0: any free port) while in the ``with``; the
        port."""
        server, thread = _prometheus().start_http_server(port, addr=host, registry=self.registry)
        try:
            yield int(server.server_port)
        finally:
            server.shutdown()
            server.server_close()
            thread.join()


class _Counted:
    """The collector of ``sct_steps_total`` and ``sct_rejections_total``."""

    def __init__(self, metrics: Metrics) -> None:
        self.metrics = metrics

    def collect(self) -> Iterator[Any]:
        from prometheus_client.core import CounterMetricFamily

        total, by_reason = self.metrics.counted()
        yield CounterMetricFamily("sct_steps", "Steps answered", value=total)
        family = CounterMetricFamily(
            "sct_rejections", "Messages refused, by reason", labels=["reason"]
        )
        for reason, n in sorted(by_reason.items()):
            family.add_metric([reason], n)
        yield family

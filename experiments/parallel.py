"""The runs of an experiment as jobs: one after another here, in worker processes, or on Ray.

A :class:`Job` is one run of an experiment (one seed of one condition): ``task(log, *args,
progress)``, a function at the top level of a module (so that a worker process or a Ray node
imports it by name), writes the run's events to ``log`` and returns the run's numbers. A
worker does a job (:func:`perform`) into an event log of its own, kept in memory, its progress
counted; the experiment's log then takes each job's events whole, in the order of the jobs,
whatever order they end in. So it holds the events of a serial run in the same order, with the
same seqs (a job's log counts from 0: :attr:`Done.seq` is where it starts in the experiment's),
and what the experiment computes from the jobs' returns is the same.

* :class:`Serial`: in this process, one job after another (progress step by step);
* :class:`Workers`: ``n`` worker processes on this machine (started with ``spawn``, a fresh
  interpreter each; they ignore Ctrl-C, which is this process's to handle);
* :class:`RayCluster`: tasks on a Ray cluster (``ray`` is the optional extra ``ray``), each
  asking for one CPU.

Progress comes from a job when it is done (its steps at once; step by step only in
:class:`Serial`), and ``on_run(done, started)`` counts the runs. Ctrl-C (``KeyboardInterrupt``)
stops the workers and hands the log every job that had ended, whole (a worker's job is never
written in part), before the interrupt goes on: :attr:`Runner.kept` names the runs in the log,
:attr:`Runner.cut` the one :class:`Serial` was running (in the log up to where it stopped),
:attr:`Runner.lost` those stopped or never started.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import pickle
import signal
import socket
import tempfile
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from sct_model.events import Event
from sensorimotor.experiments.common import EventLog, Progress

__all__ = [
    "Done",
    "Job",
    "RayCluster",
    "Runner",
    "RunnerError",
    "Serial",
    "Workers",
    "perform",
    "perform_to_file",
    "serial",
]

RAY_MISSING = "Ray is not installed: pip install 'sensorimotor[ray]'"
CONNECT_S = 10.0
"""How long a cluster's address is given to answer."""


class RunnerError(ValueError):
    """A runner that cannot run: a bad number of workers, no Ray, a cluster out of reach."""


@dataclass(frozen=True)
class Job:
    """One run: ``task(log, *args, progress)`` (a module's top-level function) under run id
    ``name``."""

    name: str
    task: Callable[..., Any]
    args: tuple[Any, ...] = ()


@dataclass(frozen=True)
class Finished:
    """A job done: what its task returned, its events, the steps its progress counted."""

    value: Any
    events: list[Event]
    steps: int


@dataclass(frozen=True)
class Done:
    """A job in the experiment's log: what it returned, and ``seq``, the log's seq before its
    events (add it to a seq the job counted in its own log)."""

    value: Any
    seq: int


def perform(job: Job) -> Finished:
    """Run ``job`` into a log of its own, kept in memory, counting its steps (in a worker)."""
    events: list[Event] = []
    log = EventLog(events.extend)
    steps = 0

    def count(n: int) -> None:
        nonlocal steps
        steps += n

    value = job.task(log, *job.args, count)
    log.flush()
    return Finished(value, events, steps)


def perform_to_file(job: Job, folder: str) -> str:
    """:func:`perform` in a worker of :class:`Workers`: the job's :class:`Finished` pickled into
    a file of ``folder`` (written whole, then renamed), and only its path sent back.  A worker
    ended by Ctrl-C while it sends a run's events (megabytes) would leave half a message in the
    pool's one result pipe, whose read then never ends; a path is one write to the pipe, which
    the system makes whole or not at all."""
    path = os.path.join(folder, f"{os.getpid()}-{threading.get_ident()}-{job.name}.pickle")
    with open(path + ".part", "wb") as fh:
        pickle.dump(perform(job), fh, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(path + ".part", path)
    return path


def _finished(path: str) -> Finished:
    """The :class:`Finished` that :func:`perform_to_file` left at ``path`` (the file removed)."""
    with open(path, "rb") as fh:
        finished: Finished = pickle.load(fh)
    os.remove(path)
    return finished


def _no_runs(_done: int, _started: int) -> None:
    return None


@dataclass(kw_only=True)
class Runner:
    """Runs jobs (:meth:`run`); a context manager (what it holds is let go on leaving)."""

    on_run: Callable[[int, int], None] = _no_runs
    """Called with the runs done and the runs started so far, after each run."""
    kept: list[str] = field(default_factory=list)
    """The runs whose events are in the experiment's log, in the log's order."""
    cut: list[str] = field(default_factory=list)
    """The run stopped by Ctrl-C whose events so far are in the log (:class:`Serial`)."""
    lost: list[str] = field(default_factory=list)
    """The runs stopped by Ctrl-C, or never started, none of whose events are in the log."""

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Let go of what the runner holds (its pool, its cluster connection); safe twice."""

    def begin(self, on_run: Callable[[int, int], None] = _no_runs) -> None:
        """A new experiment: no runs kept, cut or lost yet; ``on_run`` counts its runs."""
        self.on_run = on_run
        self.kept, self.cut, self.lost = [], [], []

    def run(self, jobs: Sequence[Job], log: EventLog, progress: Progress) -> list[Done]:
        """Every job; their events go to ``log`` in the order of ``jobs``, each job's whole."""
        merge = _Merge(self, jobs, log, progress)
        try:
            self._perform(jobs, merge)
        except KeyboardInterrupt:
            merge.stop()
            raise
        return merge.done

    def values(self, jobs: Sequence[Job], log: EventLog, progress: Progress) -> list[Any]:
        """What each job returned, in the order of ``jobs`` (:meth:`run`)."""
        return [d.value for d in self.run(jobs, log, progress)]

    def _perform(self, jobs: Sequence[Job], merge: _Merge) -> None:
        raise NotImplementedError


class Serial(Runner):
    """One job after another in this process, its events passed on to the log as it runs (so
    Ctrl-C keeps the run it stopped, in part: :attr:`Runner.cut`)."""

    def _perform(self, jobs: Sequence[Job], merge: _Merge) -> None:
        for i, job in enumerate(jobs):
            merge.stream(i, job)


@dataclass(kw_only=True)
class Workers(Runner):
    """``workers`` processes on this machine (module docstring)."""

    workers: int = 2
    _pool: ProcessPoolExecutor | None = None
    _children: set[int] = field(default_factory=set)
    _folder: tempfile.TemporaryDirectory[str] | None = None

    def __post_init__(self) -> None:
        if isinstance(self.workers, bool) or not isinstance(self.workers, int):
            raise RunnerError(f"workers {self.workers!r}; allowed: a whole number >= 1")
        if self.workers < 1:
            raise RunnerError(f"workers {self.workers}; allowed: >= 1")

    def __enter__(self) -> Workers:
        self._children = {p.pid or 0 for p in multiprocessing.active_children()}
        self._folder = tempfile.TemporaryDirectory(prefix="sct-runs-")
        self._pool = ProcessPoolExecutor(
            self.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_no_ctrl_c
        )
        return self

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._folder is not None:
            self._folder.cleanup()
            self._folder = None

    def _perform(self, jobs: Sequence[Job], merge: _Merge) -> None:
        if self._pool is None or self._folder is None:
            raise RuntimeError("Workers is used in a with block")
        folder = self._folder.name
        futures = {self._pool.submit(perform_to_file, job, folder): i for i, job in enumerate(jobs)}
        pending: set[Future[str]] = set(futures)
        try:
            while pending:
                ready, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in sorted(ready, key=futures.__getitem__):
                    merge.finished(futures[future], _finished(future.result()))
        except KeyboardInterrupt:
            for future in futures:
                future.cancel()
            self._end_workers()
            for future, i in futures.items():  # those that ended before the workers did
                ended = future.done() and not future.cancelled() and future.exception() is None
                if ended and i not in merge.given:
                    merge.finished(i, _finished(future.result()))
            raise

    def _end_workers(self) -> None:
        """Terminate the pool's processes (the children started since it was made)."""
        for child in multiprocessing.active_children():
            if child.pid not in self._children:
                child.terminate()
        for child in multiprocessing.active_children():
            if child.pid not in self._children:
                child.join()


def serial(runner: Runner | None) -> Runner:
    """``runner``, or a :class:`Serial` one where it is None (an experiment run in process)."""
    return runner if runner is not None else Serial()


def _no_ctrl_c() -> None:
    """A worker leaves SIGINT to the process that started it (which ends the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@dataclass(kw_only=True)
class RayCluster(Runner):
    """Ray tasks on the cluster at ``address`` (``local``: one started on this machine, on
    loopback, with as many CPUs as it has)."""

    address: str = "local"
    _ray: Any = None

    def __enter__(self) -> RayCluster:
        local = self.address == "local"
        if local:  # a node of no cluster: Ray's servers listen on loopback only
            os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
        try:
            import ray
        except ImportError:
            raise RunnerError(RAY_MISSING) from None
        options: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": False,
            "logging_level": logging.WARNING,
        }
        if not local:
            _reachable(self.address)
        try:
            ray.init(address=self.address, **options)
        except (ConnectionError, ValueError, RuntimeError, TimeoutError) as exc:
            raise RunnerError(f"--ray {self.address}: {_first_line(exc)}") from None
        self._ray = ray
        return self

    def close(self) -> None:
        if self._ray is not None:
            self._ray.shutdown()
            self._ray = None

    def _perform(self, jobs: Sequence[Job], merge: _Merge) -> None:
        ray = self._ray
        if ray is None:
            raise RuntimeError("RayCluster is used in a with block")
        task = ray.remote(num_cpus=1, max_retries=0)(perform)
        refs = {task.remote(job): i for i, job in enumerate(jobs)}
        pending = list(refs)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                for ref in ready:
                    merge.finished(refs[ref], ray.get(ref))
        except KeyboardInterrupt:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise


def _reachable(address: str) -> None:
    """A cluster's ``HOST:PORT`` (or ``ray://HOST:PORT``) answers a connection, or
    :class:`RunnerError` (Ray itself would try for minutes)."""
    where = address.removeprefix("ray://")
    host, colon, port = where.rpartition(":")
    if not colon or not port.isdigit():
        if address == "auto":
            return
        raise RunnerError(f"--ray {address!r}; allowed: local, auto, HOST:PORT or ray://HOST:PORT")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_S):
            pass
    except OSError as exc:
        raise RunnerError(
            f"--ray {address}: no Ray cluster answers there ({exc.strerror or exc}); start "
            "its head with `ray start --head`, or give another address"
        ) from None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


class _Merge:
    """The experiment's log takes the jobs' events in the jobs' order, each job whole."""

    def __init__(
        self, runner: Runner, jobs: Sequence[Job], log: EventLog, progress: Progress
    ) -> None:
        self.runner, self.jobs, self.log, self.progress = runner, jobs, log, progress
        self.waiting: dict[int, Finished] = {}
        self.given: set[int] = set()
        self.done: list[Done] = []
        self.before = len(runner.kept)
        self.streaming: tuple[int, EventLog] | None = None

    def _counted(self) -> None:
        self.runner.on_run(self.before + len(self.given), self.before + len(self.jobs))

    def finished(self, i: int, job: Finished) -> None:
        """Job ``i`` is done (in a worker): its steps to the progress, its events to the log
        once those of the jobs before it are there."""
        self.progress(job.steps)
        self.waiting[i] = job
        self.given.add(i)
        self._counted()
        while len(self.done) in self.waiting:
            self._write(len(self.done))

    def _write(self, i: int) -> None:
        job = self.waiting.pop(i)
        with _whole():
            self.done.append(Done(job.value, self.log.seq()))
            for event in job.events:
                self.log.add(event)
            self.log.flush()
            self.runner.kept.append(self.jobs[i].name)

    def stream(self, i: int, job: Job) -> None:
        """Job ``i`` here, now: its events go on to the log as it runs."""
        seq = self.log.seq()
        own = EventLog(self._add)
        self.streaming = (i, own)
        value = job.task(own, *job.args, self.progress)
        own.flush()
        self.streaming = None
        self.done.append(Done(value, seq))
        self.runner.kept.append(job.name)
        self.given.add(i)
        self._counted()

    def _add(self, events: Sequence[Event]) -> None:
        for event in events:
            self.log.add(event)

    def stop(self) -> None:
        """Ctrl-C: the jobs that ended go to the log (in their order), the rest are lost."""
        for i in sorted(self.waiting):
            self._write(i)
        if self.streaming is not None:
            i, own = self.streaming
            own.flush()
            self.log.flush()
            self.runner.cut.append(self.jobs[i].name)
        gone = {*self.runner.kept, *self.runner.cut}
        self.runner.lost.extend(j.name for j in self.jobs if j.name not in gone)


@contextmanager
def _whole() -> Iterator[None]:
    """Ctrl-C waits until the block is done (a job's events go to the log whole)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pressed: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, _frame: pressed.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if pressed:
        raise KeyboardInterrupt

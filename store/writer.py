"""The batched writer: one thread that commits what many callers submit, in batches.

Callers :meth:`~BatchWriter.submit` events and get a :class:`Ticket`.  Submissions are
gathered into a group until it holds ``max_batch`` events or ``max_delay`` seconds have
passed since its first one; the writer thread appends each group in one transaction and
resolves its tickets with the :class:`Receipt` of that commit only after it
committed (the acknowledgement).  A submission is atomic: if a group's transaction fails, the
writer retries its submissions one by one, so that one bad submission fails alone.  A
submission may name the stream positions it expects (``expected``, the write discipline of
``Recorder.append``); a group holds at most one expectation per stream and none for a stream
that an earlier submission of the group writes (such a submission starts a new group), so
that each is checked against the log as its caller saw it.

``with BatchWriter(...)`` flushes and closes; :meth:`~BatchWriter.close` is safe to call twice.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence

from sct_model.events import Event
from sensorimotor.store.recorder import Receipt, Recorder, Stream


class WriterClosed(RuntimeError):
    """The writer was closed; nothing more can be submitted."""


class _Group:
    """Submissions committed together; one event wakes all their waiters."""

    __slots__ = (
        "count",
        "deadline",
        "done",
        "errors",
        "expected",
        "receipt",
        "receipts",
        "streams",
        "submissions",
    )

    def __init__(self, deadline: float) -> None:
        self.submissions: list[tuple[Event, ...]] = []
        self.expected: list[Mapping[Stream, int] | None] = []
        self.streams: set[Stream] = set()
        self.count = 0
        self.deadline = deadline
        self.done = threading.Event()
        self.receipt: Receipt | None = None
        self.receipts: dict[int, Receipt] = {}
        self.errors: dict[int, BaseException] = {}


class Ticket:
    """The acknowledgement of one submission: :meth:`result` waits for its commit."""

    __slots__ = ("_group", "_index")

    def __init__(self, group: _Group, index: int) -> None:
        self._group = group
        self._index = index

    def done(self) -> bool:
        return self._group.done.is_set()

    def result(self, timeout: float | None = None) -> Receipt:
        """The receipt of the commit that stored this submission; raises its error."""
        group = self._group
        if not group.done.wait(timeout):
            raise TimeoutError("the log writer has not committed this submission yet")
        error = group.errors.get(self._index)
        if error is not None:
            raise error
        receipt = group.receipts.get(self._index, group.receipt)
        if receipt is None:  # pragma: no cover - every finished group has one
            raise RuntimeError("the log writer finished without a receipt")
        return receipt


class BatchWriter:
    """A writer thread owning one recorder (opened in the thread by ``open_recorder``)."""

    def __init__(
        self,
        open_recorder: Callable[[], Recorder],
        *,
        max_batch: int = 500,
        max_delay: float = 0.002,
        max_pending: int = 100_000,
        name: str = "sct-log-writer",
    ) -> None:
        if max_batch < 1 or max_delay < 0 or max_pending < max_batch:
            raise ValueError("need max_batch >= 1, max_delay >= 0, max_pending >= max_batch")
        self.max_batch = max_batch
        self.max_delay = max_delay
        self.max_pending = max_pending
        self.commits = 0
        """Number of transactions committed so far (a statistic)."""
        self._open: _Group | None = None
        self._sealed: deque[_Group] = deque()
        self._pending = 0
        self._closing = False
        self._closed = False
        self._cond = threading.Condition()
        self._started = threading.Event()
        self._open_error: BaseException | None = None
        self._thread = threading.Thread(
            target=self._run, args=(open_recorder,), name=name, daemon=True
        )
        self._thread.start()
        self._started.wait()
        if self._open_error is not None:
            self._thread.join()
            raise self._open_error

    # -- callers ------------------------------------------------------------------------
    def submit(
        self,
        events: Sequence[Event],
        *,
        now: bool = False,
        expected: Mapping[Stream, int] | None = None,
    ) -> Ticket:
        """Queue ``events`` (appended together, in order); its ticket resolves after commit.
        ``now``: commit the current group without waiting for ``max_delay``.  ``expected``:
        the stream positions the caller expects (``Recorder.append``)."""
        batch = tuple(events)
        with self._cond:
            if self._closing:
                raise WriterClosed("the log writer is closed")
            while self._pending >= self.max_pending and not self._closing:
                self._cond.wait()
            group = self._open
            if group is not None and expected and not group.streams.isdisjoint(expected):
                self._sealed.append(group)  # checked against the log before this group
                self._open = group = None
                self._cond.notify_all()
            if group is None:
                group = self._open = _Group(time.monotonic() + self.max_delay)
                self._cond.notify_all()  # the writer starts the group's clock
            ticket = Ticket(group, len(group.submissions))
            group.submissions.append(batch)
            group.expected.append(expected)
            group.streams.update((e.run, e.agent) for e in batch)
            group.streams.update(expected or ())
            group.count += len(batch)
            self._pending += len(batch)
            if now or group.count >= self.max_batch:
                self._sealed.append(group)
                self._open = None
                self._cond.notify_all()
        return ticket

    def append(
        self,
        events: Sequence[Event],
        *,
        now: bool = False,
        expected: Mapping[Stream, int] | None = None,
    ) -> Receipt:
        """Submit and wait for the commit (up to ``max_delay`` for others to join, unless
        ``now``)."""
        return self.submit(events, now=now, expected=expected).result()

    def flush(self) -> None:
        """Wait until everything submitted before this call is committed (or failed)."""
        self.submit((), now=True).result()

    def close(self) -> None:
        """Commit what is queued, stop the thread, close the recorder; safe to call twice."""
        with self._cond:
            if self._closed:
                return
            self._closing = True
            self._cond.notify_all()
        self._thread.join()
        self._closed = True

    def __enter__(self) -> BatchWriter:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- the writer thread --------------------------------------------------------------
    def _run(self, open_recorder: Callable[[], Recorder]) -> None:
        try:
            recorder = open_recorder()
        except BaseException as exc:
            self._open_error = exc
            with self._cond:
                self._closing = True
            self._started.set()
            return
        self._started.set()
        try:
            while (group := self._take()) is not None:
                self._commit(recorder, group)
        finally:
            recorder.close()

    def _take(self) -> _Group | None:
        with self._cond:
            while True:
                if self._sealed:
                    group = self._sealed.popleft()
                    break
                current = self._open
                if current is not None:
                    remaining = current.deadline - time.monotonic()
                    if remaining <= 0 or self._closing:
                        group, self._open = current, None
                        break
                    self._cond.wait(remaining)
                    continue
                if self._closing:
                    return None
                self._cond.wait()
            self._pending -= group.count
            self._cond.notify_all()  # room for blocked submitters
            return group

    def _commit(self, recorder: Recorder, group: _Group) -> None:
        try:
            events = [e for batch in group.submissions for e in batch]
            if not events:  # only flush markers
                group.receipt = Receipt(0, 0, recorder.last_seq())
                return
            named = [e for e in group.expected if e is not None]
            expected = {k: v for e in named for k, v in e.items()} if named else None
            try:
                group.receipt = recorder.append(events, expected=expected)
                self.commits += 1
            except Exception as exc:
                self._one_by_one(recorder, group, exc)
        except BaseException as exc:  # pragma: no cover - e.g. the recorder is broken
            for index in range(len(group.submissions)):
                group.errors.setdefault(index, exc)
        finally:
            group.done.set()

    def _one_by_one(self, recorder: Recorder, group: _Group, exc: Exception) -> None:
        if len(group.submissions) == 1:
            group.errors[0] = exc
            return
        for index, batch in enumerate(group.submissions):
            try:
                group.receipts[index] = recorder.append(batch, expected=group.expected[index])
                self.commits += 1
            except Exception as single:
                group.errors[index] = single

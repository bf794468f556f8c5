"""A bounded queue and one worker thread, so slow handlers never stall the transport's callbacks.

Overflow drops the newest item and counts it; the counts are published on the health topic. Each
subscription's samples wait in a backlog of their own (bounded by `capacity` too), which the worker
takes in one job: the transport's thread does one append per sample and the worker wakes once per
batch, not once per sample.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

_BATCH = 4096  # within a long batch job, the worker looks at the clock (idle hooks) every _BATCH samples


class Dispatcher:
    def __init__(
        self,
        *,
        capacity: int = 100_000,
        idle_s: float = 0.2,
        on_idle: Callable[[], None] | None = None,
        name: str = "prospect-dispatch",
    ) -> None:
        self.capacity = capacity
        self._counted = 0  # received, but for the samples the feeders queued (`taken` and the backlogs)
        self.taken = 0  # samples the worker took from the feeders' backlogs
        self.processed = 0
        self.dropped = 0
        self.handler_errors = 0
        self._queue: deque[tuple[Callable[[Any], None], Any]] = deque()
        self._backlogs: list[deque] = []  # one per feeder: samples the worker has not taken yet
        self._wake = threading.Event()
        self._idle_s = idle_s
        self._idle_ns = int(idle_s * 1e9)
        self._next_idle = 0
        self._idle_hooks: list[Callable[[], None]] = [on_idle] if on_idle is not None else []
        self._stop = False
        self._sleeping = False
        self._errors_reported: set[str] = set()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def depth(self) -> int:
        """Items waiting: queued jobs and samples in the feeders' backlogs."""
        return len(self._queue) + sum(len(b) for b in self._backlogs)

    @property
    def received(self) -> int:
        """Items handed to this dispatcher, the dropped ones included."""
        return self._counted + self.taken + sum(len(b) for b in self._backlogs)

    def submit(self, handler: Callable[[Any], None], item: Any) -> bool:
        """Queue one item for `handler`; False (and counted) when the queue is full."""
        self._counted += 1
        if len(self._queue) >= self.capacity:
            self.dropped += 1
            return False
        self._queue.append((handler, item))
        if self._sleeping:  # Event.set costs more than the append: only wake a waiting worker
            self._wake.set()
        return True

    def feeder(
        self, handler: Callable[[Any], None], convert: Callable[[Any, Any], Any], state: Any = None
    ) -> Callable[[Any], None]:
        """A transport callback for one subscription: the hot path of the recorder.

        On the transport's thread it only appends the raw sample to the subscription's backlog (at
        `capacity` samples: dropped, counted). The worker takes the whole backlog as one job of the
        FIFO queue and runs `handler(convert(sample, state))` for each sample, in arrival order: a
        job queued after a sample arrived (a sync query) runs after that sample."""
        backlog: deque[Any] = deque()
        scheduled = [False]  # a batch job for `backlog` is queued and has not started
        self._backlogs.append(backlog)
        queue, wake, capacity = self._queue, self._wake, self.capacity
        take = backlog.popleft

        def take_batch() -> None:
            scheduled[0] = False  # first: a sample appended from now on queues the next job
            left = len(backlog)
            self.taken += left
            while left:
                n = min(left, _BATCH)
                left -= n
                failed = 0
                for _ in range(n):
                    sample = take()
                    try:
                        handler(convert(sample, state))
                    except Exception as e:  # a faulty handler must not kill the worker: counted, reported once
                        failed += 1
                        self._report(handler, e)
                self.processed += n - failed
                if left:
                    self._idle_if_due()  # a long backlog: the idle hooks still run every idle_s

        def feed(sample: Any) -> None:
            if len(backlog) >= capacity:
                self._counted += 1
                self.dropped += 1
                return
            backlog.append(sample)
            if not scheduled[0]:  # after the append: a job that has not started yet takes this sample
                scheduled[0] = True
                queue.append((_call, take_batch))
                if self._sleeping:  # Event.set costs more than the append: only wake a waiting worker
                    wake.set()

        return feed

    def run_now(self, handler: Callable[[Any], None], item: Any) -> None:
        """Handle `item` on the calling thread, beside the queue (urgent inputs), counted and guarded."""
        self._counted += 1
        if self._guarded(handler, item):
            self.processed += 1

    def submit_control(self, fn: Callable[[], None]) -> None:
        """Queue a control job (a query reply, a flush); never dropped, runs in FIFO order."""
        self._queue.append((_call, fn))
        self._wake.set()

    def add_idle_hook(self, hook: Callable[[], None]) -> None:
        """Run `hook` on the worker whenever the queue is empty, at least every `idle_s`."""
        self._idle_hooks.append(hook)

    def _run(self) -> None:
        queue = self._queue
        self._next_idle = time.monotonic_ns() + self._idle_ns
        while True:
            while queue:
                handler, item = queue.popleft()
                if self._guarded(handler, item) and handler is not _call:
                    self.processed += 1
                if time.monotonic_ns() >= self._next_idle:  # a steady stream never empties the queue for long
                    break
            if self._stop:
                return
            self._sleeping = True
            if not queue:
                self._wake.wait(self._idle_s)
            self._sleeping = False
            self._wake.clear()
            now = time.monotonic_ns()
            if (not queue or now >= self._next_idle) and not self._stop:
                self._idle(now)

    def _idle_if_due(self) -> None:
        now = time.monotonic_ns()
        if now >= self._next_idle:
            self._idle(now)

    def _idle(self, now: int) -> None:
        self._next_idle = now + self._idle_ns
        for hook in self._idle_hooks:
            self._guarded(_call, hook)

    def _guarded(self, handler: Callable[[Any], None], item: Any) -> bool:
        try:
            handler(item)
            return True
        except Exception as e:  # a faulty handler must not kill the worker: counted, reported once
            self._report(item if handler is _call else handler, e)
            return False

    def _report(self, where: Any, e: Exception) -> None:
        self.handler_errors += 1
        kind = f"{getattr(where, '__qualname__', where)}: {type(e).__name__}"
        if kind not in self._errors_reported:
            self._errors_reported.add(kind)
            print(f"prospect: handler error in {kind}: {e}", file=sys.stderr)

    def drain(self, timeout_s: float = 10.0) -> bool:
        """Block until everything queued so far has run."""
        done = threading.Event()
        self.submit_control(done.set)
        return done.wait(timeout_s)

    def close(self, timeout_s: float = 10.0) -> None:
        self._stop = True
        self._wake.set()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)


def _call(fn: Callable[[], None]) -> None:
    fn()

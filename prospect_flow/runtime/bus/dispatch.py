"""A bounded queue and one worker thread, so slow handlers never stall the transport's callbacks.

Overflow drops the newest item and counts it; the counts are published on the health topic.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any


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
        self.received = 0
        self.processed = 0
        self.dropped = 0
        self.handler_errors = 0
        self._queue: deque[tuple[Callable[[Any], None], Any]] = deque()
        self._wake = threading.Event()
        self._idle_s = idle_s
        self._idle_hooks: list[Callable[[], None]] = [on_idle] if on_idle is not None else []
        self._stop = False
        self._sleeping = False
        self._errors_reported: set[str] = set()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def depth(self) -> int:
        return len(self._queue)

    def submit(self, handler: Callable[[Any], None], item: Any) -> bool:
        """Queue one item for `handler`; False (and counted) when the queue is full."""
        self.received += 1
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
        """A transport callback that queues `convert(sample, state)` for `handler`: the hot path of the
        recorder (every line runs per sample on the transport's thread); full queue: dropped, counted."""
        queue, wake, capacity = self._queue, self._wake, self.capacity

        def feed(sample: Any) -> None:
            self.received += 1
            if len(queue) >= capacity:
                self.dropped += 1
                return
            queue.append((handler, convert(sample, state)))
            if self._sleeping:  # Event.set costs more than the append: only wake a waiting worker
                wake.set()

        return feed

    def run_now(self, handler: Callable[[Any], None], item: Any) -> None:
        """Handle `item` on the calling thread, beside the queue (urgent inputs), counted and guarded."""
        self.received += 1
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
        idle_ns = int(self._idle_s * 1e9)
        next_idle = time.monotonic_ns() + idle_ns
        while True:
            while queue:
                handler, item = queue.popleft()
                if self._guarded(handler, item) and handler is not _call:
                    self.processed += 1
                if time.monotonic_ns() >= next_idle:  # a steady stream never empties the queue for long
                    break
            if self._stop:
                return
            self._sleeping = True
            if not queue:
                self._wake.wait(self._idle_s)
            self._sleeping = False
            self._wake.clear()
            now = time.monotonic_ns()
            if (not queue or now >= next_idle) and not self._stop:
                next_idle = now + idle_ns
                for hook in self._idle_hooks:
                    self._guarded(_call, hook)

    def _guarded(self, handler: Callable[[Any], None], item: Any) -> bool:
        try:
            handler(item)
            return True
        except Exception as e:  # a faulty handler must not kill the worker: counted, reported once
            self.handler_errors += 1
            where = item if handler is _call else handler
            kind = f"{getattr(where, '__qualname__', where)}: {type(e).__name__}"
            if kind not in self._errors_reported:
                self._errors_reported.add(kind)
                print(f"prospect: handler error in {kind}: {e}", file=sys.stderr)
            return False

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

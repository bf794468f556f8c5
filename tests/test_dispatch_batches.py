"""The dispatcher's feeders: one append per sample on the transport's thread, batches on the worker,
arrival order and FIFO with control jobs kept, overflow dropped and counted."""

from __future__ import annotations

import threading

from prospect_flow.runtime.bus import dispatch
from prospect_flow.runtime.bus.dispatch import Dispatcher


def _blocked(d: Dispatcher) -> threading.Event:
    """Hold the worker in a job until the returned event is set."""
    gate, inside = threading.Event(), threading.Event()

    def hold() -> None:
        inside.set()
        gate.wait(10)

    d.submit_control(hold)
    assert inside.wait(10)
    return gate


def test_a_feeder_hands_samples_over_in_order_and_a_later_job_sees_every_earlier_sample():
    d = Dispatcher()
    seen: list = []
    feed = d.feeder(seen.append, lambda sample, state: (state, sample), "a")
    other = d.feeder(seen.append, lambda sample, state: (state, sample), "b")
    gate = _blocked(d)
    for i in range(10):
        feed(i)
    other(0)
    d.submit_control(lambda: seen.append("sync"))
    for i in range(10, 20):
        feed(i)
    assert d.depth == 3 + 21  # two batch jobs and the sync (the held job is running); the samples
    gate.set()
    assert d.drain()
    samples = [x for x in seen if x != "sync"]
    assert [i for name, i in samples if name == "a"] == list(range(20)) and ("b", 0) in samples
    assert seen.index("sync") > seen.index(("a", 9)) and seen.index("sync") > seen.index(("b", 0))
    assert d.received == d.processed == 21 and d.dropped == 0 and d.depth == 0
    d.close()


def test_a_full_backlog_drops_the_newest_samples_and_counts_them():
    d = Dispatcher(capacity=5)
    seen: list = []
    feed = d.feeder(seen.append, lambda sample, _: sample)
    gate = _blocked(d)
    for i in range(20):
        feed(i)
    assert d.received == 20 and d.dropped == 15 and d.depth == 1 + 5  # a batch job, the backlog
    gate.set()
    assert d.drain()
    assert seen == [0, 1, 2, 3, 4] and d.processed == 5 and d.received == 20
    for i in range(20, 23):  # room again
        feed(i)
    assert d.drain()
    assert seen[5:] == [20, 21, 22] and d.dropped == 15
    d.close()


def test_a_failing_sample_is_counted_and_the_rest_of_its_batch_is_handled():
    d = Dispatcher()
    seen: list = []

    def handle(x: int) -> None:
        if x == 3:
            raise ValueError("bad sample")
        seen.append(x)

    feed = d.feeder(handle, lambda sample, _: sample)
    gate = _blocked(d)
    for i in range(6):
        feed(i)
    gate.set()
    assert d.drain()
    assert seen == [0, 1, 2, 4, 5] and d.handler_errors == 1 and d.processed == 5
    d.close()


def test_idle_hooks_still_run_inside_a_long_batch(monkeypatch):
    clock = [0]

    class FakeTime:  # every look at the clock moves it on by idle_s
        @staticmethod
        def monotonic_ns() -> int:
            clock[0] += 200_000_000
            return clock[0]

    monkeypatch.setattr(dispatch, "time", FakeTime)
    d = Dispatcher(idle_s=0.2)
    seen: list = []
    at: list[int] = []
    d.add_idle_hook(lambda: at.append(len(seen)))
    feed = d.feeder(seen.append, lambda sample, _: sample)
    gate = _blocked(d)
    total = 3 * dispatch._BATCH + 1
    for i in range(total):
        feed(i)
    gate.set()
    assert d.drain()
    assert seen == list(range(total))
    assert any(0 < n < total for n in at)  # between two slices of the one batch job
    d.close()

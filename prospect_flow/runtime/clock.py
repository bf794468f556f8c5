"""Clocks. Nodes take time only from the clock their host gives them (or from the message)."""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now_ns(self) -> int: ...


class WallClock:
    """Unix time in ns; for recorder log times and live pacing, never inside node logic."""

    def now_ns(self) -> int:
        return time.time_ns()


class ManualClock:
    """Time that moves only when told to: the sim clock and the replay clock."""

    def __init__(self, start_ns: int = 0) -> None:
        self._now = int(start_ns)

    def now_ns(self) -> int:
        return self._now

    def advance_to(self, stamp_ns: int) -> None:
        """Move forward to `stamp_ns`; time never goes backwards."""
        if stamp_ns > self._now:
            self._now = int(stamp_ns)

    def advance_by(self, delta_ns: int) -> int:
        if delta_ns < 0:
            raise ValueError(f"cannot advance a clock by a negative {delta_ns} ns")
        self._now += int(delta_ns)
        return self._now


class MessageClock(ManualClock):
    """A node's clock: the latest timestamp among the messages its host has delivered to it.

    Live, in tests and in replay the host advances it before each `on_message`, so a node that asks
    the time gets the same answer in all three."""


NS_PER_S = 1_000_000_000

"""Buses: the Bus protocol, the live ZenohBus and the deterministic InProcessBus."""

from prospect_flow.runtime.bus.base import Bus, BusStats, Envelope, Handler, LiveBus, Subscription
from prospect_flow.runtime.bus.inprocess import InProcessBus

__all__ = [
    "Bus", "BusStats", "Envelope", "Handler", "InProcessBus", "LiveBus", "Subscription", "ZenohBus", "ZenohConfig",
]


def __getattr__(name: str):
    if name in ("ZenohBus", "ZenohConfig"):
        from prospect_flow.runtime.bus import zenoh_bus

        return getattr(zenoh_bus, name)
    raise AttributeError(name)

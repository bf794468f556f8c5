"""Buses: the Bus protocol, the live ZenohBus and the deterministic InProcessBus."""

from prospect_flow.bus.base import Bus, Envelope, Handler, Subscription
from prospect_flow.bus.inprocess import InProcessBus

__all__ = ["Bus", "Envelope", "Handler", "InProcessBus", "Subscription", "ZenohBus", "ZenohConfig"]


def __getattr__(name: str):
    if name in ("ZenohBus", "ZenohConfig"):
        from prospect_flow.bus import zenoh_bus

        return getattr(zenoh_bus, name)
    raise AttributeError(name)

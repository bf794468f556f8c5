"""The rig and the scan document: device sections (each embedding its driver's config), the Stewart
geometry, the simulated world's settings."""

import importlib

_EXPORTS = {name: "prospect_flow.rig.config" for name in (
    "DEVICES",
    "ArmBackend",
    "ArmSection",
    "Backend",
    "RigConfig",
    "ServoBackend",
    "ServoSection",
    "SpectrometerBackend",
    "SpectrometerSection",
    "ToFLampBackend",
    "ToFLampSection",
    "load_rig",
    "open_backend",
    "section_keys",
)}  # loaded on first use (PEP 562): rig.stored needs none of the drivers

__all__ = [
    "DEVICES",
    "ArmBackend",
    "ArmSection",
    "Backend",
    "RigConfig",
    "ServoBackend",
    "ServoSection",
    "SpectrometerBackend",
    "SpectrometerSection",
    "ToFLampBackend",
    "ToFLampSection",
    "load_rig",
    "open_backend",
    "section_keys",
]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)

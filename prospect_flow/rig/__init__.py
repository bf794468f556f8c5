"""The rig and the scan document: device sections (each embedding its driver's config), the Stewart
geometry, the simulated world's settings."""

from prospect_flow.rig.config import (
    DEVICES,
    ArmBackend,
    ArmSection,
    Backend,
    RigConfig,
    ServoBackend,
    ServoSection,
    SpectrometerBackend,
    SpectrometerSection,
    ToFLampBackend,
    ToFLampSection,
    load_rig,
    open_backend,
    section_keys,
)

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

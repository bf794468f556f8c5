"""The rig and the scan document: device sections (each embedding its driver's config), the Stewart
geometry, the simulated world's settings."""

from prospect_flow._lazy import lazy_exports

_EXPORTS = {name: "prospect_flow.rig.config" for name in (
    "DEVICES",
    "ArmBackend",
    "ArmSection",
    "Backend",
    "EmulatorSection",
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

__all__ = sorted(_EXPORTS)
__getattr__ = lazy_exports(__name__, _EXPORTS)


"""prospect_flow: dataflow software for the PROSPECT robot spectroscopy end effector."""

from prospect_flow._determinism import pin_floating_point

pin_floating_point()  # before anything imports numpy: the same last bits on every x86-64 machine

from prospect_flow.errors import ProspectError  # noqa: E402

__all__ = ["ProspectError"]
__version__ = "0.1.0"

"""prospect_flow: dataflow software for the PROSPECT robot spectroscopy end effector."""

from prospect_flow.errors import ProspectError

__all__ = ["ProspectError"]
__version__ = "0.1.0"

"""Wire-protocol emulators of the rig's devices, served on pseudo-terminals, for tests without hardware."""

from prospect_flow.drivers.emulators.dynamixel import ServoChainEmulator
from prospect_flow.drivers.emulators.pty import PtyEmulator
from prospect_flow.drivers.emulators.qtpy import QtPyBoardEmulator

__all__ = ["PtyEmulator", "QtPyBoardEmulator", "ServoChainEmulator"]

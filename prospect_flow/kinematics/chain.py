"""The kinematic chain arm base -> tool frame (= Stewart base) -> platform -> fiber tip.

Conventions shared by the planner, the sequencer, the annotator and the simulated rig:
- the arm's tool frame IS the Stewart base frame: it is the planner's arm frame (z up, Algorithm 1)
  turned by pi about x, so its z runs from the arm toward the object (`tool_rotation`);
- the platform pose (T, R) is the platform origin in the Stewart base frame (kinematics.stewart);
- the fiber tip and the ToF sensors sit on the platform (kinematics.tof.ToFLayout) and look along
  the platform's +z: the probe axis in the arm base frame is the platform's z.
With the tip at the platform origin the tip is `tool point + R_tool T`, independent of the platform
rotation: the arm point of a viewpoint is the tip plus the home height along `up`.
"""

from __future__ import annotations

import numpy as np

from prospect_flow.kinematics.tof import ToFLayout

ARM_TO_TOOL = np.diag([1.0, -1.0, -1.0])  # pi about x


def tool_rotation(arm_rotation: np.ndarray) -> np.ndarray:
    """Tool (Stewart base) rotation for a planner arm frame rotation (z up)."""
    return np.asarray(arm_rotation) @ ARM_TO_TOOL


def platform_in_base(
    tool_translation: np.ndarray,
    tool_rotation_: np.ndarray,
    stewart_translation: np.ndarray,
    stewart_rotation: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Platform origin (3,) m and orientation (3, 3) in the arm base frame."""
    r = np.asarray(tool_rotation_)
    return np.asarray(tool_translation) + r @ np.asarray(stewart_translation), r @ np.asarray(stewart_rotation)


def probe_in_base(
    tool_translation: np.ndarray,
    tool_rotation_: np.ndarray,
    stewart_translation: np.ndarray,
    stewart_rotation: np.ndarray,
    *,
    layout: ToFLayout | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Fiber tip (3,) m and the platform orientation (3, 3) in the arm base frame; the probe axis is
    the orientation applied to the layout's axis (its z for the PROSPECT layout)."""
    lay = layout or ToFLayout.prospect()
    origin, rotation = platform_in_base(tool_translation, tool_rotation_, stewart_translation, stewart_rotation)
    return origin + rotation @ lay.fiber_tip, rotation

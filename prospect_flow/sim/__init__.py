"""The simulated PROSPECT rig: spectral scenes, depth camera, ToF, spectrometer optics, servos, arm, lamps.

Used by sim nodes, tests and benchmarks only; nothing in the library imports it.

Modules (imports run one way, left to right)
--------------------------------------------
config, spectra, scenes, optics, models → world → devices → rig. ``world.World`` holds the shared
state (scene, clock, servo/lamp/arm models, probe cover, poses, ray casts) behind a public API;
``devices`` holds one view per driver protocol, using only that API; ``rig.SimRig`` builds a World
from a SimRigConfig and the Stewart geometry (given by the caller: the scan document's) and puts the
five devices on it.

Frames (all right-handed, metres)
---------------------------------
- **world** = the arm base frame: z up, the table top is the plane z = 0; scenes are centred on
  ``SimRigConfig.scene_center_m`` (default (0.30, 0) m, within the UR3's reach).
- **tool** = the Stewart base frame (kinematics.stewart): origin at the servo-axis plane centre, z from
  the base toward the platform, i.e. toward the object. It is the frame `Arm.move_tool` moves and the
  tool frame of kinematics.arm.ArmModel.ur3() (tool0, z out of the flange). The planner's "arm frame"
  (planning.viewpoints, z ∥ up) is this frame turned by π about x: tool rotation = R_arm · diag(1, −1, −1)
  (`arm_frame_to_tool`); with R_stew = I the probe then looks straight down.
- **platform**: pose (T, R) in the tool frame = FK of the *true* servo angles; T ≈ (0, 0, 87.3 mm) at
  neutral. The fiber tip is at ToFLayout.fiber_tip (the platform origin) and looks along +z of the
  platform; the three VL53L4CD sit at ToFLayout.positions (z = 0) and look along +z too; the three
  lamps sit at radius 18 mm, 60° off the sensors, and aim at the probe axis 3 cm out.
- **camera**: x right, y down, z forward (OpenCV), posed in the world by ``SimRig.camera_pose``;
  ``SimRig.camera_to_base`` is the 4×4 the planner takes as camera_to_base.

World in the fiber's view: probe tip = tool ∘ platform ∘ fiber_tip; probe axis = R_tool R_plat e_z.

Time: one ManualClock (``SimRig.clock``) shared by every device; each call advances it by what it
takes on the hardware (integration time, arm move, ToF timing budget, bus transactions); servos move
and lamps warm up as the clock advances (``SimRig.wait``).

Randomness: scenes and every device draw from generators derived from ``SimRigConfig.seed`` (set from
the scan's ``[scan].seed``, never from the ``[sim]`` table), one per device, so the same seed and the
same calls give bit-identical samples.
"""

from prospect_flow._lazy import lazy_exports

# name -> module, loaded on first use (PEP 562): a scan document reads the [sim] config without
# building scenes or devices
_EXPORTS = {
    "ArmSimConfig": "prospect_flow.sim.config",
    "CameraSimConfig": "prospect_flow.sim.config",
    "LampSimConfig": "prospect_flow.sim.config",
    "ServoSimConfig": "prospect_flow.sim.config",
    "SimRigConfig": "prospect_flow.sim.config",
    "SpectrometerSimConfig": "prospect_flow.sim.config",
    "ToFSimConfig": "prospect_flow.sim.config",
    "Footprint": "prospect_flow.sim.devices",
    "SimArm": "prospect_flow.sim.devices",
    "SimDepthCamera": "prospect_flow.sim.devices",
    "SimServoBus": "prospect_flow.sim.devices",
    "SimSpectrometer": "prospect_flow.sim.devices",
    "SimToFLampBoard": "prospect_flow.sim.devices",
    "SimRig": "prospect_flow.sim.rig",
    "SCENE_BUILDERS": "prospect_flow.sim.scenes",
    "PartKind": "prospect_flow.sim.scenes",
    "Scene": "prospect_flow.sim.scenes",
    "build_scene": "prospect_flow.sim.scenes",
    "FLIP": "prospect_flow.sim.world",
    "ProbeCover": "prospect_flow.sim.world",
    "World": "prospect_flow.sim.world",
    "arm_frame_to_tool": "prospect_flow.sim.world",
}

__all__ = sorted(_EXPORTS)
__getattr__ = lazy_exports(__name__, _EXPORTS)


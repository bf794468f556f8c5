"""SimRig: one World (prospect_flow.sim.world) and the five device views on it.

See the package docstring (prospect_flow.sim) for the frames.
"""

from __future__ import annotations

import numpy as np

from prospect_flow.kinematics.rotations import Pose
from prospect_flow.kinematics.stewart import StewartGeometry
from prospect_flow.kinematics.tof import ToFLayout
from prospect_flow.runtime.clock import ManualClock
from prospect_flow.sim.config import SimRigConfig
from prospect_flow.sim.devices import SimArm, SimDepthCamera, SimServoBus, SimSpectrometer, SimToFLampBoard
from prospect_flow.sim.scenes import Scene
from prospect_flow.sim.world import ProbeCover, World

__all__ = ["SimRig"]


class SimRig:
    """The simulated PROSPECT rig: one world, one ManualClock, five device views.

    ``servos`` (ServoBus), ``tof_lamp`` (ToFLampBoard), ``spectrometer`` (Spectrometer), ``arm`` (Arm),
    ``camera`` (DepthCamera); ``world`` is the state they share. Every device call advances ``clock``
    by the time it takes on the hardware. The same config (seed included), geometry and calls give
    bit-identical samples.
    """

    def __init__(
        self, config: SimRigConfig, *, geometry: StewartGeometry, clock: ManualClock | None = None,
        camera_pose: Pose | None = None,
    ) -> None:
        self.world = world = World(config, geometry=geometry, clock=clock, camera_pose=camera_pose)
        self.servos = SimServoBus(world, config.servo)
        self.tof_lamp = SimToFLampBoard(world, config.tof, world.generator("tof"))
        self.spectrometer = SimSpectrometer(
            world, config.spectrometer, world.generator("spectrometer"), world.generator("spectrometer-params")
        )
        self.arm = SimArm(world, config.arm, world.generator("arm"))
        self.camera = SimDepthCamera(world, config.camera, world.generator("camera"))

    @property
    def config(self) -> SimRigConfig:
        return self.world.config

    @property
    def clock(self) -> ManualClock:
        """The one sim clock every device advances."""
        return self.world.clock

    @property
    def geometry(self) -> StewartGeometry:
        return self.world.geometry

    @property
    def layout(self) -> ToFLayout:
        return self.world.layout

    @property
    def scene(self) -> Scene:
        return self.world.scene

    # --- context ------------------------------------------------------------------------------

    def close(self) -> None:
        """Close every device (lamps off)."""
        for device in (self.tof_lamp, self.spectrometer, self.servos, self.arm, self.camera):
            device.close()

    def __enter__(self) -> SimRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the world, for tests and the sim node (see World for each) ---------------------------

    def wait(self, duration_ns: int) -> int:
        """Let sim time pass (servos move, lamps warm up); returns the new time in ns."""
        return self.world.wait(duration_ns)

    @property
    def servos_settled_ns(self) -> int:
        """When the servos finish their last commanded move, ns."""
        return self.world.servos_settled_ns

    def wait_until_settled(self) -> int:
        """Advance the clock to the end of the last servo move (no-op if already there); the new time in ns."""
        return self.world.wait_until_settled()

    @property
    def cover(self) -> ProbeCover:
        """What is in front of the fiber."""
        return self.world.cover

    @property
    def cover_distance_m(self) -> float:
        """Distance of the white tile from the fiber tip, m."""
        return self.world.cover_distance_m

    def place_reference(self, kind: ProbeCover | str | None, *, distance_m: float | None = None) -> None:
        """The white tile ("white", `distance_m` in front of the fiber) or the dark cap ("dark"); None: off."""
        self.world.place_reference(kind, distance_m=distance_m)

    def inject_servo_fault(self, servo_id: int, error_bits: int) -> None:
        """Raise a Hardware Error Status on one servo (id 1..6): its torque goes off and it holds still."""
        self.world.inject_servo_fault(servo_id, error_bits)

    def clear_servo_faults(self) -> None:
        """Reboot the servos: errors cleared, torque back on where they stand."""
        self.world.clear_servo_faults()

    def platform_pose(self, at_ns: int | None = None) -> Pose:
        """True platform pose in the Stewart base frame at `at_ns` (default now)."""
        return self.world.platform_pose(at_ns)

    def commanded_platform_pose(self) -> Pose:
        """Platform pose of the last goal ticks, Stewart base frame."""
        return self.world.commanded_platform_pose()

    def tool_pose(self) -> Pose:
        """True tool (Stewart base) pose in the world."""
        return self.world.tool_pose()

    def platform_world(self, at_ns: int | None = None) -> Pose:
        """True platform pose in the world (arm base) frame at `at_ns` (default now)."""
        return self.world.platform_world(at_ns)

    def probe(self, at_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """True fiber tip (3,) m and unit probe axis (3,) in the world."""
        return self.world.probe(at_ns)

    def tool_pose_for_probe(
        self, tip: np.ndarray, axis: np.ndarray, *, platform: Pose | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Tool pose (translation, rotation) that puts the fiber tip at `tip` looking along `axis` (world),
        the platform at `platform` (default neutral)."""
        return self.world.tool_pose_for_probe(tip, axis, platform=platform)

    @property
    def camera_pose(self) -> Pose:
        """Depth camera frame (x right, y down, z forward) in the world."""
        return self.world.camera_pose

    @property
    def camera_to_base(self) -> np.ndarray:
        """(4, 4) transform of camera-frame points into the arm base (world) frame."""
        return self.world.camera_to_base

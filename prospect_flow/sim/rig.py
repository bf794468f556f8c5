"""SimRig: the simulated world (scene, arm, Stewart platform, lamps, probe covers) and its devices.

See the package docstring (prospect_flow.sim) for the frames.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from prospect_flow.clock import ManualClock
from prospect_flow.errors import ConfigError, DriverError, KinematicsError
from prospect_flow.kinematics.rotations import Pose, rotation_between
from prospect_flow.kinematics.stewart import N_LEGS, StewartGeometry, forward_kinematics, neutral_pose
from prospect_flow.kinematics.tof import ToFLayout
from prospect_flow.sim.config import SimRigConfig
from prospect_flow.sim.devices import (
    LampModel,
    ProbeCover,
    ServoModel,
    SimArm,
    SimDepthCamera,
    SimServoBus,
    SimSpectrometer,
    SimToFLampBoard,
)
from prospect_flow.sim.optics import axis_frame
from prospect_flow.sim.scenes import Scene, build_scene
from prospect_flow.sim.spectra import wavelength_axis

__all__ = ["FLIP", "SimRig", "arm_frame_to_tool"]

FLIP = np.diag([1.0, -1.0, -1.0])  # π about x: the planner's arm frame (z up) ⇄ the Stewart base frame
_GRAVITY = np.array([0.0, 0.0, -9.81])  # world z is up
_TILE_ALBEDO_940 = 0.99
# one independent generator per purpose, derived from the rig seed (order fixed: never reorder)
_STREAMS = ("servo-params", "servos", "tof", "spectrometer-params", "spectrometer", "arm", "camera")


def arm_frame_to_tool(rotation: np.ndarray) -> np.ndarray:
    """Tool (Stewart base) rotation for a planner arm frame rotation (z ∥ up): R_arm · diag(1, −1, −1)."""
    return np.asarray(rotation, dtype=float) @ FLIP


@functools.cache
def _ur3():
    from prospect_flow.kinematics.arm import ArmModel

    return ArmModel.ur3()


class SimRig:
    """The simulated PROSPECT rig: one world, one ManualClock, five device views.

    ``servos`` (ServoBus), ``tof_lamp`` (ToFLampBoard), ``spectrometer`` (Spectrometer), ``arm`` (Arm),
    ``camera`` (DepthCamera). Every device call advances ``clock`` by the time it takes on the hardware.
    The same config (seed included) and the same calls give bit-identical samples.
    """

    def __init__(self, config: SimRigConfig | None = None, *, clock: ManualClock | None = None) -> None:
        cfg = config or SimRigConfig()
        if not isinstance(cfg, SimRigConfig):
            raise ConfigError(f"sim: expected a SimRigConfig, got {type(cfg).__name__}")
        self.config = cfg
        self.clock = clock if clock is not None else ManualClock()
        axis = wavelength_axis(cfg.spectrometer.bands, cfg.spectrometer.wavelength_coeffs)
        self.scene: Scene = build_scene(
            cfg.scene, n_points=cfg.n_points, seed=cfg.seed, center_m=cfg.scene_center_m, wavelengths_nm=axis
        )
        self.geometry = StewartGeometry.prospect()
        self.layout = ToFLayout.prospect()
        rng = {
            name: np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(0x51, k)))
            for k, name in enumerate(_STREAMS)
        }
        self._servo_model = ServoModel(cfg.servo, rng["servo-params"], rng["servos"])
        self._lamps = LampModel(cfg.lamps)
        self._arm_model = _ur3()
        self._arm_q = np.asarray(cfg.arm.home_joints_rad, dtype=float)
        t, r = self._arm_model.forward(self._arm_q)
        self._tool = Pose(t, r)
        self._cover = ProbeCover.NONE
        self._cover_distance = cfg.spectrometer.reference_distance_m
        home_t, home_r = neutral_pose(self.geometry)
        self._commanded = Pose(home_t, home_r)
        self._pose_cache: tuple[tuple, Pose] | None = None
        self._last_pose = self._commanded
        self._camera_pose = _look_at(cfg.camera.eye_m, cfg.camera.target_m or (*cfg.scene_center_m, 0.03))

        self.servos = SimServoBus(self, cfg.servo)
        self.tof_lamp = SimToFLampBoard(self, cfg.tof, rng["tof"])
        self.spectrometer = SimSpectrometer(self, cfg.spectrometer, rng["spectrometer"], rng["spectrometer-params"])
        self.arm = SimArm(self, cfg.arm, rng["arm"])
        self.camera = SimDepthCamera(self, cfg.camera, rng["camera"])

    # --- context ------------------------------------------------------------------------------

    def close(self) -> None:
        """Close every device (lamps off)."""
        for device in (self.tof_lamp, self.spectrometer, self.servos, self.arm, self.camera):
            device.close()

    def __enter__(self) -> SimRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- time ---------------------------------------------------------------------------------

    def wait(self, duration_ns: int) -> int:
        """Let sim time pass (servos move, lamps warm up); returns the new time in ns."""
        return self.clock.advance_by(int(duration_ns))

    @property
    def servos_settled_ns(self) -> int:
        """When the servos finish their last commanded move."""
        return self._servo_model.settled_ns

    def wait_until_settled(self) -> int:
        """Advance the clock to the end of the last servo move (no-op if already there)."""
        self.clock.advance_to(self._servo_model.settled_ns)
        return self.clock.now_ns()

    # --- references ---------------------------------------------------------------------------

    @property
    def cover(self) -> ProbeCover:
        """What is in front of the fiber."""
        return self._cover

    @property
    def cover_distance_m(self) -> float:
        return self._cover_distance

    def place_reference(self, kind: ProbeCover | str | None, *, distance_m: float | None = None) -> None:
        """Put the Spectralon tile ("white", held `distance_m` in front of the fiber, across the probe
        axis, default the nominal scan distance) or the cap ("dark") on the probe; None/"none" removes it."""
        try:
            cover = ProbeCover(kind.value if isinstance(kind, ProbeCover) else (kind or "none"))
        except ValueError as e:
            raise ConfigError(f"place_reference: expected 'white', 'dark' or 'none', got {kind!r}") from e
        d = self.config.spectrometer.reference_distance_m if distance_m is None else float(distance_m)
        if not (math.isfinite(d) and 0.0 < d < 0.5):
            raise ConfigError(f"place_reference: distance must be in (0, 0.5) m, got {distance_m}")
        self._cover, self._cover_distance = cover, d

    # --- servo faults -------------------------------------------------------------------------

    def inject_servo_fault(self, servo_id: int, error_bits: int) -> None:
        """Raise a Hardware Error Status on one servo (id 1..6): its torque goes off and it holds still."""
        if servo_id not in self.servos.ids or error_bits <= 0:
            raise ConfigError(f"inject_servo_fault: servo id 1..6 and non-zero bits, got {servo_id}, {error_bits}")
        self._servo_model.freeze(servo_id - 1, self.clock.now_ns())
        self._servo_model.faults[servo_id - 1] = int(error_bits)
        self._pose_cache = None

    def clear_servo_faults(self) -> None:
        """Reboot the servos: errors cleared, torque back on where they stand."""
        self._servo_model.faults[:] = 0

    # --- poses --------------------------------------------------------------------------------

    def platform_pose(self, at_ns: int | None = None) -> Pose:
        """True platform pose in the Stewart base frame: FK of the true servo angles at `at_ns` (default now)."""
        t = self.clock.now_ns() if at_ns is None else int(at_ns)
        model = self._servo_model
        key = (model.version, min(t, model.settled_ns))
        if self._pose_cache is not None and self._pose_cache[0] == key:
            return self._pose_cache[1]
        angles = model.angles(t)
        try:
            tr, rot = forward_kinematics(
                angles, self.geometry, guess=(self._last_pose.translation, self._last_pose.rotation)
            )
        except KinematicsError as e:
            raise DriverError(f"sim platform jammed at servo angles {np.round(angles, 4).tolist()} rad: {e}") from e
        pose = Pose(tr, rot)
        self._pose_cache = (key, pose)
        self._last_pose = pose
        return pose

    def commanded_platform_pose(self) -> Pose:
        """Platform pose of the last goal ticks (FK of the goal angles), Stewart base frame."""
        return self._commanded

    def tool_pose(self) -> Pose:
        """True tool (Stewart base) pose in the world."""
        return self._tool

    def platform_world(self, at_ns: int | None = None) -> Pose:
        """True platform pose in the world (arm base) frame."""
        plat, tool = self.platform_pose(at_ns), self._tool
        return Pose(tool.translation + tool.rotation @ plat.translation, tool.rotation @ plat.rotation)

    def probe(self, at_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """True fiber tip (3,) m and unit probe axis (3,) in the world."""
        plat = self.platform_world(at_ns)
        return plat.apply(self.layout.fiber_tip), plat.rotation @ self.layout.axis

    def tool_pose_for_probe(
        self, tip: np.ndarray, axis: np.ndarray, *, platform: Pose | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Tool pose (translation, rotation) that puts the fiber tip at `tip` looking along `axis` (world)
        with the platform at `platform` (Stewart base frame; default neutral). The probe's roll about its
        axis is the one a level tool (z down) gives."""
        plat = platform if platform is not None else Pose(*neutral_pose(self.geometry))
        a = np.asarray(axis, dtype=float)
        r_world = rotation_between(np.array([0.0, 0.0, -1.0]), a / np.linalg.norm(a)) @ FLIP
        r_tool = r_world @ plat.rotation.T
        t_tool = np.asarray(tip, dtype=float) - r_world @ self.layout.fiber_tip - r_tool @ plat.translation
        return t_tool, r_tool

    @property
    def camera_pose(self) -> Pose:
        """Depth camera frame (x right, y down, z forward) in the world."""
        return self._camera_pose

    @property
    def camera_to_base(self) -> np.ndarray:
        """(4, 4) transform of camera-frame points into the arm base (world) frame."""
        out = np.eye(4)
        out[:3, :3], out[:3, 3] = self._camera_pose.rotation, self._camera_pose.translation
        return out

    # --- internals used by the device views ---------------------------------------------------

    def _command_servos(self, ticks: np.ndarray) -> None:
        now = self.clock.now_ns()
        goal = self.geometry.servos.to_angles(ticks)
        current = self.platform_pose(now)
        try:
            tr, rot = forward_kinematics(goal, self.geometry, guess=(current.translation, current.rotation))
            commanded = Pose(tr, rot)
            load = _horn_load(self.geometry, goal, commanded, self._tool.rotation.T @ _GRAVITY, self.config.servo)
        except KinematicsError:
            commanded, load = None, np.zeros(N_LEGS)
        self._servo_model.command(goal, now, load)
        self._commanded = commanded if commanded is not None else self._commanded
        self._pose_cache = None

    def _set_tool(self, pose: Pose, q: np.ndarray) -> None:
        self._tool, self._arm_q = pose, np.asarray(q, dtype=float)

    def _lamp_geometry_platform(self) -> tuple[np.ndarray, np.ndarray]:
        """Lamp positions (3, 3) m and unit beam axes (3, 3) in the platform frame."""
        c = self.config.lamps
        a = np.radians(c.angles_deg)
        pos = np.column_stack([c.radius_m * np.cos(a), c.radius_m * np.sin(a), np.zeros(3)])
        aim = self.layout.fiber_tip + c.aim_distance_m * self.layout.axis
        axes = aim - pos
        return pos, axes / np.linalg.norm(axes, axis=1, keepdims=True)

    def _cone_depth(self, tip: np.ndarray, axis: np.ndarray, max_depth: float) -> float:
        """Cone length reaching the first surfaces the fiber sees (rays on the cone and inside it) + 5 mm."""
        half = math.asin(self.config.spectrometer.na)
        frame = axis_frame(axis)
        dirs, cos = [axis], [1.0]
        for frac, count in ((0.5, 8), (0.99, 16)):
            a = frac * half
            phi = 2.0 * math.pi * np.arange(count) / count
            local = np.column_stack([math.sin(a) * np.cos(phi), math.sin(a) * np.sin(phi), np.full(count, math.cos(a))])
            dirs.extend(local @ frame.T)
            cos.extend([math.cos(a)] * count)
        t, _, _ = self.scene.raycaster.cast(tip, np.asarray(dirs))
        if not np.all(np.isfinite(t)):
            return max_depth
        return float(min(max_depth, np.max(t * np.asarray(cos)) + 0.005))

    def _cast_probe_rays(
        self, origin: np.ndarray, dirs: np.ndarray, plat: Pose
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rays from a platform sensor: distance (n,), albedo at 940 nm (n,), cos incidence (n,); the white
        tile (when placed) is in front of everything."""
        t, face, normal = self.scene.raycaster.cast(origin, dirs)
        hit = face >= 0
        albedo = np.where(hit, self.scene.face_albedo_940[np.where(hit, face, 0)], 0.0)
        cos_inc = np.abs(np.einsum("ij,ij->i", normal, dirs))
        if self._cover is ProbeCover.WHITE:
            n = plat.rotation @ self.layout.axis
            q = plat.apply(self.layout.fiber_tip + self._cover_distance * self.layout.axis)
            dn = dirs @ n
            with np.errstate(divide="ignore", invalid="ignore"):
                t_tile = np.where(dn > 1e-9, ((q - origin) @ n) / dn, np.inf)
            front = (t_tile > 0) & (t_tile < t)
            t = np.where(front, t_tile, t)
            albedo = np.where(front, _TILE_ALBEDO_940, albedo)
            cos_inc = np.where(front, np.abs(dn), cos_inc)
        return t, albedo, cos_inc


def _horn_load(geometry: StewartGeometry, angles: np.ndarray, pose: Pose, gravity: np.ndarray, config) -> np.ndarray:
    """Load torque sign (6,) on each horn from the platform's weight (static equilibrium of the rods).

    Rod i pulls the platform with tension f_i along −u_i (u_i: horn tip → platform anchor); equilibrium
    Σ f_i u_i = m g, Σ f_i (R p_i) × u_i = (R c) × m g; the horn feels f_i u_i, torque f_i u_i · ∂h_i/∂α.
    """
    tips = geometry.horn_tips(angles)
    rp = geometry.platform_anchors @ pose.rotation.T
    u = pose.translation + rp - tips
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    jac = np.vstack([u.T, np.cross(rp, u).T])
    weight = config.platform_mass_kg * gravity
    com = pose.rotation @ np.array([0.0, 0.0, 0.01])  # 1 cm toward the probe: lamps and ToF board
    try:
        f = np.linalg.solve(jac, np.concatenate([weight, np.cross(com, weight)]))
    except np.linalg.LinAlgError:
        return np.zeros(N_LEGS)
    ca, sa = np.cos(angles), np.sin(angles)
    dh = geometry.horn_length * np.column_stack([-sa * np.cos(geometry.beta), -sa * np.sin(geometry.beta), ca])
    return np.sign(f * np.einsum("ij,ij->i", u, dh))


def _look_at(eye: tuple[float, float, float], target: tuple[float, float, float]) -> Pose:
    e, g = np.asarray(eye, dtype=float), np.asarray(target, dtype=float)
    z = g - e
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-9:  # looking straight down: image x along world −y
        x = np.array([0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    return Pose(e, np.column_stack([x, np.cross(z, x), z]))

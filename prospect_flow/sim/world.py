"""World: the simulated rig's shared state, which every device view reads and changes.

One scene, one ManualClock, the physical models (servos, lamps, arm), what is in front of the fiber,
the poses (tool, platform, probe, camera), the ray casts, and the contacts: every motion (an arm move,
SimArm; a servo goal, `command_servos`) is checked against the scene's true surface (sim.contact), and
one that would touch stops at its last clear pose, switches the lamps off and is recorded
(`drain_contacts`). See the package docstring (prospect_flow.sim) for the frames. Lengths in m, angles
in rad, times in integer ns.
"""

from __future__ import annotations

import enum
import functools
import math
from typing import TYPE_CHECKING

import numpy as np

from prospect_flow.errors import ConfigError, DriverError, KinematicsError
from prospect_flow.kinematics.collision import EndEffectorBodies
from prospect_flow.kinematics.rotations import Pose, rotation_between
from prospect_flow.kinematics.stewart import (
    N_LEGS,
    StewartGeometry,
    forward_kinematics,
    inverse_kinematics,
    neutral_pose,
)
from prospect_flow.kinematics.tof import ToFLayout
from prospect_flow.runtime.clock import NS_PER_S, ManualClock
from prospect_flow.sim.config import SimRigConfig
from prospect_flow.sim.contact import (
    ContactEvent,
    Motion,
    SceneContact,
    Segment,
    Sweep,
    first_contact,
)
from prospect_flow.sim.models import LampModel, ServoModel, horn_load_sign
from prospect_flow.sim.optics import axis_frame
from prospect_flow.sim.scenes import Scene, build_scene
from prospect_flow.sim.spectra import wavelength_axis

if TYPE_CHECKING:
    from prospect_flow.kinematics.arm import ArmModel

__all__ = ["FLIP", "STREAMS", "ProbeCover", "World", "arm_frame_to_tool"]

FLIP = np.diag([1.0, -1.0, -1.0])  # π about x: the planner's arm frame (z up) ⇄ the Stewart base frame
# one independent generator per purpose, derived from the seed (order fixed: never reorder)
STREAMS = ("servo-params", "servos", "tof", "spectrometer-params", "spectrometer", "arm", "camera")
_GRAVITY = np.array([0.0, 0.0, -9.81])  # world z is up
_TILE_ALBEDO_940 = 0.99


class ProbeCover(enum.Enum):
    """What is in front of the fiber: the scene, the Spectralon white tile, or the dark cap."""

    NONE = "none"
    WHITE = "white"
    DARK = "dark"


def arm_frame_to_tool(rotation: np.ndarray) -> np.ndarray:
    """Tool (Stewart base) rotation for a planner arm frame rotation (z ∥ up): R_arm · diag(1, −1, −1)."""
    return np.asarray(rotation, dtype=float) @ FLIP


@functools.cache
def _ur3() -> ArmModel:
    from prospect_flow.kinematics.arm import ArmModel

    return ArmModel.ur3(collision=True)  # the links' meshes too: every arm move is checked against the scene


class World:
    """The simulated world of one rig: scene, clock, servo/lamp/arm models, probe cover, poses, ray casts.

    Built from a SimRigConfig (its seed seeds the scene and every noise stream) and the Stewart
    geometry of the platform; time passes only through ``clock``.
    """

    def __init__(
        self, config: SimRigConfig, *, geometry: StewartGeometry, clock: ManualClock | None = None,
        camera_pose: Pose | None = None,
    ) -> None:
        """`camera_pose`: the depth camera in the world (the rig's camera → arm-base transform); None:
        looking from ``config.camera.eye_m`` at ``target_m``."""
        if not isinstance(config, SimRigConfig):
            raise ConfigError(f"sim: expected a SimRigConfig, got {type(config).__name__}")
        if not isinstance(geometry, StewartGeometry):
            raise ConfigError(f"sim: expected a StewartGeometry, got {type(geometry).__name__}")
        self.config = config
        self.geometry = geometry
        self.clock = clock if clock is not None else ManualClock()
        c = config
        axis = wavelength_axis(c.spectrometer.bands, c.spectrometer.wavelength_coeffs)
        self.scene: Scene = build_scene(
            c.scene, n_points=c.n_points, seed=c.seed, center_m=c.scene_center_m, wavelengths_nm=axis
        )
        self.layout = ToFLayout.prospect()
        self._rng = {
            name: np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(0x51, k)))
            for k, name in enumerate(STREAMS)
        }
        self._servo_model = ServoModel(config.servo, self._rng["servo-params"], self._rng["servos"])
        self._lamps = LampModel(config.lamps)
        self._arm_model = _ur3()
        self._arm_q = np.asarray(config.arm.home_joints_rad, dtype=float)
        t, r = self._arm_model.forward(self._arm_q)
        self._tool = Pose(t, r)
        self._cover = ProbeCover.NONE
        self._cover_distance = config.spectrometer.reference_distance_m
        home_t, home_r = neutral_pose(geometry=geometry)
        self._commanded = Pose(home_t, home_r)
        self._pose_cache: tuple[tuple, Pose] | None = None
        self._last_pose = self._commanded
        self._camera_pose = camera_pose if camera_pose is not None else _look_at(
            config.camera.eye_m, config.camera.target_m or (*config.scene_center_m, 0.03))
        self._contact: SceneContact | None = None
        self._contacts: list[ContactEvent] = []
        self._drained = 0

    def generator(self, stream: str) -> np.random.Generator:
        """The world's one generator for `stream` (a name in STREAMS), derived from the seed."""
        try:
            return self._rng[stream]
        except KeyError:
            raise ConfigError(f"sim: no random stream {stream!r} (known: {', '.join(STREAMS)})") from None

    # --- time ---------------------------------------------------------------------------------

    def wait(self, duration_ns: int) -> int:
        """Let sim time pass (servos move, lamps warm up); returns the new time in ns."""
        return self.clock.advance_by(int(duration_ns))

    @property
    def servos_settled_ns(self) -> int:
        """When the servos finish their last commanded move, ns."""
        return self._servo_model.settled_ns

    def wait_until_settled(self) -> int:
        """Advance the clock to the end of the last servo move (no-op if already there); the new time in ns."""
        self.clock.advance_to(self._servo_model.settled_ns)
        return self.clock.now_ns()

    # --- servos -------------------------------------------------------------------------------

    def servo_angles(self, at_ns: int | None = None) -> np.ndarray:
        """True output angles (6,) rad of the servos at `at_ns` (default now)."""
        return self._servo_model.angles(self.clock.now_ns() if at_ns is None else int(at_ns))

    def servo_faults(self) -> np.ndarray:
        """Hardware Error Status (6,) int64 of the servos (a copy; 0: no fault)."""
        return self._servo_model.faults.copy()

    def command_servos(self, ticks: np.ndarray) -> None:
        """Goal ticks (6,) int64 now: every healthy servo starts toward its goal (ticks not checked here).

        The motion is checked against the scene first (`_platform_motion`): if it would touch, the goal
        becomes the last clear pose's (the servos stop there, within their usual dead-band and gear
        play), the lamps go off and the contact is recorded. A goal with no platform pose (FK fails)
        cannot be checked: the servos go."""
        now = self.clock.now_ns()
        g = self.geometry
        goal = g.servos.to_angles(ticks)
        current = self.platform_pose(now)
        try:
            tr, rot = forward_kinematics(goal, geometry=g, guess=(current.translation, current.rotation))
            commanded = Pose(tr, rot)
        except KinematicsError:
            commanded = None
        contact = None
        if commanded is not None:
            stop = self._platform_motion(current, commanded, goal, now)
            if stop is not None:
                goal, commanded, contact = stop
        load = np.zeros(N_LEGS)
        if commanded is not None:
            try:
                load = horn_load_sign(g, goal, commanded, self._tool.rotation.T @ _GRAVITY, self.config.servo)
            except KinematicsError:
                commanded = None
        self._servo_model.command(goal, now, load)
        self._commanded = commanded if commanded is not None else self._commanded
        self._pose_cache = None
        if contact is not None:
            self.report_contact(contact)

    def _platform_motion(
        self, start: Pose, end: Pose, goal: np.ndarray, now_ns: int
    ) -> tuple[np.ndarray, Pose, ContactEvent] | None:
        """Check the platform's motion from `start` to `end` (Stewart base frame) with the tool where it
        stands: None if clear, else (the goal angles of the last clear pose, that pose, the contact).

        The servos' own path (each at its rate limit toward its goal) is approximated by the straight
        pose interpolation (translation linear, rotation slerped, steps of at most 5 mm and 0.05 rad),
        the horns and rods at each pose by its IK; the contact is stamped when the servos would reach
        it along that path (the move's duration at the rate limit, prorated)."""
        g, tool, sweep, segment = self.geometry, self._tool, self.sweep(), Segment(start, end)
        sweep.check(tool, start, self.servo_angles(now_ns))  # where it stands: the start of the sweep

        def at(f: float):
            pose = segment.at(f)
            return sweep.check(tool, pose, inverse_kinematics(pose.translation, pose.rotation, g).angles)

        found = first_contact(at, segment.steps)
        if found is None:
            return None
        clear, touch, hit = found
        stop = segment.at(clear)
        angles = goal if clear >= 1.0 else inverse_kinematics(stop.translation, stop.rotation, g).angles
        travel_s = float(np.max(np.abs(goal - self.servo_angles(now_ns)))) / self.config.servo.max_speed_rad_s
        event = ContactEvent(now_ns + round(touch * travel_s * NS_PER_S), hit.body, hit.obstacle, -hit.distance_m, tool,
                             segment.at(touch), Motion.PLATFORM)
        return angles, stop, event

    def follow_servos(self, angles: np.ndarray) -> None:
        """Real servos drive this world (a mixed rig): they now stand at `angles` (6,) rad, measured."""
        a = np.asarray(angles, dtype=float)
        if a.shape != (N_LEGS,) or not np.all(np.isfinite(a)):
            raise ConfigError(f"follow_servos: expected {N_LEGS} finite angles (rad), got {a.tolist()}")
        self._servo_model.hold(a, self.clock.now_ns())
        self._pose_cache = None

    def inject_servo_fault(self, servo_id: int, error_bits: int) -> None:
        """Raise a Hardware Error Status on one servo (id 1..6): its torque goes off and it holds still."""
        if servo_id not in range(1, N_LEGS + 1) or error_bits <= 0:
            raise ConfigError(f"inject_servo_fault: servo id 1..6 and non-zero bits, got {servo_id}, {error_bits}")
        self._servo_model.freeze(servo_id - 1, self.clock.now_ns())
        self._servo_model.faults[servo_id - 1] = int(error_bits)
        self._pose_cache = None

    def clear_servo_faults(self) -> None:
        """Reboot the servos: errors cleared, torque back on where they stand."""
        self._servo_model.faults[:] = 0

    # --- lamps --------------------------------------------------------------------------------

    @property
    def lamps_on(self) -> bool:
        """Whether the lamp MOSFET is on."""
        return self._lamps.on

    def switch_lamps(self, on: bool) -> None:
        """Lamps on or off now (the filament then warms up or cools down with the clock)."""
        self._lamps.switch(bool(on), self.clock.now_ns())

    def lamp_temperature(self, at_ns: int) -> float:
        """Filament temperature (K) at `at_ns`."""
        return self._lamps.temperature(at_ns)

    def lamp_emission_940(self, at_ns: int) -> float:
        """940 nm lamp emission at `at_ns`, relative to the hot filament."""
        return self._lamps.emission_940(at_ns)

    def lamp_geometry(self) -> tuple[np.ndarray, np.ndarray]:
        """Lamp positions (3, 3) m and unit beam axes (3, 3) in the platform frame."""
        c = self.config.lamps
        a = np.radians(c.angles_deg)
        pos = np.column_stack([c.radius_m * np.cos(a), c.radius_m * np.sin(a), np.zeros(3)])
        aim = self.layout.fiber_tip + c.aim_distance_m * self.layout.axis
        axes = aim - pos
        return pos, axes / np.linalg.norm(axes, axis=1, keepdims=True)

    # --- arm ----------------------------------------------------------------------------------

    @property
    def arm_model(self) -> ArmModel:
        """Kinematic model of the arm (UR3) that moves the tool."""
        return self._arm_model

    @property
    def arm_joints_rad(self) -> np.ndarray:
        """Present arm joint angles (6,) rad (a copy)."""
        return self._arm_q.copy()

    def place_tool(self, pose: Pose, joints_rad: np.ndarray) -> None:
        """The arm now stands at `joints_rad` (6,) rad with the tool (Stewart base) at `pose` in the world."""
        self._tool, self._arm_q = pose, np.asarray(joints_rad, dtype=float)

    # --- contact ------------------------------------------------------------------------------

    @property
    def contact(self) -> SceneContact:
        """Clearance of the end effector (this world's geometry) and the arm to the scene's true surface."""
        if self._contact is None:
            self._contact = SceneContact(self.scene, EndEffectorBodies.from_geometry(self.geometry, self.layout))
        return self._contact

    def sweep(self) -> Sweep:
        """A fresh check of one motion against the true surface, pose by pose (sim.contact.Sweep)."""
        return self.contact.sweep()

    def report_contact(self, event: ContactEvent) -> None:
        """A motion touched the scene (and stopped at its last clear pose): the lamps go off now and the
        event is kept for `drain_contacts`."""
        self.switch_lamps(False)
        self._contacts.append(event)

    @property
    def contacts(self) -> tuple[ContactEvent, ...]:
        """Every contact so far, oldest first."""
        return tuple(self._contacts)

    def drain_contacts(self) -> list[ContactEvent]:
        """The contacts since the last drain, oldest first (the sim node publishes them)."""
        new = self._contacts[self._drained:]
        self._drained = len(self._contacts)
        return new

    # --- references ---------------------------------------------------------------------------

    @property
    def cover(self) -> ProbeCover:
        """What is in front of the fiber."""
        return self._cover

    @property
    def cover_distance_m(self) -> float:
        """Distance of the white tile from the fiber tip along the probe axis, m."""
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
            last = self._last_pose
            tr, rot = forward_kinematics(angles, geometry=self.geometry, guess=(last.translation, last.rotation))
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
        """True platform pose in the world (arm base) frame at `at_ns` (default now)."""
        plat, tool = self.platform_pose(at_ns), self._tool
        return Pose(tool.translation + tool.rotation @ plat.translation, tool.rotation @ plat.rotation)

    def probe(self, at_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """True fiber tip (3,) m and unit probe axis (3,) in the world at `at_ns` (default now)."""
        plat = self.platform_world(at_ns)
        return plat.apply(self.layout.fiber_tip), plat.rotation @ self.layout.axis

    def tool_pose_for_probe(
        self, tip: np.ndarray, axis: np.ndarray, *, platform: Pose | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Tool pose (translation (3,) m, rotation (3, 3)) that puts the fiber tip at `tip` looking along
        `axis` (world) with the platform at `platform` (Stewart base frame; default neutral). The probe's
        roll about its axis is the one a level tool (z down) gives."""
        plat = platform if platform is not None else Pose(*neutral_pose(geometry=self.geometry))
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

    # --- ray casts ----------------------------------------------------------------------------

    def cast_rays(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rays into the scene from origins (3,) or (n, 3) along unit dirs (n, 3): distance (n,) m
        (inf: no hit), face index (n,) (−1: no hit), unit face normal (n, 3)."""
        return self.scene.raycaster.cast(origins, dirs)

    def cast_probe_rays(
        self, origin: np.ndarray, dirs: np.ndarray, platform: Pose
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rays from a platform sensor at `origin` (world) with the platform at `platform` (world):
        distance (n,) m, albedo at 940 nm (n,), cos incidence (n,); the white tile, when placed, is in
        front of everything."""
        t, face, normal = self.cast_rays(origin, dirs)
        hit = face >= 0
        albedo = np.where(hit, self.scene.face_albedo_940[np.where(hit, face, 0)], 0.0)
        cos_inc = np.abs(np.einsum("ij,ij->i", normal, dirs))
        if self._cover is ProbeCover.WHITE:
            n = platform.rotation @ self.layout.axis
            q = platform.apply(self.layout.fiber_tip + self._cover_distance * self.layout.axis)
            dn = dirs @ n
            with np.errstate(divide="ignore", invalid="ignore"):
                t_tile = np.where(dn > 1e-9, ((q - origin) @ n) / dn, np.inf)
            front = (t_tile > 0) & (t_tile < t)
            t = np.where(front, t_tile, t)
            albedo = np.where(front, _TILE_ALBEDO_940, albedo)
            cos_inc = np.where(front, np.abs(dn), cos_inc)
        return t, albedo, cos_inc

    def cone_depth(self, tip: np.ndarray, axis: np.ndarray, max_depth_m: float) -> float:
        """Length (m) of the fiber's acceptance cone from `tip` along unit `axis` (world) that reaches the
        first surfaces it sees (rays on the cone and inside it) + 5 mm, at most `max_depth_m`."""
        half = math.asin(self.config.spectrometer.na)
        frame = axis_frame(axis)
        dirs, cos = [axis], [1.0]
        for frac, count in ((0.5, 8), (0.99, 16)):
            a = frac * half
            phi = 2.0 * math.pi * np.arange(count) / count
            local = np.column_stack([math.sin(a) * np.cos(phi), math.sin(a) * np.sin(phi), np.full(count, math.cos(a))])
            dirs.extend(local @ frame.T)
            cos.extend([math.cos(a)] * count)
        t, _, _ = self.cast_rays(tip, np.asarray(dirs))
        if not np.all(np.isfinite(t)):
            return max_depth_m
        return float(min(max_depth_m, np.max(t * np.asarray(cos)) + 0.005))


def _look_at(eye: tuple[float, float, float], target: tuple[float, float, float]) -> Pose:
    e, g = np.asarray(eye, dtype=float), np.asarray(target, dtype=float)
    z = g - e
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-9:  # looking straight down: image x along world −y
        x = np.array([0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    return Pose(e, np.column_stack([x, np.cross(z, x), z]))

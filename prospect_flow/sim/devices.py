"""Device views of the simulated rig, one per protocol of prospect_flow.drivers.protocols.

Each view reads and changes the shared world of its SimRig and advances the rig's one clock by the
time the call takes on the hardware. Each draws noise from its own generator, so calls to one
device never change another's samples.
"""

from __future__ import annotations

import enum
import math
from typing import TYPE_CHECKING

import numpy as np

from prospect_flow.drivers.protocols import ToFReading
from prospect_flow.errors import DriverError, KinematicsError, UnreachablePoseError
from prospect_flow.kinematics.rotations import Pose, as_rotation_matrix, matrix_to_rotvec, rotvec_to_matrix
from prospect_flow.kinematics.stewart import N_LEGS, TICKS_PER_REV
from prospect_flow.kinematics.tof import VL53L4CDStatus
from prospect_flow.sim.config import (
    ArmSimConfig,
    CameraSimConfig,
    LampSimConfig,
    ServoSimConfig,
    SpectrometerSimConfig,
    ToFSimConfig,
)
from prospect_flow.sim.optics import axis_frame, collection_weights, reference_tile
from prospect_flow.sim.spectra import detector_efficiency, planck_relative, relative_940, wavelength_axis

if TYPE_CHECKING:
    from prospect_flow.sim.rig import SimRig

__all__ = [
    "Footprint",
    "ProbeCover",
    "LampModel",
    "ServoModel",
    "SimArm",
    "SimDepthCamera",
    "SimServoBus",
    "SimSpectrometer",
    "SimToFLampBoard",
]

_NS = 1_000_000_000
_RAD_PER_TICK = 2.0 * math.pi / TICKS_PER_REV


class ProbeCover(enum.Enum):
    """What is in front of the fiber: the scene, the Spectralon white tile, or the dark cap."""

    NONE = "none"
    WHITE = "white"
    DARK = "dark"


class _Device:
    """Open/closed state and context management shared by the device views."""

    _name = "device"

    def __init__(self, rig: SimRig) -> None:
        self._rig = rig
        self._closed = False

    def _check_open(self) -> None:
        if self._closed:
            raise DriverError(f"sim {self._name} is closed: open a new SimRig")

    def close(self) -> None:
        self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- servos -----------------------------------------------------------------------------------


class ServoModel:
    """True output angles of the six servos: rate-limited moves, dead-band and gear play.

    On a new goal each servo moves at the rate limit from where it is toward the goal and stops
    short of it, on the side it came from, somewhere inside its dead-band (uniform, drawn per move:
    static friction decides where); the load then takes up the gear play: the output ends
    `±backlash/2` from there, in the direction of the load torque on its horn.
    A goal within the dead-band of the present angle does not move the servo. The encoder (present
    position) reads the output shaft, so the error shows in the present ticks.
    """

    __slots__ = ("deadband", "backlash", "speed", "start", "final", "t0_ns", "faults", "version", "_rng")

    def __init__(self, config: ServoSimConfig, params: np.random.Generator, rng: np.random.Generator) -> None:
        self._rng = rng
        spread = params.uniform(1.0 - config.spread, 1.0 + config.spread, size=(2, N_LEGS))
        self.deadband = config.deadband_rad * spread[0]
        self.backlash = config.backlash_rad * spread[1]
        self.speed = float(config.max_speed_rad_s)
        self.start = np.zeros(N_LEGS)
        self.final = np.zeros(N_LEGS)
        self.t0_ns = 0
        self.faults = np.zeros(N_LEGS, dtype=np.int64)
        self.version = 0

    def angles(self, t_ns: int) -> np.ndarray:
        """True output angles (6,) rad at time t_ns."""
        delta = self.final - self.start
        travelled = np.minimum(np.abs(delta), self.speed * max(t_ns - self.t0_ns, 0) / _NS)
        return self.start + np.sign(delta) * travelled

    @property
    def settled_ns(self) -> int:
        """When the last commanded move ends."""
        longest = float(np.max(np.abs(self.final - self.start)))
        return self.t0_ns + math.ceil(longest / self.speed * _NS)

    def command(self, goal: np.ndarray, t_ns: int, load_sign: np.ndarray) -> None:
        now = self.angles(t_ns)
        delta = goal - now
        move = (np.abs(delta) > self.deadband) & (self.faults == 0)
        short = self.deadband * self._rng.uniform(size=N_LEGS)
        target = goal - np.sign(delta) * short + np.sign(load_sign) * self.backlash / 2.0
        self.start, self.final, self.t0_ns = now, np.where(move, target, now), int(t_ns)
        self.version += 1

    def freeze(self, servo: int, t_ns: int) -> None:
        """Servo index `servo` (0-based) stops where it is; the others carry on (same path, same rate)."""
        now = self.angles(t_ns)
        self.start, self.final, self.t0_ns = now, np.where(np.arange(N_LEGS) == servo, now, self.final), int(t_ns)
        self.version += 1


class SimServoBus(_Device):
    """ServoBus over the rig's six servos (ids 1..6), goals refused outside the calibration's window."""

    _name = "servo bus"

    def __init__(self, rig: SimRig, config: ServoSimConfig) -> None:
        super().__init__(rig)
        self.ids: tuple[int, ...] = tuple(range(1, N_LEGS + 1))
        self._config = config

    def write_goal_ticks(self, ticks: np.ndarray) -> None:
        self._check_open()
        t = np.asarray(ticks)
        if t.shape != (N_LEGS,) or not np.all(np.isfinite(t.astype(float))) or np.any(t != np.round(t)):
            raise DriverError(f"goal ticks must be 6 integers, got {np.asarray(ticks).tolist()}")
        cal = self._rig.geometry.servos
        bad = (t < cal.tick_min) | (t > cal.tick_max)
        if np.any(bad):
            parts = [
                f"servo {i + 1}: {int(t[i])} outside {int(cal.tick_min[i])}..{int(cal.tick_max[i])}"
                for i in np.flatnonzero(bad)
            ]
            raise DriverError("goal ticks refused, nothing written: " + "; ".join(parts))
        self._rig._command_servos(t.astype(np.int64))
        self._rig.clock.advance_by(self._config.transaction_ns)

    def read_present_ticks(self) -> np.ndarray:
        self._check_open()
        self._rig.clock.advance_by(self._config.transaction_ns)
        cal = self._rig.geometry.servos
        angles = self._rig._servo_model.angles(self._rig.clock.now_ns())
        ticks = np.rint(cal.zero_ticks + cal.direction * angles / _RAD_PER_TICK)
        return np.clip(ticks, 0, TICKS_PER_REV - 1).astype(np.int64)

    def read_hardware_errors(self) -> np.ndarray:
        self._check_open()
        self._rig.clock.advance_by(self._config.transaction_ns)
        return self._rig._servo_model.faults.copy()


# --- lamps and ToF ----------------------------------------------------------------------------


class LampModel:
    """Filament temperature of the lamps: relaxes toward hot (on) or ambient (off) exponentially."""

    __slots__ = ("config", "on", "switch_ns", "temperature_at_switch")

    def __init__(self, config: LampSimConfig) -> None:
        self.config = config
        self.on = False
        self.switch_ns = 0
        self.temperature_at_switch = config.ambient_k

    def temperature(self, t_ns: int) -> float:
        c = self.config
        target, tau = (c.filament_k, c.warmup_s) if self.on else (c.ambient_k, c.cooldown_s)
        dt = max(t_ns - self.switch_ns, 0) / _NS
        return target + (self.temperature_at_switch - target) * math.exp(-dt / tau)

    def switch(self, on: bool, t_ns: int) -> None:
        if bool(on) == self.on:
            return
        self.temperature_at_switch = self.temperature(t_ns)
        self.on = bool(on)
        self.switch_ns = int(t_ns)

    def emission_940(self, t_ns: int) -> float:
        """940 nm emission relative to the hot filament (what blinds the ToF sensors)."""
        return relative_940(self.temperature(t_ns), self.config.filament_k)


class SimToFLampBoard(_Device):
    """ToFLampBoard: three VL53L4CD ray cast from their platform positions, and the lamp MOSFET."""

    _name = "ToF/lamp board"

    def __init__(self, rig: SimRig, config: ToFSimConfig, rng: np.random.Generator) -> None:
        super().__init__(rig)
        self._config = config
        self._rng = rng
        self._sequence = 0
        # a bundle of rays per sensor: the axis, then rings at half and all of the half-angle
        half = math.radians(config.half_angle_deg)
        dirs, weights = [[0.0, 0.0, 1.0]], [1.0]
        for frac, count in ((0.5, 6), (1.0, 12)):
            a = frac * half
            for k in range(count):
                phi = 2.0 * math.pi * (k + 0.5 * frac) / count
                dirs.append([math.sin(a) * math.cos(phi), math.sin(a) * math.sin(phi), math.cos(a)])
                weights.append(math.exp(-0.5 * (frac * 2.0) ** 2))  # emitter profile, σ = half-angle / 2
        self._bundle = np.array(dirs)  # around +z, rotated onto the sensor axis
        self._bundle_weights = np.array(weights)

    @property
    def lamps_on(self) -> bool:
        return self._rig._lamps.on

    def set_lamps(self, on: bool) -> None:
        self._check_open()
        self._rig._lamps.switch(bool(on), self._rig.clock.now_ns())
        self._rig.clock.advance_by(self._rig.config.lamps.switch_ns)

    def read_ranges(self) -> ToFReading:
        self._check_open()
        cfg = self._config
        layout = self._rig.layout
        distance = np.empty(3)
        status = np.empty(3, dtype=np.int64)
        # rotation taking +z onto the common sensor axis (platform frame)
        bundle = self._bundle @ axis_frame(layout.axis).T
        for k in range(3):
            self._rig.clock.advance_by(cfg.timing_budget_ns)
            now = self._rig.clock.now_ns()
            plat = self._rig.platform_world(now)
            origin = plat.apply(layout.positions[k])
            dirs = bundle @ plat.rotation.T
            t, albedo, cos_inc = self._rig._cast_probe_rays(origin, dirs, plat)
            distance[k], status[k] = self._range(t, albedo, cos_inc)
            if self._rig._lamps.emission_940(now) > cfg.interference_threshold:
                distance[k], status[k] = self._corrupt(distance[k])
        self._sequence += 1
        return ToFReading(
            distance_m=distance,
            status=status,
            sequence=self._sequence,
            lamps_on=self._rig._lamps.on,
            stamp_ns=self._rig.clock.now_ns(),
        )

    def _range(self, t: np.ndarray, albedo: np.ndarray, cos_inc: np.ndarray) -> tuple[float, int]:
        cfg = self._config
        lay = self._rig.layout
        hit = np.isfinite(t)
        noise = self._rng.normal(0.0, cfg.range_noise_m)
        if not np.any(hit):
            return _quantise(lay.max_range * self._rng.uniform(0.2, 1.0), cfg), VL53L4CDStatus.SIGNAL_BELOW_THRESHOLD
        th = t[hit]
        w = self._bundle_weights[hit] * albedo[hit] * np.maximum(cos_inc[hit], 0.0) / np.maximum(th, 1e-3) ** 2
        signal = float(w.sum() / self._bundle_weights.sum())
        if signal <= 0.0:
            return _quantise(float(th.min()) + noise, cfg), VL53L4CDStatus.SIGNAL_BELOW_THRESHOLD
        order = np.argsort(th, kind="stable")
        cum = np.cumsum(w[order])
        d = float(th[order][np.searchsorted(cum, 0.5 * cum[-1])])  # weighted median of the returns
        spread = math.sqrt(float(np.sum(w * (th - d) ** 2) / w.sum()))
        measured = _quantise(d + noise, cfg)
        if d > lay.max_range:
            return measured, VL53L4CDStatus.PHASE_OUT_OF_LIMIT
        if signal < cfg.signal_threshold:
            return measured, VL53L4CDStatus.SIGNAL_BELOW_THRESHOLD
        if d < lay.min_range:
            return measured, VL53L4CDStatus.BELOW_MIN_DISTANCE
        if spread > cfg.sigma_threshold_m:
            return measured, VL53L4CDStatus.SIGMA_ABOVE_THRESHOLD
        return measured, VL53L4CDStatus.VALID

    def _corrupt(self, distance: float) -> tuple[float, int]:
        # 940 nm from the lamps floods the SPAD array: early triggers and a broken histogram
        status = self._rng.choice(
            [VL53L4CDStatus.SIGMA_ABOVE_THRESHOLD, VL53L4CDStatus.SIGNAL_BELOW_THRESHOLD, VL53L4CDStatus.WRAPPED_TARGET]
        )
        wrong = distance * self._rng.uniform(0.2, 0.8)  # ambient photons trigger early: always short
        return _quantise(wrong, self._config), int(status)

    def close(self) -> None:
        if not self._closed:
            self._rig._lamps.switch(False, self._rig.clock.now_ns())
        super().close()


def _quantise(d: float, config: ToFSimConfig) -> float:
    return round(d / config.resolution_m) * config.resolution_m


# --- spectrometer -----------------------------------------------------------------------------


class Footprint:
    """What the last integration saw: surface-sample indices, their collected-power weights (relative)
    and the probe pose; `reference` names the tile or cap in front of the fiber instead."""

    __slots__ = ("indices", "weights", "tip", "axis", "reference")

    def __init__(self, indices, weights, tip, axis, reference: str) -> None:
        self.indices, self.weights, self.tip, self.axis, self.reference = indices, weights, tip, axis, reference

    def material_fractions(self, scene) -> np.ndarray:
        """(K,) share of the collected power from each endmember of the scene."""
        c = scene.endmember_weights(self.indices, self.weights)
        total = c.sum()
        return c / total if total > 0 else c


class SimSpectrometer(_Device):
    """Spectrometer: acceptance-cone integration over the scene with lamp irradiance and detector noise."""

    _name = "spectrometer"

    def __init__(
        self, rig: SimRig, config: SpectrometerSimConfig, rng: np.random.Generator, fixed: np.random.Generator
    ) -> None:
        super().__init__(rig)
        self._config = config
        self._rng = rng
        self._wavelengths = wavelength_axis(config.bands, config.wavelength_coeffs)
        self._wavelengths.setflags(write=False)
        self._response = detector_efficiency(self._wavelengths)
        # per-pixel dark current: a fixed pattern drawn once from the rig seed
        self._dark_rate = config.dark_rate_counts_s * np.clip(
            1.0 + config.dark_pattern * fixed.standard_normal(config.bands), 0.05, None
        )
        self._integration_us = int(config.integration_time_us)
        self._cache_key: tuple | None = None
        self._cache: tuple[np.ndarray, Footprint] | None = None
        self._tile_cache: dict[float, float] = {}
        self.last_footprint: Footprint | None = None
        self._gain = 1.0
        white = self._tile_geometry(config.reference_distance_m)
        hot = planck_relative(self._wavelengths, rig.config.lamps.filament_k, rig.config.lamps.filament_k)
        # counts per unit collected power at the default integration time (calibration of the sim)
        self._gain = config.white_peak_fraction * config.max_count / float(np.max(white * hot * self._response))

    @property
    def wavelengths_nm(self) -> np.ndarray:
        return self._wavelengths

    @property
    def max_count(self) -> float:
        return float(self._config.max_count)

    @property
    def integration_time_us(self) -> int:
        return self._integration_us

    def set_integration_time_us(self, integration_time_us: int) -> None:
        self._check_open()
        c = self._config
        value = int(integration_time_us)
        if value != integration_time_us or not c.min_integration_time_us <= value <= c.max_integration_time_us:
            raise DriverError(
                f"integration time {integration_time_us} µs outside "
                f"{c.min_integration_time_us}..{c.max_integration_time_us} µs"
            )
        self._integration_us = value

    def expected_dark(self, integration_time_us: int | None = None) -> np.ndarray:
        """Mean dark frame (B,) counts: bias + dark current × integration time (ground truth for tests)."""
        t = (self._integration_us if integration_time_us is None else integration_time_us) * 1e-6
        return self._config.bias_counts + self._dark_rate * t

    def capture(self, n: int = 1) -> np.ndarray:
        self._check_open()
        if int(n) != n or n < 1:
            raise DriverError(f"capture needs n >= 1 integrations, got {n}")
        c = self._config
        t_int_ns = self._integration_us * 1000
        out = np.empty((int(n), self._wavelengths.size))
        for k in range(int(n)):
            mid = self._rig.clock.now_ns() + t_int_ns // 2
            signal = self._signal_counts(mid)
            dark = self._dark_rate * (self._integration_us * 1e-6)
            electrons = self._rng.poisson((signal + dark) * c.electrons_per_count)
            counts = electrons / c.electrons_per_count + c.bias_counts
            counts += self._rng.normal(0.0, c.read_noise_counts, size=counts.shape)
            out[k] = np.clip(np.rint(counts), 0.0, c.max_count)
            self._rig.clock.advance_by(t_int_ns + c.readout_us * 1000)
        return out

    def _signal_counts(self, t_ns: int) -> np.ndarray:
        """Mean photo-signal (B,) counts, dark excluded, for an integration centred on t_ns."""
        rig = self._rig
        lamps = rig.config.lamps
        temperature = rig._lamps.temperature(t_ns)
        if rig.cover is ProbeCover.DARK or temperature <= lamps.ambient_k + 1.0:
            self.last_footprint = Footprint(np.empty(0, np.int64), np.empty(0), None, None, rig.cover.value)
            return np.zeros(self._wavelengths.size)
        emission = planck_relative(self._wavelengths, temperature, lamps.filament_k)
        if rig.cover is ProbeCover.WHITE:
            geometry = self._tile_geometry(rig.cover_distance_m) * self._config.tile_reflectance
            self.last_footprint = Footprint(np.empty(0, np.int64), np.empty(0), None, None, rig.cover.value)
        else:
            coefficients, footprint = self._scene_footprint(t_ns)
            geometry = coefficients @ rig.scene.endmembers
            self.last_footprint = footprint
        scale = self._gain * self._integration_us / self._config.integration_time_us
        return scale * emission * self._response * geometry

    def _tile_geometry(self, distance_m: float) -> float:
        """Collected power from a Lambertian white (ρ = 1) tile across the probe axis at distance_m."""
        if distance_m not in self._tile_cache:
            pts, area = reference_tile(distance_m, self._config.na)
            normals = np.broadcast_to([0.0, 0.0, -1.0], pts.shape)
            lamps, axes = self._rig._lamp_geometry_platform()
            tip, axis = self._rig.layout.fiber_tip, self._rig.layout.axis
            w = collection_weights(
                pts + tip, normals, area, tip, axis, lamps, axes, self._rig.config.lamps.beam_exponent
            )
            self._tile_cache[distance_m] = float(w.sum())
        return self._tile_cache[distance_m]

    def _scene_footprint(self, t_ns: int) -> tuple[np.ndarray, Footprint]:
        rig = self._rig
        plat = rig.platform_world(t_ns)
        key = (plat.translation.tobytes(), plat.rotation.tobytes())
        if key != self._cache_key:
            self._cache = self._compute_footprint(plat)
            self._cache_key = key
        return self._cache

    def _compute_footprint(self, plat: Pose) -> tuple[np.ndarray, Footprint]:
        rig, c = self._rig, self._config
        scene = rig.scene
        tip = plat.apply(rig.layout.fiber_tip)
        axis = plat.rotation @ rig.layout.axis
        depth = rig._cone_depth(tip, axis, c.max_cone_depth_m)
        idx = scene.associator.query(tip, axis, depth)
        pts = scene.points[idx]
        nrm = scene.normals[idx].astype(np.float64)
        v = pts - tip
        s = np.sqrt(np.einsum("ij,ij->i", v, v))
        front = (np.einsum("ij,ij->i", nrm, v) < 0.0) & (s > 0.0)
        idx, pts, nrm, v, s = idx[front], pts[front], nrm[front], v[front], s[front]
        if idx.size:
            t_hit, _, _ = scene.raycaster.cast(np.broadcast_to(tip, pts.shape), v / s[:, None])
            seen = t_hit >= s - c.visibility_tolerance_m
            idx, pts, nrm = idx[seen], pts[seen], nrm[seen]
        lamps, axes = rig._lamp_geometry_platform()
        w = collection_weights(
            pts,
            nrm,
            scene.area_m2[idx].astype(np.float64),
            tip,
            axis,
            plat.apply(lamps),
            axes @ plat.rotation.T,
            rig.config.lamps.beam_exponent,
        )
        return scene.endmember_weights(idx, w), Footprint(idx, w, tip, axis, ProbeCover.NONE.value)


# --- arm --------------------------------------------------------------------------------------


class SimArm(_Device):
    """Arm: moves the tool frame (the Stewart base) with UR3 reachability, move time and repeatability."""

    _name = "arm"

    def __init__(self, rig: SimRig, config: ArmSimConfig, rng: np.random.Generator) -> None:
        super().__init__(rig)
        self._config = config
        self._rng = rng
        self.stops = 0

    def move_tool(self, translation: np.ndarray, rotation: np.ndarray) -> None:
        self._check_open()
        t = np.asarray(translation, dtype=float)
        try:
            r = as_rotation_matrix(rotation, name="tool rotation")
        except KinematicsError as e:
            raise DriverError(f"move_tool: {e}") from e
        if t.shape != (3,) or r.shape != (3, 3) or not np.all(np.isfinite(t)):
            raise DriverError(f"move_tool takes translation (3,) m and rotation (3, 3), got {t.shape}, {r.shape}")
        rig, c = self._rig, self._config
        result = rig._arm_model.inverse(t, r, q0=rig._arm_q)
        if not result.success:
            raise UnreachablePoseError(
                f"arm pose unreachable (tool at {np.round(t, 4).tolist()} m): {result.reason}; nothing moved"
            )
        current = rig._tool
        distance = float(np.linalg.norm(t - current.translation))
        turn = float(np.linalg.norm(matrix_to_rotvec(r @ current.rotation.T)))
        joints = float(np.max(np.abs(result.q - rig._arm_q)))
        seconds = max(distance / c.speed_m_s, turn / c.angular_speed_rad_s, joints / math.pi) + c.settle_s
        noise_t = self._rng.normal(0.0, c.repeatability_m, size=3)
        noise_r = self._rng.normal(0.0, c.repeatability_rad, size=3)
        rig.clock.advance_by(round(seconds * _NS))
        rig._set_tool(Pose(t + noise_t, rotvec_to_matrix(noise_r) @ r), result.q)

    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        self._check_open()
        tool = self._rig._tool
        return tool.translation.copy(), tool.rotation.copy()

    def stop(self) -> None:
        # moves are synchronous here: nothing is in motion when stop() can be called
        self.stops += 1


# --- depth camera -----------------------------------------------------------------------------


class SimDepthCamera(_Device):
    """DepthCamera: a ray-cast point cloud in the camera frame (x right, y down, z forward)."""

    _name = "depth camera"

    def __init__(self, rig: SimRig, config: CameraSimConfig, rng: np.random.Generator) -> None:
        super().__init__(rig)
        self._config = config
        self._rng = rng
        u, v = np.meshgrid(np.arange(config.width) + 0.5, np.arange(config.height) + 0.5)
        d = np.stack([(u - config.width / 2) / config.fx, (v - config.height / 2) / config.fy, np.ones_like(u)], -1)
        self._dirs = d / np.linalg.norm(d, axis=-1, keepdims=True)  # (H, W, 3) camera frame

    def capture(self) -> np.ndarray:
        self._check_open()
        c = self._config
        pose = self._rig.camera_pose
        world_dirs = self._dirs.reshape(-1, 3) @ pose.rotation.T
        t, face, normal = self._rig.scene.raycaster.cast(pose.translation, world_dirs)
        t = t.reshape(c.height, c.width)
        cos = np.abs(np.einsum("ij,ij->i", normal, world_dirs)).reshape(c.height, c.width)
        z = t * self._dirs[..., 2]
        valid = np.isfinite(t) & (cos >= c.grazing_cos) & (t >= c.min_range_m) & (t <= c.max_range_m)
        valid &= self._rng.uniform(size=t.shape) >= c.dropout
        # flying pixels: at depth edges the return mixes both sides
        tz = np.where(np.isfinite(z), z, 1e3)  # misses count as far away
        jump = np.zeros(t.shape, dtype=bool)
        jump[:, :-1] |= np.abs(tz[:, 1:] - tz[:, :-1]) > c.edge_jump_m
        jump[:-1, :] |= np.abs(tz[1:, :] - tz[:-1, :]) > c.edge_jump_m
        right = np.roll(t, -1, axis=1)
        mix = jump & np.isfinite(right) & (self._rng.uniform(size=t.shape) < c.flying_pixels)
        frac = self._rng.uniform(0.2, 0.8, size=t.shape)
        t = np.where(mix, (1.0 - frac) * t + frac * right, t)
        sigma = c.range_noise_m + c.range_noise_per_m2 * np.where(np.isfinite(t), t, 0.0) ** 2
        t = t + sigma * self._rng.standard_normal(t.shape)
        points = (self._dirs * t[..., None])[valid]
        self._rig.clock.advance_by(c.frame_ns)
        return np.ascontiguousarray(points, dtype=np.float64)

"""Device views of the simulated rig, one per protocol of prospect_flow.drivers.protocols.

Each view reads and changes the shared World (prospect_flow.sim.world) through its public API and
advances the world's one clock by the time the call takes on the hardware. Each draws noise from its
own generator, so calls to one device never change another's samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from prospect_flow.drivers.protocols import ToFReading
from prospect_flow.errors import DriverError, GoalRefusedError, KinematicsError, UnreachablePoseError
from prospect_flow.kinematics.rotations import Pose, as_rotation_matrix, rotvec_to_matrix
from prospect_flow.kinematics.stewart import N_LEGS, TICKS_PER_REV
from prospect_flow.kinematics.tof import VL53L4CDStatus
from prospect_flow.runtime.clock import NS_PER_S
from prospect_flow.sim.brdf import fresnel_hemispherical, optics_for
from prospect_flow.sim.config import (
    ArmSimConfig,
    CameraSimConfig,
    ServoSimConfig,
    SpectrometerSimConfig,
    ToFSimConfig,
)
from prospect_flow.sim.contact import (
    ContactEvent,
    ContactStopError,
    Motion,
    Segment,
    first_contact,
)
from prospect_flow.sim.light import luminous_efficacy, room_spectrum, sky_directions
from prospect_flow.sim.optics import Interfaces, Lamps, RoomLight, axis_frame, element_light, reference_tile
from prospect_flow.sim.spectra import (
    detector_efficiency,
    material_reflectance,
    planck_radiance,
    planck_relative,
    wavelength_axis,
)
from prospect_flow.sim.world import ProbeCover, World

__all__ = [
    "ArmMove",
    "Footprint",
    "SimArm",
    "SimDepthCamera",
    "SimServoBus",
    "SimSpectrometer",
    "SimToFLampBoard",
]

_RAD_PER_TICK = 2.0 * math.pi / TICKS_PER_REV


class _Device:
    """Open/closed state and context management shared by the device views."""

    _name = "device"

    def __init__(self, world: World) -> None:
        self._world = world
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


class SimServoBus(_Device):
    """ServoBus over the rig's six servos (ids 1..6), goals refused outside the calibration's window."""

    _name = "servo bus"

    def __init__(self, world: World, config: ServoSimConfig) -> None:
        super().__init__(world)
        self.ids: tuple[int, ...] = tuple(range(1, N_LEGS + 1))
        self._config = config

    def write_goal_ticks(self, ticks: np.ndarray) -> None:
        self._check_open()
        t = np.asarray(ticks)
        if t.shape != (N_LEGS,) or not np.all(np.isfinite(t.astype(float))) or np.any(t != np.round(t)):
            raise DriverError(f"goal ticks must be 6 integers, got {np.asarray(ticks).tolist()}")
        cal = self._world.geometry.servos
        bad = (t < cal.tick_min) | (t > cal.tick_max)
        if np.any(bad):
            parts = [
                f"servo {i + 1}: {int(t[i])} outside {int(cal.tick_min[i])}..{int(cal.tick_max[i])}"
                for i in np.flatnonzero(bad)
            ]
            raise GoalRefusedError("goal ticks refused, nothing written: " + "; ".join(parts))
        self._world.command_servos(t.astype(np.int64))
        self._world.clock.advance_by(self._config.transaction_ns)

    def read_present_ticks(self) -> np.ndarray:
        self._check_open()
        self._world.clock.advance_by(self._config.transaction_ns)
        cal = self._world.geometry.servos
        angles = self._world.servo_angles()
        ticks = np.rint(cal.zero_ticks + cal.direction * angles / _RAD_PER_TICK)
        return np.clip(ticks, 0, TICKS_PER_REV - 1).astype(np.int64)

    def read_hardware_errors(self) -> np.ndarray:
        self._check_open()
        self._world.clock.advance_by(self._config.transaction_ns)
        return self._world.servo_faults()


# --- lamps and ToF ----------------------------------------------------------------------------


class SimToFLampBoard(_Device):
    """ToFLampBoard: three VL53L4CD ray cast from their platform positions, and the lamp MOSFET."""

    _name = "ToF/lamp board"

    def __init__(self, world: World, config: ToFSimConfig, rng: np.random.Generator) -> None:
        super().__init__(world)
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
        return self._world.lamps_on

    def set_lamps(self, on: bool) -> None:
        self._check_open()
        self._world.switch_lamps(bool(on))
        self._world.clock.advance_by(self._world.config.lamps.switch_ns)

    def read_ranges(self) -> ToFReading:
        self._check_open()
        cfg = self._config
        layout = self._world.layout
        distance = np.empty(3)
        status = np.empty(3, dtype=np.int64)
        # rotation taking +z onto the common sensor axis (platform frame)
        bundle = self._bundle @ axis_frame(layout.axis).T
        for k in range(3):
            self._world.clock.advance_by(cfg.timing_budget_ns)
            now = self._world.clock.now_ns()
            plat = self._world.platform_world(now)
            origin = plat.apply(layout.positions[k])
            dirs = bundle @ plat.rotation.T
            t, albedo, cos_inc = self._world.cast_probe_rays(origin, dirs, plat)
            distance[k], status[k] = self._range(t, albedo, cos_inc)
            if self._world.lamp_emission_940(now) > cfg.interference_threshold:
                distance[k], status[k] = self._corrupt(distance[k])
        self._sequence += 1
        return ToFReading(
            distance_m=distance,
            status=status,
            sequence=self._sequence,
            lamps_on=self._world.lamps_on,
            stamp_ns=self._world.clock.now_ns(),
        )

    def _range(self, t: np.ndarray, albedo: np.ndarray, cos_inc: np.ndarray) -> tuple[float, int]:
        cfg = self._config
        lay = self._world.layout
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
            self._world.switch_lamps(False)
        super().close()


def _quantise(d: float, config: ToFSimConfig) -> float:
    return round(d / config.resolution_m) * config.resolution_m


# --- spectrometer -----------------------------------------------------------------------------


class Footprint:
    """What the last integration saw: surface-sample indices, their collected-power weights (relative,
    lamp light carried by each element's reflectance), their grey specular weights from the lamps, and
    the probe pose; `reference` names the tile or cap in front of the fiber instead. Each element stands
    for `stride` scene samples (a cone holding more than max_elements is thinned evenly)."""

    __slots__ = ("indices", "weights", "specular", "tip", "axis", "reference", "stride")

    def __init__(self, indices, weights, tip, axis, reference: str, *, specular=None, stride: float = 1.0) -> None:
        self.indices, self.weights, self.tip, self.axis, self.reference = indices, weights, tip, axis, reference
        self.specular = np.zeros_like(weights) if specular is None else specular
        self.stride = stride

    def material_fractions(self, scene) -> np.ndarray:
        """(K,) share of the collected power from each endmember of the scene."""
        c = scene.endmember_weights(self.indices, self.weights)
        total = c.sum()
        return c / total if total > 0 else c

    @property
    def specular_fraction(self) -> float:
        """Share of the collected lamp power reflected specularly (grey) rather than by the bodies."""
        total = float(self.weights.sum() + self.specular.sum())
        return float(self.specular.sum()) / total if total > 0 else 0.0


@dataclass(frozen=True, slots=True)
class _Collected:
    """One footprint's collected light as spectra factors on the axis (B,) and grey terms:
    signal ∝ lamp·(lamp_body + lamp_specular) + room·(sky_body + sky_specular) + room·ρ_table·(table_…)."""

    lamp_body: np.ndarray
    lamp_specular: float
    sky_body: np.ndarray
    sky_specular: float
    table_body: np.ndarray
    table_specular: float


_TILE_CACHE = 8  # reference tiles remembered (by distance and probe orientation)


class SimSpectrometer(_Device):
    """Spectrometer: acceptance-cone integration over the scene with detector noise.

    Light: the lamps (shadowed per element, sim.optics), the room light (sim.light: not removed by the
    dark reference, seen by the white tile too), reflected by each material's body and specular lobe
    (sim.brdf). One-bounce interreflection between scene surfaces is not modelled: per element it
    needs the whole lamp-lit neighbourhood as emitters (N × M form factors with visibility), well
    beyond the 20 ms a new pose may cost; the table's diffuse room light is the one bounce kept."""

    _name = "spectrometer"

    def __init__(
        self, world: World, config: SpectrometerSimConfig, rng: np.random.Generator, fixed: np.random.Generator
    ) -> None:
        super().__init__(world)
        self._config = config
        self._rng = rng
        self._wavelengths = wavelength_axis(config.bands, config.wavelength_coeffs)
        self._wavelengths.setflags(write=False)
        self._response = detector_efficiency(self._wavelengths)
        # per-pixel dark current: a fixed pattern drawn once from the seed
        self._dark_rate = config.dark_rate_counts_s * np.clip(
            1.0 + config.dark_pattern * fixed.standard_normal(config.bands), 0.05, None
        )
        self._integration_us = int(config.integration_time_us)
        self._cache_key: tuple | None = None
        self._cache: tuple[_Collected, Footprint] | None = None
        self._tile_cache: dict[tuple, _Collected] = {}
        self.last_footprint: Footprint | None = None
        lamps, room = world.config.lamps, world.config.room_light
        wl = self._wavelengths
        # photometry: lamp spectral intensity per cd and room spectral irradiance per lux, on the axis
        peak = float(np.max(planck_radiance(wl, lamps.filament_k)))
        lamp_lm = luminous_efficacy(lambda lam: planck_radiance(lam, lamps.filament_k) / peak)
        intensity_cd = lamps.luminous_flux_lm * (lamps.beam_exponent + 1.0) / (2.0 * math.pi)  # cos^m lobe
        self._lamp_scale = intensity_cd / lamp_lm
        self._room = room_spectrum(room.spectrum, wl) * (room.illuminance_lux / luminous_efficacy(
            lambda lam: room_spectrum(room.spectrum, lam)))
        self._sky = sky_directions(room.directions)
        scene = world.scene
        names = scene.endmember_names
        self._table = scene.endmembers[names.index("table")] if "table" in names else material_reflectance(
            "table", wl)
        optics = [optics_for(n) for n in names]
        self._index = np.array([o.index for o in optics])
        self._alpha = np.array([o.alpha for o in optics])
        self._fresnel_hemi = np.array([fresnel_hemispherical(o.index) for o in optics])
        self._glossy = np.array([o.specular for o in optics])
        self._tile_optics = optics_for("spectralon")
        self._gain = 1.0
        white = self._tile_light(config.reference_distance_m, Pose(np.zeros(3), np.eye(3)))
        hot = planck_relative(wl, lamps.filament_k, lamps.filament_k)
        # counts per unit collected power at the default integration time (calibration of the sim): the
        # lamps alone on the white tile peak at white_peak_fraction of full scale
        lamp_white = self._lamp_scale * hot * self._response * config.tile_reflectance * white.lamp_body
        self._gain = config.white_peak_fraction * config.max_count / float(np.max(lamp_white))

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
            mid = self._world.clock.now_ns() + t_int_ns // 2
            signal = self._signal_counts(mid)
            dark = self._dark_rate * (self._integration_us * 1e-6)
            electrons = self._rng.poisson((signal + dark) * c.electrons_per_count)
            counts = electrons / c.electrons_per_count + c.bias_counts
            counts += self._rng.normal(0.0, c.read_noise_counts, size=counts.shape)
            out[k] = np.clip(np.rint(counts), 0.0, c.max_count)
            self._world.clock.advance_by(t_int_ns + c.readout_us * 1000)
        return out

    def _signal_counts(self, t_ns: int) -> np.ndarray:
        """Mean photo-signal (B,) counts, dark excluded, for an integration centred on t_ns."""
        world = self._world
        lamps = world.config.lamps
        if world.cover is ProbeCover.DARK:  # the cap: no light at all, lamps or room
            self.last_footprint = Footprint(np.empty(0, np.int64), np.empty(0), None, None, world.cover.value)
            return np.zeros(self._wavelengths.size)
        temperature = world.lamp_temperature(t_ns)
        hot = temperature > lamps.ambient_k + 1.0
        emission = planck_relative(self._wavelengths, temperature, lamps.filament_k) if hot else 0.0
        plat = world.platform_world(t_ns)
        if world.cover is ProbeCover.WHITE:
            light = self._tile_light(world.cover_distance_m, plat)
            rho = self._config.tile_reflectance
            light = _Collected(rho * light.lamp_body, 0.0, rho * light.sky_body, 0.0, rho * light.table_body, 0.0)
            self.last_footprint = Footprint(np.empty(0, np.int64), np.empty(0), None, None, world.cover.value)
        else:
            light, footprint = self._scene_footprint(plat)
            self.last_footprint = footprint
        lamp = self._lamp_scale * emission * (light.lamp_body + light.lamp_specular)
        room = self._room * (light.sky_body + light.sky_specular + self._table * (light.table_body
                                                                                   + light.table_specular))
        scale = self._gain * self._integration_us / self._config.integration_time_us
        return scale * self._response * (lamp + room)

    def _room_light(self, plat: Pose) -> RoomLight | None:
        c = self._world.config.room_light
        if c.illuminance_lux <= 0.0:
            return None
        d, w = self._sky
        return RoomLight(d, w, plat.apply(np.zeros(3)), plat.rotation @ self._world.layout.axis, c.shade_radius_m)

    def _lamps(self, plat: Pose) -> Lamps:
        lamps, axes = self._world.lamp_geometry()
        return Lamps(plat.apply(lamps), axes @ plat.rotation.T, self._world.config.lamps.beam_exponent)

    def _tile_light(self, distance_m: float, plat: Pose) -> _Collected:
        """Light collected from a white (ρ = 1) Spectralon tile across the probe axis at distance_m; the room
        light on it depends on the probe's orientation (the platform shades the tile as it shades a surface)."""
        key = (distance_m, plat.rotation.tobytes())
        if key not in self._tile_cache:
            pts, area = reference_tile(distance_m, self._config.na)
            layout = self._world.layout
            frame = axis_frame(layout.axis)
            local = pts @ frame.T + layout.fiber_tip
            n = pts.shape[0]
            o = self._tile_optics
            faces = Interfaces(np.full(n, o.index), np.full(n, o.alpha), np.zeros(n), np.zeros(n, dtype=bool))
            normal = plat.rotation @ -layout.axis
            light = element_light(plat.apply(local), np.broadcast_to(normal, (n, 3)).copy(), area,
                                  plat.apply(layout.fiber_tip), plat.rotation @ layout.axis, self._lamps(plat),
                                  self._room_light(plat), faces, specular=False)
            if len(self._tile_cache) >= _TILE_CACHE:
                self._tile_cache.pop(next(iter(self._tile_cache)))
            self._tile_cache[key] = _Collected(float(light.lamp_body.sum()), 0.0, float(light.sky_body.sum()), 0.0,
                                               float(light.table_body.sum()), 0.0)
        return self._tile_cache[key]

    def _scene_footprint(self, plat: Pose) -> tuple[_Collected, Footprint]:
        key = (plat.translation.tobytes(), plat.rotation.tobytes())
        if key != self._cache_key:
            self._cache = self._compute_footprint(plat)
            self._cache_key = key
        return self._cache

    def _compute_footprint(self, plat: Pose) -> tuple[_Collected, Footprint]:
        world, c = self._world, self._config
        scene = world.scene
        tip = plat.apply(world.layout.fiber_tip)
        axis = plat.rotation @ world.layout.axis
        depth = world.cone_depth(tip, axis, c.max_cone_depth_m)
        idx = scene.associator.query(tip, axis, depth)
        area_scale = 1.0
        if idx.size > c.max_elements:  # thin evenly: every k-th sample stands for k (the sampling is uniform)
            step = -(-idx.size // c.max_elements)
            area_scale = idx.size / idx[::step].size
            idx = idx[::step]
        pts = scene.points[idx]
        nrm = scene.normals[idx].astype(np.float64)
        v = pts - tip
        s = np.sqrt(np.einsum("ij,ij->i", v, v))
        front = (np.einsum("ij,ij->i", nrm, v) < 0.0) & (s > 0.0)
        idx, pts, nrm, v, s = idx[front], pts[front], nrm[front], v[front], s[front]
        if idx.size:
            t_hit, _, _ = world.cast_rays(np.broadcast_to(tip, pts.shape), v / s[:, None])
            seen = t_hit >= s - c.visibility_tolerance_m
            idx, pts, nrm = idx[seen], pts[seen], nrm[seen]
        # each element's interface: its dominant endmember's
        pair, frac = scene.material[idx], scene.fraction[idx]
        dominant = np.where(frac < 0.5, pair[:, 0], pair[:, 1])
        faces = Interfaces(self._index[dominant], self._alpha[dominant], self._fresnel_hemi[dominant],
                           self._glossy[dominant])

        def occluder(origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
            return world.cast_rays(origins, dirs)[0]

        light = element_light(pts, nrm, scene.area_m2[idx].astype(np.float64) * area_scale, tip, axis,
                              self._lamps(plat), self._room_light(plat), faces,
                              occluder=occluder if c.lamp_shadows else None,
                              shadow_tolerance_m=c.visibility_tolerance_m, specular=c.specular)
        k = scene.endmembers.shape[0]
        m0, m1 = pair[:, 0], pair[:, 1]
        f = frac.astype(np.float64)
        body = np.stack([np.bincount(m0, w * (1.0 - f), minlength=k) + np.bincount(m1, w * f, minlength=k)
                         for w in (light.lamp_body, light.sky_body, light.table_body)]) @ scene.endmembers
        collected = _Collected(body[0], float(light.lamp_specular.sum()), body[1], float(light.sky_specular.sum()),
                               body[2], float(light.table_specular.sum()))
        return collected, Footprint(idx, light.lamp_body, tip, axis, ProbeCover.NONE.value,
                                    specular=light.lamp_specular, stride=area_scale)


# --- arm --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ArmMove:
    """A planned arm move: the tool pose it ends at (world), the joints there (6,) rad, its duration;
    `contact`: the move touches the scene there and ends at its last clear pose before it (None: clear)."""

    pose: Pose
    joints_rad: np.ndarray
    duration_ns: int
    contact: ContactEvent | None = None


class SimArm(_Device):
    """Arm: moves the tool frame (the Stewart base) with UR3 reachability, move time and repeatability,
    and stops short of the scene (a protective stop) when a move would touch it."""

    _name = "arm"

    def __init__(self, world: World, config: ArmSimConfig, rng: np.random.Generator) -> None:
        super().__init__(world)
        self._config = config
        self._rng = rng
        self.stops = 0

    def move_tool(self, translation: np.ndarray, rotation: np.ndarray) -> None:
        self.move_path([(translation, rotation)])

    def move_path(self, poses) -> None:
        """Make the move `plan_path` plans; one that touches the scene stops at its last clear pose (the
        UR's protective stop: the world switches the lamps off and records the contact) and raises
        ContactStopError ("protective stop: contact: ...")."""
        move = self.plan_path(poses)
        self._world.clock.advance_by(move.duration_ns)
        self._world.place_tool(move.pose, move.joints_rad)
        if move.contact is not None:
            self._world.report_contact(move.contact)
            raise ContactStopError(
                f"protective stop: contact: {move.contact.describe()}; the arm stopped at its last clear pose "
                f"(tool at {np.round(move.pose.translation, 4).tolist()} m)", move.contact)

    def plan_move(self, translation: np.ndarray, rotation: np.ndarray) -> ArmMove:
        """The move `move_tool` makes (where the tool ends up, repeatability included, and how long it
        takes), without making it: UnreachablePoseError if the arm cannot get there."""
        return self.plan_path([(translation, rotation)])

    def plan_path(self, poses) -> ArmMove:
        """The move through `poses` (translation, rotation) in order: every pose reachable (else
        UnreachablePoseError, nothing moved), each segment taking the time a move takes, the via poses
        passed without settling; where the tool ends up (repeatability included) and when.

        The tool goes in straight segments (rotation slerped), with the arm's joints as a Cartesian move
        (the UR's moveL) takes them: at least every 5 mm and 0.05 rad the closed-form solution nearest
        the joints of the step before — the model the planner checks its paths with — and a segment the
        arm cannot follow all the way is unreachable. Each step is checked against the scene's true
        surface (sim.contact) with the platform as it stands. A move that would touch ends at its last
        clear pose, when it reaches the contact (no settling), and carries the contact (`ArmMove.contact`)."""
        if len(poses) == 0:
            raise DriverError("move_path needs at least one pose")
        world, c = self._world, self._config
        q, current = world.arm_joints_rad, world.tool_pose()
        seconds = c.settle_s
        segments = []
        for translation, rotation in poses:
            t, r, _ = self._solve(translation, rotation, q)
            segment = Segment(current, Pose(t, r))
            joints = self._follow(segment, q)
            segment_s = max(float(np.linalg.norm(t - current.translation)) / c.speed_m_s,
                            segment.turn_rad / c.angular_speed_rad_s,
                            float(np.max(np.abs(joints[-1] - q))) / math.pi)
            seconds += segment_s
            segments.append((segment, joints, segment_s))
            q, current = joints[-1], segment.b
        noise_t = self._rng.normal(0.0, c.repeatability_m, size=3)
        noise_r = self._rng.normal(0.0, c.repeatability_rad, size=3)
        stopped = self._first_contact(segments)
        if stopped is not None:
            return stopped
        return ArmMove(Pose(current.translation + noise_t, rotvec_to_matrix(noise_r) @ current.rotation), q,
                       round(seconds * NS_PER_S))

    def _follow(self, segment: Segment, q: np.ndarray) -> np.ndarray:
        """The joints (steps + 1, 6) at f = 0, 1/steps, ..., 1 along `segment` from joints `q` at its start;
        UnreachablePoseError if the arm cannot follow it (no solution within the joint limits on the way)."""
        arm = self._world.arm_model
        poses = [segment.at(k / segment.steps) for k in range(1, segment.steps + 1)]
        qs, reached = arm.solve_along(np.array([p.translation for p in poses]),
                                      np.array([p.rotation for p in poses]), q)
        if not reached.all():
            k, to = int(np.argmin(reached)), np.round(segment.b.translation, 4).tolist()
            raise UnreachablePoseError(
                f"arm path unreachable: the arm cannot follow the straight line to {to} m "
                f"({(k + 1) / segment.steps:.0%} along: no joint solution within limits); nothing moved")
        return np.vstack([q[None], qs])

    def _first_contact(self, segments: list[tuple[Segment, np.ndarray, float]]) -> ArmMove | None:
        """The move along `segments` ((segment, its joints, seconds) each) stopped at its first contact, or None."""
        world = self._world
        arm, sweep = world.arm_model, world.sweep()
        platform, angles = world.platform_pose(), world.servo_angles()
        sweep.check(segments[0][0].a, platform, angles, arm_links=arm.links(segments[0][1][0]))  # where it starts
        elapsed_s = 0.0
        for segment, steps, seconds in segments:
            joints = {k / segment.steps: q for k, q in enumerate(steps)}

            def at(f: float, segment: Segment = segment, joints: dict = joints):
                pose = segment.at(f)
                if f not in joints:  # between two steps (the contact's bisection): nearest the step before
                    before = max(g for g in joints if g < f)
                    joints[f] = arm.solve_along(pose.translation[None], pose.rotation[None], joints[before])[0][0]
                return sweep.check(pose, platform, angles, arm_links=arm.links(joints[f]))

            found = first_contact(at, segment.steps)
            if found is not None:
                clear, touch, hit = found
                duration_ns = round((elapsed_s + touch * seconds) * NS_PER_S)
                event = ContactEvent(world.clock.now_ns() + duration_ns, hit.body, hit.obstacle, -hit.distance_m,
                                     segment.at(touch), platform, Motion.ARM)
                return ArmMove(segment.at(clear), joints[clear], duration_ns, event)
            elapsed_s += seconds
        return None

    def _solve(self, translation, rotation, q0: np.ndarray):
        self._check_open()
        t = np.asarray(translation, dtype=float)
        try:
            r = as_rotation_matrix(rotation, name="tool rotation")
        except KinematicsError as e:
            raise DriverError(f"move_tool: {e}") from e
        if t.shape != (3,) or r.shape != (3, 3) or not np.all(np.isfinite(t)):
            raise DriverError(f"move_tool takes translation (3,) m and rotation (3, 3), got {t.shape}, {r.shape}")
        result = self._world.arm_model.inverse(t, r, q0=q0)
        if not result.success:
            raise UnreachablePoseError(
                f"arm pose unreachable (tool at {np.round(t, 4).tolist()} m): {result.reason}; nothing moved"
            )
        return t, r, result

    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        self._check_open()
        tool = self._world.tool_pose()
        return tool.translation.copy(), tool.rotation.copy()

    def stop(self) -> None:
        # moves are synchronous here: nothing is in motion when stop() can be called
        self.stops += 1


# --- depth camera -----------------------------------------------------------------------------


class SimDepthCamera(_Device):
    """DepthCamera: a ray-cast point cloud in the camera frame (x right, y down, z forward).

    The image is ``config.scale`` times the configured width × height (focal lengths scaled alike)."""

    _name = "depth camera"

    def __init__(self, world: World, config: CameraSimConfig, rng: np.random.Generator) -> None:
        super().__init__(world)
        self._config = config
        self._rng = rng
        self.width, self.height = round(config.width * config.scale), round(config.height * config.scale)
        self.fx, self.fy = config.fx * config.scale, config.fy * config.scale
        u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        d = np.stack([(u - self.width / 2) / self.fx, (v - self.height / 2) / self.fy, np.ones_like(u)], -1)
        self._dirs = d / np.linalg.norm(d, axis=-1, keepdims=True)  # (H, W, 3) camera frame

    def capture(self) -> np.ndarray:
        self._check_open()
        c = self._config
        pose = self._world.camera_pose
        world_dirs = self._dirs.reshape(-1, 3) @ pose.rotation.T
        t, face, normal = self._world.cast_rays(pose.translation, world_dirs)
        t = t.reshape(self.height, self.width)
        cos = np.abs(np.einsum("ij,ij->i", normal, world_dirs)).reshape(self.height, self.width)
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
        self._world.clock.advance_by(c.frame_ns)
        return np.ascontiguousarray(points, dtype=np.float64)

"""Physical models of the rig's moving and glowing parts: servo outputs, lamp filaments, horn loads.

Plain state machines over sim time (integer ns); the World owns one of each and the devices see
them only through the World.
"""

from __future__ import annotations

import math

import numpy as np

from prospect_flow.kinematics.rotations import Pose
from prospect_flow.kinematics.stewart import N_LEGS, StewartGeometry
from prospect_flow.runtime.clock import NS_PER_S
from prospect_flow.sim.config import LampSimConfig, ServoSimConfig
from prospect_flow.sim.spectra import relative_940

__all__ = ["LampModel", "ServoModel", "horn_load_sign"]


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
        travelled = np.minimum(np.abs(delta), self.speed * max(t_ns - self.t0_ns, 0) / NS_PER_S)
        return self.start + np.sign(delta) * travelled

    @property
    def settled_ns(self) -> int:
        """When the last commanded move ends."""
        longest = float(np.max(np.abs(self.final - self.start)))
        return self.t0_ns + math.ceil(longest / self.speed * NS_PER_S)

    def command(self, goal: np.ndarray, t_ns: int, load_sign: np.ndarray) -> None:
        """New goal angles (6,) rad at t_ns; `load_sign` (6,) is the sign of the load torque on each horn."""
        now = self.angles(t_ns)
        delta = goal - now
        move = (np.abs(delta) > self.deadband) & (self.faults == 0)
        short = self.deadband * self._rng.uniform(size=N_LEGS)
        target = goal - np.sign(delta) * short + np.sign(load_sign) * self.backlash / 2.0
        self.start, self.final, self.t0_ns = now, np.where(move, target, now), int(t_ns)
        self.version += 1

    def hold(self, angles: np.ndarray, t_ns: int) -> None:
        """The servos stand at `angles` (6,) rad from t_ns on (a measured state replaces the model's)."""
        a = np.asarray(angles, dtype=float)
        self.start, self.final, self.t0_ns = a.copy(), a.copy(), int(t_ns)
        self.version += 1

    def freeze(self, servo: int, t_ns: int) -> None:
        """Servo index `servo` (0-based) stops where it is; the others carry on (same path, same rate)."""
        now = self.angles(t_ns)
        self.start, self.final, self.t0_ns = now, np.where(np.arange(N_LEGS) == servo, now, self.final), int(t_ns)
        self.version += 1


class LampModel:
    """Filament temperature of the lamps: relaxes toward hot (on) or ambient (off) exponentially."""

    __slots__ = ("config", "on", "switch_ns", "temperature_at_switch")

    def __init__(self, config: LampSimConfig) -> None:
        self.config = config
        self.on = False
        self.switch_ns = 0
        self.temperature_at_switch = config.ambient_k

    def temperature(self, t_ns: int) -> float:
        """Filament temperature (K) at t_ns."""
        c = self.config
        target, tau = (c.filament_k, c.warmup_s) if self.on else (c.ambient_k, c.cooldown_s)
        dt = max(t_ns - self.switch_ns, 0) / NS_PER_S
        return target + (self.temperature_at_switch - target) * math.exp(-dt / tau)

    def switch(self, on: bool, t_ns: int) -> None:
        """Lamps on or off at t_ns (no-op if already so)."""
        if bool(on) == self.on:
            return
        self.temperature_at_switch = self.temperature(t_ns)
        self.on = bool(on)
        self.switch_ns = int(t_ns)

    def emission_940(self, t_ns: int) -> float:
        """940 nm emission relative to the hot filament (what blinds the ToF sensors)."""
        return relative_940(self.temperature(t_ns), self.config.filament_k)


def horn_load_sign(
    geometry: StewartGeometry, angles: np.ndarray, pose: Pose, gravity: np.ndarray, config: ServoSimConfig
) -> np.ndarray:
    """Load torque sign (6,) on each horn from the platform's weight (static equilibrium of the rods).

    `gravity` (3,) m/s² in the Stewart base frame. Rod i pulls the platform with tension f_i along
    −u_i (u_i: horn tip → platform anchor); equilibrium Σ f_i u_i = m g, Σ f_i (R p_i) × u_i = (R c) × m g;
    the horn feels f_i u_i, torque f_i u_i · ∂h_i/∂α.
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

"""The simulated rig driven directly for an optics experiment (alignment, the matched-viewpoint ablation).

`probe_bench` brings the platform to neutral through IK and the servos (so it carries their dead-band
and backlash), warms the lamps for ten filament time constants and takes the dark (capped fiber) and
white (Spectralon at the nominal distance) references as the median of 10 captures (paper eq. 1);
`ProbeBench.calibrated()` is then one calibrated capture wherever the probe stands.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ProbeBench", "probe_bench"]


@dataclass(frozen=True, slots=True)
class ProbeBench:
    """A warmed-up simulated rig with its references."""

    rig: object  # sim.SimRig
    dark: object  # spectral.calibration.Reference
    white: object

    def raw(self, counts: np.ndarray):
        from prospect_flow.spectral.calibration import RawSpectrum

        spec = self.rig.spectrometer
        return RawSpectrum(counts, spec.wavelengths_nm, spec.integration_time_us, time_ns=self.rig.clock.now_ns(),
                           max_count=int(spec.max_count))

    def calibrated(self) -> np.ndarray:
        """Reflectance (B,) of one capture where the probe stands now."""
        from prospect_flow.spectral.calibration import calibrate

        return calibrate(self.raw(self.rig.spectrometer.capture(1)[0]), self.dark, self.white).reflectance

    def place_probe(self, tip: np.ndarray, axis: np.ndarray) -> None:
        """Put the fiber tip at `tip` looking along `axis` (world) without moving anything there: the tool
        is set in place, no arm motion and no contact check (an optics instrument, never a rig command;
        the platform keeps its true pose). For poses the rig could not take safely, to isolate the optics."""
        from prospect_flow.kinematics.rotations import Pose

        rig = self.rig
        t, r = rig.tool_pose_for_probe(tip, axis, platform=rig.platform_pose())
        rig.world.place_tool(Pose(t, r), rig.world.arm_joints_rad)


def probe_bench(rig) -> ProbeBench:
    """Neutral platform (through the servos), warm lamps, dark and white references on `rig` (a SimRig)."""
    from prospect_flow.kinematics.stewart import goal_ticks, inverse_kinematics, neutral_pose
    from prospect_flow.spectral.calibration import DEFAULT_CAPTURES, ReferenceKind, make_reference

    t, r = neutral_pose(rig.geometry)
    rig.servos.write_goal_ticks(goal_ticks(inverse_kinematics(t, r, rig.geometry), rig.geometry))
    rig.wait_until_settled()
    rig.tof_lamp.set_lamps(True)
    rig.wait(int(rig.world.config.lamps.warmup_s * 10 * 1e9))  # 10 filament time constants: fully warm
    bench = ProbeBench(rig, None, None)
    refs = {}
    for kind, cover in ((ReferenceKind.DARK, "dark"), (ReferenceKind.WHITE, "white")):
        rig.place_reference(cover)
        refs[kind] = make_reference([bench.raw(c) for c in rig.spectrometer.capture(DEFAULT_CAPTURES)], kind=kind)
    rig.place_reference(None)
    return ProbeBench(rig, refs[ReferenceKind.DARK], refs[ReferenceKind.WHITE])

"""Spectrometer physics of the simulated rig: the paper's height and alignment effects, dark, white, noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from prospect_flow.errors import CalibrationError, DriverError
from prospect_flow.kinematics.rotations import rotvec_to_matrix
from prospect_flow.kinematics.stewart import StewartGeometry
from prospect_flow.sim import SimRig, SimRigConfig
from prospect_flow.sim.config import RoomLightSimConfig, SpectrometerSimConfig
from prospect_flow.spectral.calibration import RawSpectrum, ReferenceKind, calibrate, make_reference
from prospect_flow.spectral.sam import sam as spectral_angle

SECOND = 1_000_000_000
DOWN = np.array([0.0, 0.0, -1.0])
# the red patch's four neighbours on the ColorChecker (row 3, column 3 of 4 × 6)
RED_NEIGHBOURS = ("green", "yellow", "moderate red", "neutral 6.5")


def checker_rig(**kwargs) -> SimRig:
    return SimRig(SimRigConfig(scene="checker", n_points=150_000, **kwargs), geometry=StewartGeometry.prospect())


# the tests below that are about mixing, calibration, dark current or the lamps switch off the physics they
# are not about: the grey specular lobe (a SAM floor at nominal) and the room light (a signal with lamps off);
# tests/test_sim_physics.py tests those
MATTE = SpectrometerSimConfig(specular=False)
DARK_ROOM = RoomLightSimConfig(illuminance_lux=0.0)


def over(rig: SimRig, patch: str, height: float, axis=DOWN) -> None:
    tip = rig.scene.landmarks[f"patch:{patch}"] + [0.0, 0.0, height]
    rig.arm.move_tool(*rig.tool_pose_for_probe(tip, axis))


def lamps_warm(rig: SimRig) -> None:
    rig.tof_lamp.set_lamps(True)
    rig.wait(SECOND)


def fractions(rig: SimRig) -> dict[str, float]:
    fr = rig.spectrometer.last_footprint.material_fractions(rig.scene)
    return dict(zip(rig.scene.endmember_names, fr.tolist(), strict=True))


def footprint_area(rig: SimRig) -> float:
    return float(rig.scene.area_m2[rig.spectrometer.last_footprint.indices].sum())


def raw(rig: SimRig, counts: np.ndarray) -> list[RawSpectrum]:
    spec = rig.spectrometer
    return [
        RawSpectrum(c, spec.wavelengths_nm, spec.integration_time_us, max_count=int(spec.max_count)) for c in counts
    ]


def references(rig: SimRig):
    """Dark (capped) and white (Spectralon at 3 cm) references, 10 captures each, lamps warm."""
    rig.place_reference("dark")
    dark = make_reference(raw(rig, rig.spectrometer.capture(10)), kind=ReferenceKind.DARK)
    rig.place_reference("white")
    white = make_reference(raw(rig, rig.spectrometer.capture(10)), kind=ReferenceKind.WHITE)
    rig.place_reference(None)
    return dark, white


def test_raising_the_probe_over_a_patch_mixes_in_neighbours_and_lowers_the_signal():
    rig = checker_rig(spectrometer=MATTE)
    red = rig.scene.endmembers[rig.scene.endmember_names.index("red")]
    lamps_warm(rig)
    dark, white = references(rig)
    over(rig, "red", 0.030)
    near = np.median(rig.spectrometer.capture(5), axis=0)
    f_near, area_near = fractions(rig), footprint_area(rig)
    over(rig, "red", 0.042)  # the paper's +12 mm
    far = np.median(rig.spectrometer.capture(5), axis=0)
    f_far, area_far = fractions(rig), footprint_area(rig)

    # at 3 cm the footprint (r = 17.3 mm) stays inside the 36 mm patch; at 4.2 cm (r = 24.2 mm) it
    # crosses the black gap into all four neighbours
    assert f_near["red"] > 0.999
    assert all(f_near[n] == 0.0 for n in RED_NEIGHBOURS)
    assert all(f_far[n] > 0.002 for n in RED_NEIGHBOURS)
    assert f_far["red"] < 0.9
    assert area_far / area_near == pytest.approx((0.042 / 0.030) ** 2, rel=0.05)
    # lamps 1/r²: the signal drops although the fiber sees more surface
    assert far.max() - dark.spectrum.max() < 0.7 * (near.max() - dark.spectrum.max())
    cal_near = calibrate(raw(rig, near[None])[0], dark, white).reflectance
    cal_far = calibrate(raw(rig, far[None])[0], dark, white).reflectance
    assert spectral_angle(cal_near, red) < 0.03
    assert spectral_angle(cal_far, red) > 2.0 * spectral_angle(cal_near, red)


def test_calibrated_patch_reflectance_matches_the_chart():
    rig = checker_rig(spectrometer=MATTE)
    lamps_warm(rig)
    dark, white = references(rig)
    wl = rig.spectrometer.wavelengths_nm
    for patch in ("red", "blue", "neutral 8"):
        over(rig, patch, 0.030)
        cal = calibrate(raw(rig, np.median(rig.spectrometer.capture(5), axis=0)[None])[0], dark, white).reflectance
        truth = rig.scene.endmembers[rig.scene.endmember_names.index(patch)] / 0.99  # Spectralon is 0.99
        bright = truth > 0.15
        assert np.max(np.abs(cal[bright] / truth[bright] - 1.0)) < 0.05, patch
        assert np.max(np.abs(cal[wl < 1000] - truth[wl < 1000])) < 0.02, patch


@pytest.mark.parametrize("pivot", ["tip", "tool"])
def test_tilting_the_probe_spreads_the_footprint(pivot):
    rig = checker_rig()
    lamps_warm(rig)
    tip = rig.scene.landmarks["patch:red"] + [0.0, 0.0, 0.030]
    t, r = rig.tool_pose_for_probe(tip, DOWN)
    areas, spreads, fr = [], [], []
    for deg in (0.0, 11.0, 17.0):
        turn = rotvec_to_matrix([math.radians(deg), 0.0, 0.0])
        if pivot == "tip":  # the fiber tip stays 3 cm above the patch centre
            rig.arm.move_tool(*rig.tool_pose_for_probe(tip, turn @ DOWN))
        else:  # the paper: an angular offset added to the arm's rotation
            rig.arm.move_tool(t, turn @ r)
        rig.spectrometer.capture(1)
        fp = rig.spectrometer.last_footprint
        pts, w = rig.scene.points[fp.indices], fp.weights
        centre = (w[:, None] * pts).sum(0) / w.sum()
        spreads.append(math.sqrt(float((w * ((pts - centre) ** 2).sum(1)).sum() / w.sum())))
        areas.append(footprint_area(rig))
        fr.append(fractions(rig)["red"])
    assert areas[0] < areas[1] < areas[2]
    assert spreads[0] < spreads[1] < spreads[2]
    assert areas[2] / areas[0] > 1.15
    assert fr[0] > 0.999 and fr[2] < fr[1] < 0.999  # the oblique footprint leaves the patch


def test_dark_frames_are_dark_current_scaling_with_integration_time():
    rig = checker_rig(room_light=DARK_ROOM)
    spec = rig.spectrometer
    over(rig, "white 9.5", 0.030)  # lamps off over the brightest patch: still dark only
    frames = {}
    for t_us in (10_000, 40_000):
        spec.set_integration_time_us(t_us)
        frames[t_us] = spec.capture(40)
    c = rig.config.spectrometer

    def sigma(t_us: int) -> float:  # read noise, shot noise of the dark electrons, rounding
        return math.sqrt(c.read_noise_counts**2 + c.dark_rate_counts_s * t_us * 1e-6 / c.electrons_per_count + 1 / 12)

    for t_us, f in frames.items():
        expected = spec.expected_dark(t_us)
        assert np.mean(f.mean(axis=0) - expected) == pytest.approx(0.0, abs=5 * sigma(t_us) / math.sqrt(f.size))
        assert np.max(np.abs(f.mean(axis=0) - expected)) < 5 * sigma(t_us) / math.sqrt(f.shape[0])
    dark_current = frames[40_000].mean(axis=0) - frames[10_000].mean(axis=0)
    assert np.mean(dark_current) == pytest.approx(c.dark_rate_counts_s * 0.030, rel=0.02)
    assert np.median(frames[40_000].std(axis=0)) == pytest.approx(sigma(40_000), rel=0.15)
    # capped with the lamps on: dark again
    rig.tof_lamp.set_lamps(True)
    rig.wait(SECOND)
    spec.set_integration_time_us(10_000)
    assert spec.capture(1).max() > 5 * spec.expected_dark().max()
    rig.place_reference("dark")
    assert np.abs(spec.capture(20).mean(axis=0) - spec.expected_dark()).max() < 5 * sigma(10_000) / math.sqrt(20)


def test_integration_time_scales_signal_and_saturates_at_max_count():
    rig = checker_rig()
    spec = rig.spectrometer
    lamps_warm(rig)
    rig.place_reference("white")
    base = spec.capture(5).mean(axis=0) - spec.expected_dark()
    spec.set_integration_time_us(20_000)
    double = spec.capture(5).mean(axis=0) - spec.expected_dark()
    assert np.median(double / base) == pytest.approx(2.0, rel=0.01)
    spec.set_integration_time_us(40_000)
    hot = spec.capture(1)[0]
    assert hot.max() == spec.max_count
    assert np.count_nonzero(hot == spec.max_count) > 10
    with pytest.raises(CalibrationError, match="saturated"):
        make_reference(raw(rig, np.repeat(hot[None], 10, axis=0)), kind=ReferenceKind.WHITE)
    with pytest.raises(DriverError):
        spec.set_integration_time_us(0)


def test_lamps_warm_up_with_their_time_constant():
    rig = checker_rig(room_light=DARK_ROOM)
    spec = rig.spectrometer
    rig.place_reference("white")
    wl = spec.wavelengths_nm
    rig.tof_lamp.set_lamps(True)
    rig.wait(SECOND // 10)  # 0.67 time constants
    early = spec.capture(1)[0] - spec.expected_dark()
    rig.wait(SECOND)
    warm = spec.capture(1)[0] - spec.expected_dark()
    rig.wait(SECOND)
    later = spec.capture(1)[0] - spec.expected_dark()
    green, nir = (wl > 520) & (wl < 600), (wl > 950) & (wl < 1050)
    assert early.max() < 0.2 * warm.max()
    # a cool filament is redder
    assert early[green].sum() / early[nir].sum() < 0.3 * warm[green].sum() / warm[nir].sum()
    assert later.sum() / warm.sum() == pytest.approx(1.0, abs=0.01)  # within 1 % after 1 s
    rig.tof_lamp.set_lamps(False)
    rig.wait(SECOND // 10)
    assert np.abs(spec.capture(1)[0] - spec.expected_dark()).max() < 40

"""Calibration: exact recovery of a known reflectance, and every refusal."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from prospect_flow.errors import CalibrationError
from prospect_flow.spectral.calibration import (
    DEFAULT_CAPTURES,
    RawSpectrum,
    ReferenceKind,
    calibrate,
    make_reference,
)

BANDS = 256
WAVELENGTHS = np.linspace(500.0, 1100.0, BANDS)  # VNIR spectrometer, 256 bands
T_US = 20_000
MAX_COUNT = 65_535
# symmetric offsets: the median of 10 captures is exactly the true level
OFFSETS = np.array([-5, 3, -1, 4, -3, 1, 5, -2, 2, -4], dtype=np.float64)


def captures(level: np.ndarray, *, t_us: int = T_US, t0_ns: int = 1_000, max_count: int | None = MAX_COUNT):
    return [
        RawSpectrum(level + off, WAVELENGTHS, t_us, time_ns=t0_ns + k, acquisition_id=k, max_count=max_count)
        for k, off in enumerate(OFFSETS)
    ]


@pytest.fixture
def scene():
    rng = np.random.default_rng(4)
    dark = rng.uniform(800.0, 1200.0, BANDS)
    gain = rng.uniform(10_000.0, 40_000.0, BANDS)
    reflectance = rng.uniform(0.05, 0.95, BANDS)
    d_ref = make_reference(captures(dark), kind=ReferenceKind.DARK)
    w_ref = make_reference(captures(dark + gain), kind=ReferenceKind.WHITE)
    return dark, gain, reflectance, d_ref, w_ref


def sample(counts: np.ndarray, *, t_us: int = T_US, wavelengths: np.ndarray = WAVELENGTHS) -> RawSpectrum:
    return RawSpectrum(counts, wavelengths, t_us, time_ns=99, acquisition_id=7, max_count=MAX_COUNT)


def test_known_reflectance_is_recovered_exactly(scene):
    dark, gain, reflectance, d_ref, w_ref = scene
    np.testing.assert_array_equal(d_ref.spectrum, dark)
    out = calibrate(sample(dark + reflectance * gain), d_ref, w_ref)
    np.testing.assert_allclose(out.reflectance, reflectance, rtol=1e-12, atol=1e-12)
    assert (out.acquisition_id, out.time_ns, out.integration_time_us) == (7, 99, T_US)
    assert (out.dark_id, out.white_id) == (d_ref.reference_id, w_ref.reference_id)


def test_white_calibrates_to_one_and_dark_to_zero(scene):
    dark, gain, _, d_ref, w_ref = scene
    batch = np.stack([dark, dark + gain])
    out = calibrate(sample(batch), d_ref, w_ref)
    assert out.reflectance.shape == (2, BANDS)
    np.testing.assert_allclose(out.reflectance[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(out.reflectance[1], 1.0, rtol=1e-12)


def test_reference_carries_its_metadata(scene):
    *_, d_ref, w_ref = scene
    assert d_ref.kind is ReferenceKind.DARK and w_ref.kind is ReferenceKind.WHITE
    assert d_ref.capture_count == DEFAULT_CAPTURES == 10
    assert d_ref.integration_time_us == T_US
    assert d_ref.time_ns == 1_000 + 9  # the last capture
    assert d_ref.reference_id == "dark-1009"
    np.testing.assert_array_equal(d_ref.wavelengths_nm, WAVELENGTHS)
    with pytest.raises(dataclasses.FrozenInstanceError):
        d_ref.integration_time_us = 1  # type: ignore[misc]


def test_median_rejects_a_single_outlier_capture():
    level = np.full(BANDS, 1000.0)
    caps = captures(level)
    caps[3] = dataclasses.replace(caps[3], counts=level + 30_000.0)  # a cosmic-ray-like spike
    ref = make_reference(caps, kind=ReferenceKind.DARK, reference_id="d0")
    assert ref.reference_id == "d0"
    assert np.all(np.abs(ref.spectrum - level) <= 1.5)


@settings(max_examples=40, deadline=None)
@given(
    dark=st.floats(0.0, 5_000.0),
    gain=st.floats(1.0, 50_000.0),
    rho=st.lists(st.floats(0.0, 1.2), min_size=4, max_size=4),
)
def test_recovery_property(dark, gain, rho):
    wl = WAVELENGTHS[:4]
    d = np.full(4, dark)
    caps_d = [RawSpectrum(d, wl, T_US) for _ in range(10)]
    caps_w = [RawSpectrum(d + gain, wl, T_US) for _ in range(10)]
    d_ref = make_reference(caps_d, kind=ReferenceKind.DARK)
    w_ref = make_reference(caps_w, kind=ReferenceKind.WHITE)
    out = calibrate(RawSpectrum(d + np.array(rho) * gain, wl, T_US), d_ref, w_ref)
    np.testing.assert_allclose(out.reflectance, rho, rtol=1e-9, atol=1e-9)


# ---- refusals ---------------------------------------------------------------------------------


def test_sample_integration_time_must_match(scene):
    dark, gain, rho, d_ref, w_ref = scene
    with pytest.raises(CalibrationError, match="integrated 10000 µs.*20000 µs"):
        calibrate(sample(dark + rho * gain, t_us=10_000), d_ref, w_ref)


def test_reference_integration_times_must_match(scene):
    dark, gain, rho, d_ref, _ = scene
    w_other = make_reference(captures(dark + gain, t_us=40_000), kind=ReferenceKind.WHITE)
    with pytest.raises(CalibrationError, match="white reference"):
        calibrate(sample(dark + rho * gain), d_ref, w_other)


def test_wavelength_axis_must_match(scene):
    dark, gain, rho, d_ref, w_ref = scene
    shifted = WAVELENGTHS.copy()
    shifted[10] += 0.5
    with pytest.raises(CalibrationError, match=r"1 band\(s\): #10"):
        calibrate(sample(dark + rho * gain, wavelengths=shifted), d_ref, w_ref)
    with pytest.raises(CalibrationError, match="bands"):
        calibrate(sample((dark + rho * gain)[:128], wavelengths=WAVELENGTHS[:128]), d_ref, w_ref)


def test_white_not_above_dark_names_the_bands(scene):
    dark, gain, rho, d_ref, _ = scene
    white = dark + gain
    white[[3, 200]] = dark[[3, 200]]  # L̃ = D̃
    white[50] = dark[50] - 1.0  # L̃ < D̃
    w_bad = make_reference(captures(white), kind=ReferenceKind.WHITE)
    with pytest.raises(CalibrationError, match=r"3 band\(s\): #3 .*#50 .*#200 ") as info:
        calibrate(sample(dark + rho * gain), d_ref, w_bad)
    assert f"{WAVELENGTHS[50]:.1f} nm" in str(info.value)


def test_saturated_sample_is_refused(scene):
    dark, gain, rho, d_ref, w_ref = scene
    counts = dark + rho * gain
    counts[[17, 18]] = MAX_COUNT
    with pytest.raises(CalibrationError, match=r"saturated .* 2 band\(s\): #17 .*#18"):
        calibrate(sample(counts), d_ref, w_ref)


def test_saturated_reference_capture_is_refused():
    level = np.full(BANDS, 1000.0)
    caps = captures(level)
    hot = level.copy()
    hot[100] = MAX_COUNT
    caps[5] = dataclasses.replace(caps[5], counts=hot)
    with pytest.raises(CalibrationError, match=r"white capture 5 is saturated .*#100"):
        make_reference(caps, kind=ReferenceKind.WHITE)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_sample_is_refused(scene, bad):
    dark, gain, rho, d_ref, w_ref = scene
    counts = dark + rho * gain
    counts[42] = bad
    with pytest.raises(CalibrationError, match=r"NaN/inf .*#42"):
        calibrate(sample(counts), d_ref, w_ref)


def test_non_finite_capture_and_reference_are_refused(scene):
    dark, gain, rho, d_ref, w_ref = scene
    caps = captures(dark)
    nan_counts = dark.copy()
    nan_counts[0] = np.nan
    caps[0] = dataclasses.replace(caps[0], counts=nan_counts)
    with pytest.raises(CalibrationError, match="dark capture 0 holds NaN/inf"):
        make_reference(caps, kind=ReferenceKind.DARK)
    broken = dataclasses.replace(w_ref, spectrum=np.where(np.arange(BANDS) == 9, np.inf, w_ref.spectrum))
    with pytest.raises(CalibrationError, match=r"white reference .* NaN/inf .*#9"):
        calibrate(sample(dark + rho * gain), d_ref, broken)
    wl = WAVELENGTHS.copy()
    wl[1] = np.nan
    with pytest.raises(CalibrationError, match="wavelength axis"):
        calibrate(sample(dark + rho * gain, wavelengths=wl), d_ref, w_ref)


def test_swapped_references_are_refused(scene):
    dark, gain, rho, d_ref, w_ref = scene
    with pytest.raises(CalibrationError, match="is a white reference"):
        calibrate(sample(dark + rho * gain), w_ref, d_ref)


def test_reference_needs_enough_consistent_captures():
    level = np.full(BANDS, 1000.0)
    with pytest.raises(CalibrationError, match="at least 10 captures, got 9"):
        make_reference(captures(level)[:9], kind=ReferenceKind.DARK)
    assert make_reference(captures(level)[:3], kind=ReferenceKind.DARK, min_captures=3).capture_count == 3
    mixed = captures(level)
    mixed[4] = dataclasses.replace(mixed[4], integration_time_us=T_US + 1)
    with pytest.raises(CalibrationError, match="capture 4 integrated"):
        make_reference(mixed, kind=ReferenceKind.DARK)
    other_axis = captures(level)
    other_axis[2] = dataclasses.replace(other_axis[2], wavelengths_nm=WAVELENGTHS + 1.0)
    with pytest.raises(CalibrationError, match="capture 2 has a wavelength axis differing"):
        make_reference(other_axis, kind=ReferenceKind.DARK)

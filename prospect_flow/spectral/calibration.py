"""Dark/white references and reflectance calibration: S_cal = (S − D̃) / (L̃ − D̃)."""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from prospect_flow.errors import CalibrationError

__all__ = [
    "DEFAULT_CAPTURES",
    "CalibratedSpectrum",
    "RawSpectrum",
    "Reference",
    "ReferenceKind",
    "calibrate",
    "make_reference",
]

# paper eq. 1: references are medians over 10 captures at the sample's integration time
DEFAULT_CAPTURES = 10
# wavelength axes are equal when every band agrees to this (nm)
_WAVELENGTH_TOLERANCE_NM = 1e-6
# at most this many bands are named in an error message
_MAX_BANDS_SHOWN = 8


class ReferenceKind(enum.Enum):
    """Dark (spectrometer capped) or white (Spectralon at the viewpoint distance)."""

    DARK = "dark"
    WHITE = "white"


@dataclass(frozen=True, slots=True)
class RawSpectrum:
    """One raw capture: detector counts per band, (B,) or (..., B) for a batch."""

    counts: np.ndarray
    wavelengths_nm: np.ndarray
    integration_time_us: int
    time_ns: int = 0
    acquisition_id: int = 0
    max_count: int | None = None  # detector full scale; a band at it is saturated


@dataclass(frozen=True, slots=True)
class Reference:
    """Median of `capture_count` captures, all at one integration time."""

    spectrum: np.ndarray
    wavelengths_nm: np.ndarray
    integration_time_us: int
    capture_count: int
    time_ns: int
    kind: ReferenceKind
    reference_id: str


@dataclass(frozen=True, slots=True)
class CalibratedSpectrum:
    """Reflectance (unitless, 1 = the white reference) with the ids it was made from."""

    reflectance: np.ndarray
    wavelengths_nm: np.ndarray
    integration_time_us: int
    time_ns: int
    acquisition_id: int
    dark_id: str
    white_id: str


def make_reference(
    captures: Sequence[RawSpectrum],
    *,
    kind: ReferenceKind,
    reference_id: str | None = None,
    min_captures: int = DEFAULT_CAPTURES,
) -> Reference:
    """Reduce at least `min_captures` captures (paper: 10) to their per-band median.

    Every capture must share the integration time and wavelength axis, be finite and
    unsaturated. `time_ns` is the last capture's time; the id defaults to "<kind>-<time_ns>".
    """
    if not isinstance(kind, ReferenceKind):
        raise TypeError(f"kind must be a ReferenceKind, got {kind!r}")
    if len(captures) < max(min_captures, 1):
        raise CalibrationError(
            f"{kind.value} reference needs at least {max(min_captures, 1)} captures, got {len(captures)}"
        )
    first = captures[0]
    wavelengths = _check_axis(first.wavelengths_nm, what=f"{kind.value} capture 0")
    rows = []
    for i, capture in enumerate(captures):
        what = f"{kind.value} capture {i}"
        if capture.integration_time_us != first.integration_time_us:
            raise CalibrationError(
                f"{what} integrated {capture.integration_time_us} µs but capture 0 integrated "
                f"{first.integration_time_us} µs: capture every reference at one integration time"
            )
        _check_same_axis(capture.wavelengths_nm, wavelengths, what=what, against="capture 0")
        counts = np.asarray(capture.counts, dtype=np.float64)
        if counts.shape != wavelengths.shape:
            raise CalibrationError(
                f"{what} has counts of shape {counts.shape}, expected one spectrum of {wavelengths.shape}"
            )
        _check_finite(counts, what=what, wavelengths=wavelengths)
        _check_unsaturated(counts, capture.max_count, what=what, wavelengths=wavelengths)
        rows.append(counts)
    spectrum = np.median(np.stack(rows), axis=0)
    time_ns = max(int(c.time_ns) for c in captures)
    return Reference(
        spectrum=spectrum,
        wavelengths_nm=wavelengths,
        integration_time_us=int(first.integration_time_us),
        capture_count=len(captures),
        time_ns=time_ns,
        kind=kind,
        reference_id=reference_id if reference_id is not None else f"{kind.value}-{time_ns}",
    )


def calibrate(raw: RawSpectrum, dark: Reference, white: Reference) -> CalibratedSpectrum:
    """Paper eq. 1, S_cal = (S − D̃)/(L̃ − D̃), after refusing anything that does not fit.

    Refused with CalibrationError: references of the wrong kind, integration time or
    wavelength axis differing between sample and references, L̃ ≤ D̃ in any band, a saturated
    sample and NaN/inf anywhere. `raw.counts` may hold a batch (..., B).
    """
    for ref, kind in ((dark, ReferenceKind.DARK), (white, ReferenceKind.WHITE)):
        if ref.kind is not kind:
            raise CalibrationError(
                f"reference {ref.reference_id!r} is a {ref.kind.value} reference, "
                f"passed where the {kind.value} one belongs"
            )
        _check_axis(ref.wavelengths_nm, what=f"{kind.value} reference {ref.reference_id!r}")
        _check_finite(
            np.asarray(ref.spectrum, dtype=np.float64),
            what=f"{kind.value} reference {ref.reference_id!r}",
            wavelengths=ref.wavelengths_nm,
        )
        if raw.integration_time_us != ref.integration_time_us:
            raise CalibrationError(
                f"sample {raw.acquisition_id} integrated {raw.integration_time_us} µs but the "
                f"{kind.value} reference {ref.reference_id!r} integrated {ref.integration_time_us} µs: "
                "take references at the sample's integration time"
            )
    wavelengths = _check_axis(raw.wavelengths_nm, what=f"sample {raw.acquisition_id}")
    for ref in (dark, white):
        _check_same_axis(
            ref.wavelengths_nm,
            wavelengths,
            what=f"{ref.kind.value} reference {ref.reference_id!r}",
            against=f"sample {raw.acquisition_id}",
        )
    d = np.asarray(dark.spectrum, dtype=np.float64)
    span = np.asarray(white.spectrum, dtype=np.float64) - d
    bad = np.flatnonzero(~(span > 0))
    if bad.size:
        raise CalibrationError(
            f"white reference {white.reference_id!r} is not above dark reference {dark.reference_id!r} "
            f"in {bad.size} band(s): {_bands(bad, wavelengths)}; re-take the white reference "
            "(lamps on, Spectralon in view) or the dark one (probe capped)"
        )
    counts = np.asarray(raw.counts, dtype=np.float64)
    if counts.shape[-1:] != wavelengths.shape:
        raise CalibrationError(
            f"sample {raw.acquisition_id} has counts of shape {counts.shape}, "
            f"expected (..., {wavelengths.size}) bands"
        )
    what = f"sample {raw.acquisition_id}"
    _check_finite(counts, what=what, wavelengths=wavelengths)
    _check_unsaturated(counts, raw.max_count, what=what, wavelengths=wavelengths)
    return CalibratedSpectrum(
        reflectance=(counts - d) / span,
        wavelengths_nm=wavelengths,
        integration_time_us=int(raw.integration_time_us),
        time_ns=int(raw.time_ns),
        acquisition_id=int(raw.acquisition_id),
        dark_id=dark.reference_id,
        white_id=white.reference_id,
    )


def _check_axis(wavelengths_nm: np.ndarray, *, what: str) -> np.ndarray:
    axis = np.asarray(wavelengths_nm, dtype=np.float64)
    if axis.ndim != 1 or axis.size == 0:
        raise CalibrationError(
            f"{what} has a wavelength axis of shape {axis.shape}, expected (B,) with B ≥ 1"
        )
    if not np.all(np.isfinite(axis)):
        raise CalibrationError(
            f"{what} has NaN/inf in its wavelength axis at {np.flatnonzero(~np.isfinite(axis))}"
        )
    return axis


def _check_same_axis(wavelengths_nm: np.ndarray, expected: np.ndarray, *, what: str, against: str) -> None:
    axis = np.asarray(wavelengths_nm, dtype=np.float64)
    if axis.shape != expected.shape:
        raise CalibrationError(
            f"{what} has {axis.size} bands but {against} has {expected.size}: "
            "same spectrometer and binning needed"
        )
    off = np.flatnonzero(~(np.abs(axis - expected) <= _WAVELENGTH_TOLERANCE_NM))
    if off.size:
        raise CalibrationError(
            f"{what} has a wavelength axis differing from {against}'s in {off.size} band(s): "
            f"{_bands(off, expected)}; use references from the same spectrometer configuration"
        )


def _check_finite(values: np.ndarray, *, what: str, wavelengths: np.ndarray) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        bands = np.flatnonzero(bad.reshape(-1, values.shape[-1]).any(axis=0))
        raise CalibrationError(f"{what} holds NaN/inf in {bands.size} band(s): {_bands(bands, wavelengths)}")


def _check_unsaturated(
    counts: np.ndarray, max_count: int | None, *, what: str, wavelengths: np.ndarray
) -> None:
    if max_count is None:
        return
    hot = counts >= max_count
    if hot.any():
        bands = np.flatnonzero(hot.reshape(-1, counts.shape[-1]).any(axis=0))
        raise CalibrationError(
            f"{what} is saturated (≥ {max_count} counts) in {bands.size} band(s): "
            f"{_bands(bands, wavelengths)}; shorten the integration time and re-take the references"
        )


def _bands(indices: np.ndarray, wavelengths: np.ndarray) -> str:
    shown = ", ".join(
        f"#{i} ({wavelengths[i]:.1f} nm)" if i < wavelengths.size else f"#{i}"
        for i in indices[:_MAX_BANDS_SHOWN]
    )
    return shown + (", …" if indices.size > _MAX_BANDS_SHOWN else "")

"""Spectral building blocks of the simulated rig: wavelength axis, reflectance library, lamp, detector.

Reflectances are unitless (1 = perfect Lambertian white) on the spectrometer's wavelength axis.
The ColorChecker table is measured data (see `_COLORCHECKER_OHTA`); everything else is an
analytic model whose shape follows the mineral or material it names.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "DEFAULT_WAVELENGTH_COEFFS",
    "COLORCHECKER_NAMES",
    "MATERIALS",
    "colorchecker_reflectance",
    "detector_efficiency",
    "material_reflectance",
    "planck_radiance",
    "planck_relative",
    "relative_940",
    "wavelength_axis",
]

_H, _C, _KB = 6.62607015e-34, 2.99792458e8, 1.380649e-23
_HC_OVER_K_NM = _H * _C / _KB * 1e9  # 1.4388e7 nm·K (second radiation constant)


# λ(i) = 500 + c1·i + 5e-4·i² nm: exactly 500 nm at pixel 0 and 1100 nm at pixel 255.
DEFAULT_WAVELENGTH_COEFFS = (500.0, (600.0 - 5.0e-4 * 255.0**2) / 255.0, 5.0e-4)


def wavelength_axis(bands: int = 256, coefficients: tuple[float, ...] = DEFAULT_WAVELENGTH_COEFFS) -> np.ndarray:
    """Band centres (bands,) nm: λ(i) = Σ_k c_k i^k over pixel index i, a grating spectrometer's polynomial."""
    i = np.arange(bands, dtype=np.float64)
    return np.polynomial.polynomial.polyval(i, np.asarray(coefficients, dtype=np.float64))


def planck_radiance(wavelengths_nm: np.ndarray, temperature_k: float) -> np.ndarray:
    """Blackbody spectral radiance at `temperature_k` up to a constant: 1 / (λ⁵ (exp(hc/λkT) − 1)), λ in nm."""
    lam = np.asarray(wavelengths_nm, dtype=np.float64)
    if temperature_k <= 0:
        return np.zeros_like(lam)
    # expm1 of a huge argument overflows to inf: the radiance is then 0, which is right.
    with np.errstate(over="ignore"):
        return 1.0 / (lam**5 * np.expm1(_HC_OVER_K_NM / (lam * temperature_k)))


def planck_relative(wavelengths_nm: np.ndarray, temperature_k: float, reference_k: float) -> np.ndarray:
    """Blackbody spectral radiance at `temperature_k`, relative to its peak over the axis at `reference_k`."""
    lam = np.asarray(wavelengths_nm, dtype=np.float64)
    if temperature_k <= 0:
        return np.zeros_like(lam)
    return planck_radiance(lam, temperature_k) / float(np.max(planck_radiance(lam, reference_k)))


def detector_efficiency(wavelengths_nm: np.ndarray) -> np.ndarray:
    """Relative response (peak 1) of a silicon CMOS grating spectrometer: grating blaze × Si QE.

    Falls to ~10 % at 1100 nm where silicon turns transparent, ~80 % at 500 nm.
    """
    lam = np.asarray(wavelengths_nm, dtype=np.float64)
    return np.exp(-(((lam - 650.0) / 300.0) ** 2))


# ColorChecker Classic, N. Ohta (1997), "The Basis of Color Reproduction Engineering" (Corona-sha),
# as tabulated in colour-science (colour/characterisation/datasets/colour_checkers/sds.py,
# SDS_COLORCHECKER_N_OHTA), sampled here every 20 nm over 400-760 nm. The 770-780 nm values of that
# table fall for every patch (instrument edge) and are left out.
_OHTA_WAVELENGTHS_NM = np.arange(400.0, 761.0, 20.0)
_COLORCHECKER_OHTA: tuple[tuple[str, tuple[float, ...]], ...] = (
    ("dark skin", (.065, .064, .055, .052, .054, .061, .070, .076, .087, .115, .138, .154, .173, .204, .242,
                   .282, .334, .409, .462)),
    ("light skin", (.182, .201, .212, .240, .282, .301, .322, .292, .295, .358, .494, .550, .574, .605, .652,
                    .713, .762, .791, .801)),
    ("blue sky", (.266, .336, .335, .322, .293, .260, .225, .198, .183, .163, .150, .137, .123, .112, .105,
                  .103, .102, .104, .106)),
    ("foliage", (.050, .050, .054, .061, .067, .078, .155, .177, .137, .122, .104, .098, .097, .095, .125,
                 .247, .343, .364, .368)),
    ("blue flower", (.328, .446, .444, .421, .381, .342, .271, .211, .201, .206, .235, .243, .269, .384, .490,
                     .520, .521, .521, .517)),
    ("bluish green", (.252, .322, .353, .408, .523, .582, .569, .519, .436, .346, .260, .221, .210, .211, .233,
                      .252, .244, .260, .297)),
    ("orange", (.054, .052, .052, .052, .055, .061, .086, .170, .297, .452, .532, .566, .587, .604, .615,
                .628, .633, .638, .641)),
    ("purplish blue", (.231, .324, .373, .374, .301, .202, .137, .106, .090, .083, .087, .084, .098, .123, .120,
                       .116, .128, .162, .242)),
    ("moderate red", (.144, .138, .131, .126, .119, .103, .094, .092, .108, .157, .415, .567, .601, .607, .605,
                      .606, .599, .593, .586)),
    ("purple", (.177, .206, .168, .120, .086, .067, .058, .052, .055, .052, .059, .099, .149, .193, .248,
                .319, .388, .451, .492)),
    ("yellow green", (.060, .062, .068, .085, .135, .269, .484, .545, .513, .454, .374, .331, .320, .324, .354,
                      .379, .373, .392, .433)),
    ("orange yellow", (.065, .064, .065, .069, .092, .123, .193, .374, .512, .584, .624, .645, .662, .676, .685,
                       .696, .698, .701, .700)),
    ("blue", (.136, .208, .290, .338, .239, .120, .066, .048, .043, .040, .039, .040, .042, .043, .044,
              .048, .056, .079, .138)),
    ("green", (.058, .059, .065, .078, .113, .180, .324, .355, .281, .196, .124, .089, .080, .075, .078,
               .088, .090, .094, .110)),
    ("red", (.051, .049, .049, .048, .045, .044, .044, .045, .050, .072, .192, .486, .654, .700, .718,
             .729, .727, .727, .728)),
    ("yellow", (.053, .052, .053, .059, .121, .303, .475, .597, .660, .708, .737, .753, .768, .780, .785,
                .792, .790, .787, .782)),
    ("magenta", (.283, .359, .327, .267, .209, .163, .124, .102, .106, .141, .279, .522, .696, .766, .791,
                 .804, .807, .813, .814)),
    ("cyan", (.195, .258, .315, .391, .458, .433, .339, .228, .141, .097, .080, .073, .073, .076, .075,
              .072, .075, .100, .176)),
    ("white 9.5", (.409, .840, .883, .887, .888, .887, .887, .887, .887, .887, .887, .891, .890, .889, .888,
                   .888, .886, .884, .882)),
    ("neutral 8", (.372, .580, .587, .586, .581, .580, .581, .583, .584, .588, .588, .585, .580, .576, .572,
                   .568, .564, .560, .555)),
    ("neutral 6.5", (.289, .357, .361, .361, .357, .356, .357, .358, .359, .361, .360, .357, .353, .349, .345,
                     .341, .337, .333, .329)),
    ("neutral 5", (.183, .202, .205, .204, .202, .202, .202, .203, .203, .205, .204, .203, .200, .197, .195,
                   .192, .190, .188, .185)),
    ("neutral 3.5", (.091, .094, .095, .094, .093, .092, .093, .093, .093, .093, .092, .091, .090, .089, .087,
                     .086, .085, .085, .084)),
    ("black 2", (.035, .036, .035, .035, .034, .034, .034, .034, .033, .033, .033, .033, .033, .033, .033,
                 .032, .032, .032, .032)),
)  # fmt: skip
COLORCHECKER_NAMES: tuple[str, ...] = tuple(name for name, _ in _COLORCHECKER_OHTA)
_N_CHROMATIC = 18  # the first 18 patches are coloured; the last 6 are the neutral (carbon-black) row

# NIR continuation above 760 nm. The coloured patches' organic pigments turn transparent in the NIR and
# the bright substrate shows through, so they rise toward a plateau P = r760 + 0.6·(0.9 − r760) over ~90 nm;
# the neutral row is carbon black, flat into the NIR (P = r760). The continuation
# r(t) = P + (r760 − P)·e^(−t/w) + (s − (P − r760)/w)·t·e^(−t/w), t = λ − 760 nm, matches the table's
# value and slope s at 760 nm, so the curve is C1 there.
_NIR_PLATEAU_GAIN = 0.6
_NIR_PLATEAU_TOP = 0.9
_NIR_SCALE_NM = (90.0, 200.0)  # chromatic, neutral


def colorchecker_reflectance(wavelengths_nm: np.ndarray) -> np.ndarray:
    """(24, B) reflectance of the ColorChecker patches (row-major, dark skin … black) on the axis."""
    from scipy.interpolate import PchipInterpolator

    lam = np.asarray(wavelengths_nm, dtype=np.float64)
    out = np.empty((len(_COLORCHECKER_OHTA), lam.size))
    edge = _OHTA_WAVELENGTHS_NM[-1]
    t = np.maximum(lam - edge, 0.0)
    for k, (_, values) in enumerate(_COLORCHECKER_OHTA):
        table = np.asarray(values)
        interp = PchipInterpolator(_OHTA_WAVELENGTHS_NM, table, extrapolate=True)
        visible = interp(np.minimum(lam, edge))
        r760, slope = table[-1], float(interp.derivative()(edge))
        chromatic = k < _N_CHROMATIC
        plateau = r760 + _NIR_PLATEAU_GAIN * (_NIR_PLATEAU_TOP - r760) if chromatic else r760
        w = _NIR_SCALE_NM[0] if chromatic else _NIR_SCALE_NM[1]
        decay = np.exp(-t / w)
        nir = plateau + (r760 - plateau) * decay + (slope - (plateau - r760) / w) * t * decay
        out[k] = np.where(lam <= edge, visible, nir)
    return np.clip(out, 0.0, 1.0)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def _gauss(lam: np.ndarray, centre: float, width: float) -> np.ndarray:
    return np.exp(-0.5 * ((lam - centre) / width) ** 2)


def _gypsum(lam: np.ndarray) -> np.ndarray:
    # bright and flat; a faint hydration shoulder toward 1000 nm (the strong bands are at 1.45/1.94 µm)
    return 0.93 - 0.04 * (lam - 500.0) / 600.0 - 0.025 * _gauss(lam, 1000.0, 45.0)


def _iron_oxide(lam: np.ndarray) -> np.ndarray:
    # hematite/goethite: dark in the green, steep red edge near 580 nm, Fe3+ crystal-field band near 900 nm
    rise = 0.07 + 0.48 * _sigmoid((lam - 585.0) / 22.0)
    return rise - 0.19 * _gauss(lam, 895.0, 65.0) + 0.04 * _sigmoid((lam - 1000.0) / 40.0)


def _sandstone_buff(lam: np.ndarray) -> np.ndarray:
    # quartz arenite with some iron staining: gentle red slope, weak 900 nm band
    return 0.28 + 0.22 * _sigmoid((lam - 600.0) / 60.0) - 0.04 * _gauss(lam, 900.0, 70.0) + 0.03 * (lam - 500) / 600


def _sandstone_red(lam: np.ndarray) -> np.ndarray:
    # iron-rich bed: lower albedo, stronger red edge and 900 nm band
    return 0.14 + 0.26 * _sigmoid((lam - 590.0) / 35.0) - 0.09 * _gauss(lam, 890.0, 70.0)


MATERIALS = {
    "spectralon": lambda lam: np.full_like(lam, 0.99),
    "table": lambda lam: 0.32 + 0.10 * _sigmoid((lam - 640.0) / 80.0),  # grey-beige laminate
    "frame": lambda lam: np.full_like(lam, 0.04),  # the checker's black frame
    "cardboard": lambda lam: 0.18 + 0.45 * _sigmoid((lam - 620.0) / 70.0),
    "blue plastic": lambda lam: 0.06 + 0.05 * _gauss(lam, 480.0, 40.0) + 0.55 * _sigmoid((lam - 760.0) / 30.0),
    "grey metal": lambda lam: 0.45 + 0.05 * (lam - 500.0) / 600.0,
    "gypsum": _gypsum,
    "iron oxide": _iron_oxide,
    "sandstone buff": _sandstone_buff,
    "sandstone red": _sandstone_red,
}
"""Analytic reflectance models by name: callables of wavelength (nm) → reflectance."""


def material_reflectance(name: str, wavelengths_nm: np.ndarray) -> np.ndarray:
    """Reflectance (B,) of a named analytic material (see MATERIALS) on the axis, clipped to [0, 1]."""
    lam = np.asarray(wavelengths_nm, dtype=np.float64)
    return np.clip(MATERIALS[name](lam), 0.0, 1.0)


def relative_940(temperature_k: float, hot_k: float) -> float:
    """Filament emission at the ToF's 940 nm relative to a hot filament (0 when cold)."""
    if temperature_k <= 0:
        return 0.0
    x_hot = _HC_OVER_K_NM / (940.0 * hot_k)
    x = _HC_OVER_K_NM / (940.0 * temperature_k)
    return math.expm1(x_hot) / math.expm1(x) if x < 700 else 0.0

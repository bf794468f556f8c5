"""Spectrometer backends (implement protocols.Spectrometer): Ocean Insight through seabreeze, and a
placeholder for the Ibsen Pebble. The simulated spectrometer lives in prospect_flow.sim.

seabreeze belongs to the optional ``hardware`` extra and is imported only when a device is opened.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import ModuleType
from typing import Protocol

import numpy as np

from prospect_flow.drivers._common import Device, import_sdk, requires_open
from prospect_flow.drivers.protocols import Spectrometer
from prospect_flow.errors import ConfigError, DriverError
from prospect_flow.runtime.config import Bound

__all__ = ["BACKENDS", "IbsenPebble", "SeabreezeConfig", "SeabreezeSpectrometer", "SpectrometerNotSupportedError"]

log = logging.getLogger(__name__)


class SpectrometerNotSupportedError(DriverError):
    """A spectrometer model this package has no driver for yet."""


# --- the part of seabreeze the backend uses (seabreeze.spectrometers) --------------------------------


class SeabreezeDevice(Protocol):
    """``seabreeze.spectrometers.Spectrometer``: the methods and properties used here."""

    @property
    def serial_number(self) -> str: ...
    @property
    def model(self) -> str: ...
    @property
    def max_intensity(self) -> float: ...
    @property
    def integration_time_micros_limits(self) -> tuple[int, int]: ...
    def wavelengths(self) -> np.ndarray: ...
    def intensities(self, correct_dark_counts: bool = False, correct_nonlinearity: bool = False) -> np.ndarray: ...
    def integration_time_micros(self, integration_time_micros: int) -> None: ...
    def close(self) -> None: ...


class SeabreezeSpectrometerClass(Protocol):
    def from_serial_number(self, serial: str | None = None) -> SeabreezeDevice: ...


class SeabreezeAPI(Protocol):
    """The ``seabreeze.spectrometers`` module as used here."""

    Spectrometer: SeabreezeSpectrometerClass
    SeaBreezeError: type[Exception]


def _seabreeze() -> SeabreezeAPI:
    module: ModuleType = import_sdk("seabreeze.spectrometers", package="seabreeze", device="Ocean Insight spectrometer")
    return module  # type: ignore[return-value]


@dataclass(frozen=True, slots=True)
class SeabreezeConfig:
    """An Ocean Insight spectrometer's settings (a rig's ``[spectrometer.seabreeze]``). Errors name the
    field; a rig prefixes its section."""

    serial_number: str = ""  # empty: the first Ocean Insight device found
    integration_time_us: int = 10_000  # until a capture request asks for another
    correct_dark_counts: bool = False  # electric dark from the masked pixels; off: dark references do it
    correct_nonlinearity: bool = False
    # Ocean devices free-run: the first spectrum after an integration-time change was integrated
    # (partly) with the old setting, so it is read and thrown away.
    discard_after_change: bool = True

    def __post_init__(self) -> None:
        if self.integration_time_us <= 0:
            raise ConfigError(f"integration_time_us: must be positive, got {self.integration_time_us}")
        Bound(hi=3_600_000_000, why="one hour, the longest Ocean Insight integration").check(
            "integration_time_us", self.integration_time_us)


class SeabreezeSpectrometer(Device):
    """An Ocean Insight spectrometer (USB2000+, Flame, ...) through seabreeze; a context manager."""

    def __init__(self, config: SeabreezeConfig, *, api: SeabreezeAPI | None = None) -> None:
        self.config = config
        self._api = api if api is not None else _seabreeze()
        who = config.serial_number or "the first Ocean Insight spectrometer"
        self._name = f"spectrometer {who}"
        try:
            self._dev = self._api.Spectrometer.from_serial_number(config.serial_number or None)
        except self._api.SeaBreezeError as e:
            raise DriverError(
                f"cannot open {who}: {e}; check the USB cable and the udev rules (seabreeze_os_setup)"
            ) from e
        self._closed = False
        try:
            self._name = f"spectrometer {self._dev.model} {self._dev.serial_number}"
            wl = np.asarray(self._dev.wavelengths(), dtype=np.float64)
            if wl.ndim != 1 or wl.size == 0 or not np.all(np.isfinite(wl)) or np.any(np.diff(wl) <= 0):
                raise DriverError(f"{self._name}: wavelength calibration is not increasing and finite; recalibrate it")
            wl.setflags(write=False)
            self._wavelengths = wl
            self._max_count = float(self._dev.max_intensity)
            self._limits = tuple(int(v) for v in self._dev.integration_time_micros_limits)
            self._integration_time_us = 0
            self._set(config.integration_time_us)
        except BaseException:
            self.close()
            raise

    # --- Spectrometer ---------------------------------------------------------------------------------

    @property
    def wavelengths_nm(self) -> np.ndarray:
        return self._wavelengths

    @property
    def max_count(self) -> float:
        return self._max_count

    @property
    def integration_time_us(self) -> int:
        return self._integration_time_us

    @requires_open
    def set_integration_time_us(self, integration_time_us: int) -> None:
        self._set(integration_time_us)

    @requires_open
    def capture(self, n: int = 1) -> np.ndarray:
        """(n, B) float64 raw counts from n consecutive integrations."""
        if int(n) != n or n < 1:
            raise DriverError(f"capture needs n >= 1 integrations, got {n}")
        out = np.empty((int(n), self._wavelengths.size))
        for i in range(int(n)):
            out[i] = self._read()
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._dev.close()
        except self._api.SeaBreezeError as e:
            raise DriverError(f"{self._name}: close failed: {e}") from e

    # --- device calls ---------------------------------------------------------------------------------

    def _set(self, integration_time_us: int) -> None:
        lo, hi = self._limits
        if int(integration_time_us) != integration_time_us or not lo <= integration_time_us <= hi:
            raise DriverError(
                f"{self._name}: integration time {integration_time_us} us is outside the device's {lo}..{hi} us"
            )
        if integration_time_us == self._integration_time_us:
            return
        try:
            self._dev.integration_time_micros(int(integration_time_us))
        except self._api.SeaBreezeError as e:
            raise DriverError(f"{self._name}: setting the integration time failed: {e}") from e
        self._integration_time_us = int(integration_time_us)
        if self.config.discard_after_change:
            self._read()

    def _read(self) -> np.ndarray:
        try:
            counts = self._dev.intensities(self.config.correct_dark_counts, self.config.correct_nonlinearity)
        except self._api.SeaBreezeError as e:
            raise DriverError(f"{self._name}: reading a spectrum failed: {e}; replug the spectrometer") from e
        counts = np.asarray(counts, dtype=np.float64)
        if counts.shape != self._wavelengths.shape:
            raise DriverError(f"{self._name}: got {counts.shape} counts for {self._wavelengths.size} wavelengths")
        return counts


class IbsenPebble:
    """Placeholder for the Ibsen Pebble VIS-NIR (not supported yet): constructing it raises.

    The Pebble talks over USB through Ibsen's own SDK; a backend needs that SDK's Python binding and
    a device to test against. Until then use the ``seabreeze`` backend or the simulated rig.
    """

    def __init__(self, *args: object, **kwargs: object) -> None:
        raise SpectrometerNotSupportedError(
            "the Ibsen Pebble spectrometer is not supported yet: use spectrometer backend 'seabreeze' "
            "(Ocean Insight) or 'sim' in the rig config"
        )


BACKENDS: Mapping[str, Callable[..., Spectrometer]] = {
    "seabreeze": SeabreezeSpectrometer,
    "ibsen_pebble": IbsenPebble,  # type: ignore[dict-item]
}

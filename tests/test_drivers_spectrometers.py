"""Spectrometer backends: the protocol contract on every backend, seabreeze against a stub of its API."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest

from prospect_flow.drivers import protocols
from prospect_flow.drivers._common import MissingSDKError
from prospect_flow.drivers.spectrometers import (
    BACKENDS,
    IbsenPebble,
    SeabreezeConfig,
    SeabreezeSpectrometer,
    SpectrometerNotSupportedError,
)
from prospect_flow.errors import ConfigError, DriverError

BANDS = 256


class StubSeaBreezeError(Exception):
    pass


class StubDevice:
    """The part of seabreeze.spectrometers.Spectrometer the backend uses."""

    opened: list[StubDevice] = []

    def __init__(self, serial: str | None) -> None:
        self.requested = serial  # None: the first device found
        self.serial_number = serial or "USB2+F00001"
        self.model = "USB2000PLUS"
        self.max_intensity = 65535.0
        self.integration_time_micros_limits = (1000, 65_000_000)
        self.integration_us = 0
        self.reads = 0
        self.settings: list[int] = []
        self.fail_reads = False
        self.closed = False
        StubDevice.opened.append(self)

    @classmethod
    def from_serial_number(cls, serial: str | None = None) -> StubDevice:
        if serial == "absent":
            raise StubSeaBreezeError("No device attached with serial number 'absent'.")
        return cls(serial)

    def wavelengths(self) -> np.ndarray:
        return np.linspace(500.0, 1100.0, BANDS)

    def intensities(self, correct_dark_counts: bool = False, correct_nonlinearity: bool = False) -> np.ndarray:
        if self.fail_reads:
            raise StubSeaBreezeError("Data transfer error")
        self.reads += 1
        return np.full(BANDS, 1000.0 + self.integration_us / 1000.0 + self.reads)

    def integration_time_micros(self, integration_time_micros: int) -> None:
        self.integration_us = integration_time_micros
        self.settings.append(integration_time_micros)

    def close(self) -> None:
        self.closed = True


stub_api = types.SimpleNamespace(Spectrometer=StubDevice, SeaBreezeError=StubSeaBreezeError)


class FakeSpectrometer:
    """A minimal in-test backend: the contract is about the protocol, not about seabreeze."""

    def __init__(self) -> None:
        self._t = 1000
        self._closed = False

    wavelengths_nm = property(lambda self: np.linspace(400.0, 900.0, 64))
    max_count = property(lambda self: 4095.0)
    integration_time_us = property(lambda self: self._t)

    def set_integration_time_us(self, integration_time_us: int) -> None:
        if integration_time_us <= 0:
            raise DriverError("integration time must be positive")
        self._t = integration_time_us

    def capture(self, n: int = 1) -> np.ndarray:
        if self._closed or n < 1:
            raise DriverError("closed" if self._closed else "n >= 1")
        return np.full((n, 64), float(self._t))

    def close(self) -> None:
        self._closed = True


BACKEND_FACTORIES = {
    "seabreeze-stub": lambda: SeabreezeSpectrometer(SeabreezeConfig(integration_time_us=20_000), api=stub_api),
    "in-test-fake": FakeSpectrometer,
}


@pytest.fixture(params=sorted(BACKEND_FACTORIES))
def spectrometer(request):
    spec = BACKEND_FACTORIES[request.param]()
    yield spec
    spec.close()


def test_contract(spectrometer):
    assert isinstance(spectrometer, protocols.Spectrometer)
    wl = spectrometer.wavelengths_nm
    assert wl.dtype == np.float64 and wl.ndim == 1 and np.all(np.diff(wl) > 0)
    assert spectrometer.max_count > 0
    spectrometer.set_integration_time_us(50_000)
    assert spectrometer.integration_time_us == 50_000
    counts = spectrometer.capture(3)
    assert counts.shape == (3, wl.size) and counts.dtype == np.float64
    assert spectrometer.capture().shape == (1, wl.size)
    with pytest.raises(DriverError):
        spectrometer.capture(0)
    with pytest.raises(DriverError):
        spectrometer.set_integration_time_us(-1)
    spectrometer.close()
    spectrometer.close()
    with pytest.raises(DriverError):
        spectrometer.capture(1)


def test_seabreeze_discards_the_first_spectrum_after_a_change():
    with SeabreezeSpectrometer(SeabreezeConfig("USB2+F01234", integration_time_us=10_000), api=stub_api) as spec:
        dev = StubDevice.opened[-1]
        assert dev.serial_number == "USB2+F01234" and dev.settings == [10_000] and dev.reads == 1
        spec.set_integration_time_us(10_000)  # unchanged: nothing sent, nothing thrown away
        assert dev.settings == [10_000] and dev.reads == 1
        spec.set_integration_time_us(30_000)
        assert dev.settings == [10_000, 30_000] and dev.reads == 2
        counts = spec.capture(2)
        assert counts[:, 0].tolist() == [1033.0, 1034.0]  # consecutive integrations at 30 ms
    assert dev.closed


def test_seabreeze_errors_are_driver_errors():
    with pytest.raises(DriverError, match="outside the device's 1000..65000000 us"):
        SeabreezeSpectrometer(SeabreezeConfig(integration_time_us=10), api=stub_api)
    assert StubDevice.opened[-1].closed  # a failed open closes the device again
    with pytest.raises(DriverError, match="cannot open absent"):
        SeabreezeSpectrometer(SeabreezeConfig("absent"), api=stub_api)
    with SeabreezeSpectrometer(SeabreezeConfig(), api=stub_api) as spec:
        assert StubDevice.opened[-1].requested is None  # serial_number "": the first device found
        StubDevice.opened[-1].fail_reads = True
        with pytest.raises(DriverError, match="reading a spectrum failed: Data transfer error; replug"):
            spec.capture(1)


def test_seabreeze_imported_inside_the_driver(monkeypatch):
    monkeypatch.setitem(sys.modules, "seabreeze", None)
    monkeypatch.setitem(sys.modules, "seabreeze.spectrometers", None)
    with pytest.raises(MissingSDKError, match=r"needs seabreeze .*pip install prospect-flow\[hardware\]"):
        SeabreezeSpectrometer(SeabreezeConfig())
    # With a module of that name present, the backend uses it.
    package = types.ModuleType("seabreeze")
    module = types.ModuleType("seabreeze.spectrometers")
    module.Spectrometer, module.SeaBreezeError = StubDevice, StubSeaBreezeError
    package.spectrometers = module
    monkeypatch.setitem(sys.modules, "seabreeze", package)
    monkeypatch.setitem(sys.modules, "seabreeze.spectrometers", module)
    with SeabreezeSpectrometer(SeabreezeConfig()) as spec:
        assert spec.wavelengths_nm.shape == (BANDS,)


def test_ibsen_pebble_is_a_clear_placeholder():
    with pytest.raises(SpectrometerNotSupportedError, match="Ibsen Pebble spectrometer is not supported yet"):
        IbsenPebble()
    assert set(BACKENDS) == {"seabreeze", "ibsen_pebble"}


def test_seabreeze_config_defaults_and_checks():
    assert SeabreezeConfig() == SeabreezeConfig("", 10_000, False, False, True)  # defaults alone
    # Errors name the field; a rig prefixes its section path (tests/test_rig_config.py).
    with pytest.raises(ConfigError, match=r"^integration_time_us: must be positive, got 0"):
        SeabreezeConfig(integration_time_us=0)

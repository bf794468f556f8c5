"""The client side of an emulated rig's API socket (served by prospect_flow.sim.emulated).

The serial devices of an emulated rig (servos, ToF + lamp board) are reached through their drivers'
own ports: pseudo-terminals the emulator links where the rig config points. The others have no wire
the tests could speak, so their vendor SDKs are replaced here by stand-ins whose calls run on the
emulator's world over a local Unix socket: ``seabreeze_api`` for SeabreezeSpectrometer,
``rtde_interfaces`` for URArm, ``RemoteObject`` for a device whose backend is ``sim`` (so every
simulated device shares the emulator's one world), and the emulated operator who caps the fiber or
shows the white tile. The drivers themselves are the real ones.

Errors come back as the exception the real SDK would raise (SeaBreezeError, RuntimeError) or the
project's own (DriverError, GoalRefusedError, ...); a dead emulator is a DriverError.
"""

from __future__ import annotations

import functools
import threading
from multiprocessing.connection import Client, Connection

from prospect_flow import errors
from prospect_flow.errors import DriverError

__all__ = ["AUTHKEY", "EmulatorClient", "RemoteObject", "SeaBreezeError", "rtde_interfaces", "seabreeze_api"]

AUTHKEY = b"prospect-flow emulated rig"  # a local socket; the key keeps stray clients from speaking pickle to it
_TIMEOUT_S = 60.0  # the longest single device call (a move, ten integrations) is well under this


class SeaBreezeError(Exception):
    """What the emulated seabreeze raises (the stand-in for ``seabreeze.spectrometers.SeaBreezeError``)."""


def _rebuild(kind: str, message: str) -> Exception:
    if kind == "SeaBreezeError":
        return SeaBreezeError(message)
    if kind == "RuntimeError":
        return RuntimeError(message)
    if kind == "AttributeError":
        return AttributeError(message)
    cls = getattr(errors, kind, None)
    if isinstance(cls, type) and issubclass(cls, errors.ProspectError):
        return cls(message)
    return DriverError(f"emulator: {kind}: {message}")


class EmulatorClient:
    """One connection to the emulator at `path`; calls are serialised (thread-safe)."""

    def __init__(self, path: str) -> None:
        self.path = path
        try:
            self._conn: Connection | None = Client(path, family="AF_UNIX", authkey=AUTHKEY)
        except (FileNotFoundError, ConnectionRefusedError, OSError) as e:
            raise DriverError(f"no emulated rig at {path} ({e}): prospect scan starts it for a rig with an "
                              "[emulator] section; by hand: prospect emulate --config FILE") from e
        self._lock = threading.Lock()

    def call(self, target: str, name: str, *args: object) -> object:
        with self._lock:
            conn = self._conn
            if conn is None:
                raise DriverError(f"emulator connection {self.path} is closed")
            try:
                conn.send((target, name, args))
                if not conn.poll(_TIMEOUT_S):
                    raise DriverError(f"the emulator at {self.path} did not answer {target}.{name} within "
                                      f"{_TIMEOUT_S:g} s")
                status, value = conn.recv()
            except (EOFError, OSError) as e:
                raise DriverError(f"lost the emulator at {self.path} during {target}.{name}: {e}") from e
        if status == "ok":
            return value
        raise _rebuild(*value)

    def close(self) -> None:
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None


class RemoteObject:
    """An object on the emulator's side: its methods are called there, its properties read there."""

    def __init__(self, client: EmulatorClient, target: str) -> None:
        self._client, self._target = client, target
        self._kinds: dict[str, str] = {}

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        kind = self._kinds.get(name)
        if kind is None:
            kind = self._kinds[name] = self._client.call(self._target, "__kind__", name)  # type: ignore[assignment]
        if kind == "method":
            return functools.partial(self._client.call, self._target, name)
        return self._client.call(self._target, "__get__", name)

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _SpectrometerClass:
    def __init__(self, client: EmulatorClient) -> None:
        self._client = client

    def from_serial_number(self, serial: str | None = None) -> RemoteObject:
        self._client.call("seabreeze", "open", serial)
        return RemoteObject(self._client, "seabreeze")


class _SeabreezeModule:
    """``seabreeze.spectrometers`` as SeabreezeSpectrometer uses it."""

    SeaBreezeError = SeaBreezeError

    def __init__(self, client: EmulatorClient) -> None:
        self.Spectrometer = _SpectrometerClass(client)  # noqa: N815 - the SDK's name


def seabreeze_api(client: EmulatorClient) -> _SeabreezeModule:
    """The emulated ``seabreeze.spectrometers`` (pass as SeabreezeSpectrometer's `api`)."""
    return _SeabreezeModule(client)


def rtde_interfaces(client: EmulatorClient) -> tuple[RemoteObject, RemoteObject]:
    """The emulated (RTDEControlInterface, RTDEReceiveInterface) (URArm's `control`, `receive`)."""
    return RemoteObject(client, "rtde_control"), RemoteObject(client, "rtde_receive")

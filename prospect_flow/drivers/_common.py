"""Shared pieces of the drivers: optional SDK imports, the open/closed guard, the context-manager base."""

from __future__ import annotations

import functools
import importlib
import logging
from collections.abc import Callable
from types import ModuleType, TracebackType
from typing import Concatenate, ParamSpec, Self, TypeVar

from prospect_flow.errors import DriverError

log = logging.getLogger("prospect_flow.drivers")

HARDWARE_EXTRA = "pip install prospect-flow[hardware]"

P = ParamSpec("P")
R = TypeVar("R")
D = TypeVar("D", bound="Device")


class MissingSDKError(DriverError):
    """An optional vendor SDK is not installed; the message names the extra that installs it."""


class DeviceClosedError(DriverError):
    """A method was called on a driver after close() (or before it connected)."""


def import_sdk(module: str, *, package: str, device: str) -> ModuleType:
    """Import an optional vendor SDK, or raise MissingSDKError naming the `hardware` extra."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise MissingSDKError(
            f"the {device} backend needs {package} (module {module!r}), which is not installed: {HARDWARE_EXTRA}"
        ) from e


class Device:
    """Context-manager base: ``close()`` on exit; close errors never mask the exception being handled."""

    _closed: bool = True
    _name: str = "device"

    def close(self) -> None:  # pragma: no cover - every driver overrides
        raise NotImplementedError

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc is None:
            self.close()
            return
        try:
            self.close()
        except DriverError as close_error:
            log.error("%s: closing after %s also failed: %s", self._name, type(exc).__name__, close_error)


def requires_open(method: Callable[Concatenate[D, P], R]) -> Callable[Concatenate[D, P], R]:
    """Raise DeviceClosedError instead of touching a port that is closed."""

    @functools.wraps(method)
    def wrapper(self: D, /, *args: P.args, **kwargs: P.kwargs) -> R:
        if self._closed:
            raise DeviceClosedError(f"{self._name} is closed: open a new one (use it as a context manager)")
        return method(self, *args, **kwargs)

    return wrapper

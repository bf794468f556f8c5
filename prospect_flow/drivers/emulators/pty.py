"""A device emulated on a pseudo-terminal: the driver opens ``emulator.port`` like a USB serial device.

A background thread reads what the host writes to the pty and hands the bytes to ``on_bytes``; the
subclass answers with ``write``. ``wait_handled`` lets a test wait for the emulator to have handled a
packet or line (an event, never a sleep). ``disconnect`` closes the device side, as pulling the USB
cable does; ``reconnect`` makes a new pty and points ``link`` (a stable path, like a udev symlink) at it.
"""

from __future__ import annotations

import logging
import os
import select
import threading
import tty
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Self

log = logging.getLogger("prospect_flow.drivers.emulators")


class PtyEmulator:
    """Base of the emulators: a pty served in a daemon thread."""

    name = "emulator"

    def __init__(self, *, link: str | os.PathLike[str] | None = None) -> None:
        self._link = Path(link) if link is not None else None
        self._cond = threading.Condition()
        self._handled = 0
        self._stop = False
        self._wake_r, self._wake_w = os.pipe()
        self._master = -1
        self._slave = -1
        self._device_path = ""
        self._thread: threading.Thread | None = None
        self._open_pty()

    # --- lifecycle -------------------------------------------------------------------------

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line discipline: bytes go through untouched
        self._master, self._slave = master, slave
        self._device_path = os.ttyname(slave)
        if self._link is not None:
            if self._link.exists() and not self._link.is_symlink():
                os.close(master)
                os.close(slave)
                raise FileExistsError(f"{self.name}: {self._link} exists and is not an emulator's link (a real "
                                      "device?): not replacing it; point the port at a free path")
            self._link.parent.mkdir(parents=True, exist_ok=True)
            tmp = self._link.with_name(self._link.name + ".new")
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(self._device_path)
            tmp.replace(self._link)

    @property
    def port(self) -> str:
        """The path a driver opens: ``link`` if given, else the pty's device path."""
        return str(self._link) if self._link is not None else self._device_path

    def start(self) -> Self:
        if self._thread is None:
            self._thread = threading.Thread(target=self._serve, name=f"{self.name}-pty", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        with self._cond:
            self._stop = True
        os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._close_pty()
        for fd in (self._wake_r, self._wake_w):
            os.close(fd)
        self._wake_r = self._wake_w = -1
        if self._link is not None:
            self._link.unlink(missing_ok=True)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _close_pty(self) -> None:
        with self._cond:
            for fd in (self._master, self._slave):
                if fd >= 0:
                    os.close(fd)
            self._master = self._slave = -1
            self._cond.notify_all()

    # --- faults ------------------------------------------------------------------------------

    def disconnect(self) -> None:
        """Close the device side: the host's next read or write fails like an unplugged USB device."""
        self._close_pty()
        os.write(self._wake_w, b"x")

    def reconnect(self) -> None:
        """Plug back in: a new pty (a new device path; ``link`` follows it)."""
        with self._cond:
            if self._master >= 0:
                return
            self._open_pty()
        os.write(self._wake_w, b"x")
        self.on_reconnect()

    @property
    def connected(self) -> bool:
        return self._master >= 0

    # --- I/O -----------------------------------------------------------------------------------

    def write(self, data: bytes) -> None:
        """Send bytes to the host (dropped while disconnected)."""
        fd = self._master
        if fd < 0:
            return
        view = memoryview(data)
        while view:
            try:
                n = os.write(fd, view)
            except OSError as e:
                log.debug("%s: write failed (%s); host side gone", self.name, e)
                return
            view = view[n:]

    def _serve(self) -> None:
        while True:
            with self._cond:
                if self._stop:
                    return
                fd = self._master
            fds = [self._wake_r] + ([fd] if fd >= 0 else [])
            ready, _, _ = select.select(fds, [], [])
            if self._wake_r in ready:
                os.read(self._wake_r, 64)
                continue
            try:
                data = os.read(fd, 4096)
            except OSError:
                data = b""
            if data:
                self.on_bytes(data)

    # --- events ---------------------------------------------------------------------------------

    def mark_handled(self) -> None:
        """Called by the subclass after it handled one packet or line."""
        with self._cond:
            self._handled += 1
            self._cond.notify_all()

    @property
    def handled(self) -> int:
        """How many packets (lines) the emulator has handled so far."""
        with self._cond:
            return self._handled

    def wait_handled(self, count: int, timeout: float = 2.0) -> int:
        """Block until at least ``count`` packets have been handled; returns the count or raises TimeoutError."""
        return self.wait_for(lambda: self._handled >= count, timeout, f"{count} handled packets")

    def wait_for(self, predicate: Callable[[], bool], timeout: float = 2.0, what: str = "condition") -> int:
        """Block until ``predicate()`` (evaluated under the emulator's lock) holds."""
        with self._cond:
            if not self._cond.wait_for(predicate, timeout):
                raise TimeoutError(f"{self.name}: no {what} within {timeout} s (handled {self._handled})")
            return self._handled

    # --- subclass hooks ---------------------------------------------------------------------------

    def on_bytes(self, data: bytes) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def on_reconnect(self) -> None:
        """Called after ``reconnect``; a board would boot and greet the host here."""

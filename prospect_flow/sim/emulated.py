"""EmulatedRig: a rig's hardware emulated on one simulated world, for hardware-in-the-loop scans.

Every device node runs its real driver; what it talks to is emulated here, and every emulator's
physics is the one World (prospect_flow.sim.world) of the rig's [sim] section and the scan's seed:

    servo     dynamixel   the Protocol 2.0 chain emulator on a pty linked at [servo.dynamixel] port;
                          goals move the world's servos (backlash, load), Present Position is theirs
    tof_lamp  qtpy        the QtPy board emulator on a pty linked at [tof_lamp.qtpy] port; RANGE ray
                          casts the world's VL53L4CD (lamp interference included), LAMPS switches its lamps
    spectrometer seabreeze  a seabreeze stand-in on the API socket: the world's radiometry, integrated
    arm       ur          ur_rtde stand-ins on the API socket: moveL moves the world's arm in its time
    any       sim         the world's own device view, on the API socket
    camera    file        the file camera (nothing to emulate)

plus the operator, who caps the fiber or shows the white tile when a reference is asked for. The
world's clock is the wall clock: each emulated call first brings it up to now, and the call lasts as
long as it does on the hardware (the emulator sleeps until the wall clock has caught up), so the
drivers' own timing (polls, timeouts, warm-up sleeps) runs for real. A JSON line per goal write the
servo chain received, and per lamp switch the board received, goes to [emulator] wire_log.

    with EmulatedRig(rig, seed=0):
        ...  # device nodes open their ports and the socket as if the hardware were there

The socket and the ptys are local files: nothing listens on the network.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import socket
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from multiprocessing.connection import Client, Connection, Listener
from pathlib import Path
from typing import IO, TYPE_CHECKING

import numpy as np

from prospect_flow.drivers.emulators.dynamixel import BROADCAST_ID, Packet, ServoChainEmulator
from prospect_flow.drivers.emulators.qtpy import QtPyBoardEmulator
from prospect_flow.drivers.emulators.remote import AUTHKEY
from prospect_flow.drivers.xl330 import Instruction, Reg, Register
from prospect_flow.errors import ConfigError, DriverError, UnreachablePoseError
from prospect_flow.kinematics.rotations import Pose, matrix_to_rotvec, rotvec_to_matrix
from prospect_flow.runtime.clock import NS_PER_S, ManualClock

if TYPE_CHECKING:
    from prospect_flow.rig.config import RigConfig
    from prospect_flow.sim import SimRig
    from prospect_flow.sim.devices import ArmMove

__all__ = ["EmulatedRig"]

log = logging.getLogger(__name__)


class EmulatedRig:
    """The emulators of one rig on one world; a context manager (closing removes the ptys and socket)."""

    def __init__(self, rig: RigConfig, *, seed: int) -> None:
        em = rig.emulator
        if not em.socket:
            raise ConfigError("emulator.socket: required to emulate a rig (a path for its local API socket)")
        from prospect_flow.rig.config import sim_world

        self.sim = sim_world(rig, seed=seed, clock=ManualClock(time.time_ns()))  # the world on the wall clock
        # the contact check's first look at the scene (its mesh, every body measured: ~0.2 s) is taken
        # now, not inside the first goal write, whose status packet may wait a few ms only
        world = self.sim.world
        world.sweep().check(world.tool_pose(), world.platform_pose(), world.servo_angles())
        self._lock = threading.RLock()
        self._log: IO[str] | None = None
        self._closers: list[Callable[[], None]] = []
        self.servo_chain: WorldServoChain | None = None
        self.board: WorldQtPyBoard | None = None
        self.ports: dict[str, str] = {}
        try:
            if em.wire_log:
                Path(em.wire_log).parent.mkdir(parents=True, exist_ok=True)
                self._log = open(em.wire_log, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()
            if rig.servo.backend.value == "dynamixel":
                self.servo_chain = WorldServoChain(self, rig.servo.dynamixel.ids, link=rig.servo.dynamixel.port)
                self._closers.append(self.servo_chain.close)
                self.servo_chain.start()
                self.ports["servo"] = self.servo_chain.port
            if rig.tof_lamp.backend.value == "qtpy":
                self.board = WorldQtPyBoard(self, link=rig.tof_lamp.qtpy.port)
                self._closers.append(self.board.close)
                self.board.start()
                self.ports["tof_lamp"] = self.board.port
            control = RTDEControlOnWorld(self)
            targets = {
                "servo": self.sim.servos, "tof_lamp": self.sim.tof_lamp, "spectrometer": self.sim.spectrometer,
                "arm": self.sim.arm, "camera": CameraOnWorld(self.sim), "operator": OperatorOnWorld(self.sim),
                "seabreeze": SeabreezeOnWorld(self.sim), "rtde_control": control,
                "rtde_receive": RTDEReceiveOnWorld(control),
            }
            self.server = ApiServer(em.socket, targets, self.run)
            self._closers.append(self.server.close)
            self.ports["api"] = em.socket
        except BaseException:
            self.close()
            raise

    @property
    def world(self):
        return self.sim.world

    # --- time -----------------------------------------------------------------------------------------

    @contextlib.contextmanager
    def step(self) -> Iterator[None]:
        """One device call on the world: the clock brought up to now first; afterwards the caller waits
        until the wall clock has caught up with the time the call took on the world."""
        with self._lock:
            clock = self.sim.clock
            clock.advance_to(time.time_ns())
            yield
            ahead = clock.now_ns() - time.time_ns()
        if ahead > 0:
            time.sleep(ahead / NS_PER_S)

    def run(self, fn: Callable[[], object]) -> object:
        with self.step():
            return fn()

    @contextlib.contextmanager
    def released(self) -> Iterator[None]:
        """Inside a device call: let the other devices' calls run meanwhile, for work that only reads the
        world (an arm move's plan, checked against the scene at every 5 mm: tens of ms to seconds, more
        than a Dynamixel status packet may wait)."""
        self._lock.release()
        try:
            yield
        finally:
            self._lock.acquire()

    def wire(self, device: str, **fields: object) -> None:
        """One line of the wire log: what an emulated device received."""
        if self._log is not None:
            self._log.write(json.dumps({"device": device, "t_ns": time.time_ns(), **fields}) + "\n")
            self._log.flush()

    # --- lifecycle ------------------------------------------------------------------------------------

    def close(self) -> None:
        for close in reversed(self._closers):
            try:
                close()
            except Exception as e:  # each emulator goes, whatever the others did
                log.error("emulator: closing failed: %s", e)
        self._closers.clear()
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> EmulatedRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- serial devices -----------------------------------------------------------------------------------


def _touches(packet: Packet, reg: Register) -> bool:
    """Whether an instruction packet reads or writes `reg` (READ/WRITE/SYNC_READ/SYNC_WRITE)."""
    if len(packet.params) < 2:
        return False
    address = int.from_bytes(packet.params[0:2], "little")
    if packet.instruction == Instruction.WRITE:
        length = len(packet.params) - 2
    elif packet.instruction in (Instruction.READ, Instruction.SYNC_READ, Instruction.SYNC_WRITE):
        if len(packet.params) < 4:
            return False
        length = int.from_bytes(packet.params[2:4], "little")
    else:
        return False
    return address < reg.address + reg.size and address + length > reg.address


class WorldServoChain(ServoChainEmulator):
    """The XL330 chain whose shafts are the world's servos: Present Position and Hardware Error Status
    are read from the world before each packet that reads them; goals written (with torque on) start
    the world's servos toward them. Servo k of [servo.dynamixel] ids is the world's servo k + 1."""

    name = "servo-chain (world)"

    def __init__(self, rig: EmulatedRig, ids: tuple[int, ...], *, link: str) -> None:
        self._rig = rig
        self._ids = tuple(ids)
        self.goal_writes: list[list[int]] = []  # every goal set the servos were commanded to, in order
        super().__init__(self._ids, link=link)
        ticks = rig.run(rig.sim.servos.read_present_ticks)
        for servo, t in zip(self.servos.values(), ticks, strict=True):
            servo.ideal = False
            servo.set(Reg.PRESENT_POSITION, int(t))
            servo.set(Reg.GOAL_POSITION, int(t))

    def before_packet(self, packet: Packet) -> None:
        if packet.instruction not in (Instruction.READ, Instruction.SYNC_READ):
            return
        if _touches(packet, Reg.PRESENT_POSITION):
            ticks = self._rig.run(self._rig.sim.servos.read_present_ticks)
            for servo_id, t in zip(self._ids, ticks, strict=True):
                self.servos[servo_id].set(Reg.PRESENT_POSITION, int(t))
        if _touches(packet, Reg.HARDWARE_ERROR_STATUS):
            faults = self._rig.run(self._rig.sim.servos.read_hardware_errors)
            for servo_id, bits in zip(self._ids, faults, strict=True):
                servo = self.servos[servo_id]
                servo.table[Reg.HARDWARE_ERROR_STATUS.address] = int(bits)
                if bits:
                    servo.table[Reg.TORQUE_ENABLE.address] = 0

    def after_packet(self, packet: Packet) -> None:
        writes = packet.instruction in (Instruction.WRITE, Instruction.SYNC_WRITE)
        if not writes or not _touches(packet, Reg.GOAL_POSITION):
            return
        servos = [self.servos[i] for i in self._ids]
        if not all(s.torque for s in servos):
            return  # a limp servo does not follow its goal (the driver sets goals before torque on)
        goals = np.array([s.get(Reg.GOAL_POSITION) for s in servos], dtype=np.int64)
        self._rig.run(lambda: self._rig.sim.servos.write_goal_ticks(goals))
        if packet.instruction == Instruction.SYNC_WRITE or packet.servo_id == BROADCAST_ID:
            self.goal_writes.append(goals.tolist())
            self._rig.wire("servo", goal_ticks=goals.tolist(), raw=packet.raw.hex())


class WorldQtPyBoard(QtPyBoardEmulator):
    """The QtPy board whose three VL53L4CD range the world and whose MOSFET switches the world's lamps."""

    name = "qtpy-board (world)"

    def __init__(self, rig: EmulatedRig, *, link: str) -> None:
        self._rig = rig  # before the base class boots the board (lamps off)
        super().__init__(link=link)

    def measure(self) -> tuple[list[int], list[int]]:
        reading = self._rig.run(self._rig.sim.tof_lamp.read_ranges)
        mm = [int(np.clip(np.rint(d * 1000.0), 0, 65535)) if np.isfinite(d) else 0 for d in reading.distance_m]
        return mm, [int(s) for s in reading.status]

    def on_lamps(self, on: bool) -> None:
        self._rig.run(lambda: self._rig.sim.tof_lamp.set_lamps(on))
        self._rig.wire("tof_lamp", lamps=bool(on))


# --- API stand-ins ------------------------------------------------------------------------------------


class OperatorOnWorld:
    """The person at the rig: caps the fiber ("dark"), shows the white tile ("white"), or clears it (None)."""

    def __init__(self, sim: SimRig) -> None:
        self._sim = sim

    def place_reference(self, cover: str | None) -> None:
        self._sim.place_reference(cover)


class CameraOnWorld:
    """The world's depth camera and where it stands (its pose in the arm base frame)."""

    def __init__(self, sim: SimRig) -> None:
        self._sim = sim

    def capture(self) -> np.ndarray:
        return self._sim.camera.capture()

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        p = self._sim.camera_pose
        return p.translation.copy(), p.rotation.copy()

    def close(self) -> None:
        pass


class SeabreezeOnWorld:
    """``seabreeze.spectrometers.Spectrometer`` on the world's spectrometer (an emulated USB2000+)."""

    serial_number = "EMU00001"
    model = "USB2000PLUS"

    def __init__(self, sim: SimRig) -> None:
        self._spec, self._config = sim.spectrometer, sim.config.spectrometer

    def open(self, serial: str | None) -> None:
        if serial and serial != self.serial_number:
            raise DriverError(f"no spectrometer with serial number {serial!r} (the emulated one is "
                              f"{self.serial_number!r})")

    @property
    def max_intensity(self) -> float:
        return float(self._spec.max_count)

    @property
    def integration_time_micros_limits(self) -> tuple[int, int]:
        return self._config.min_integration_time_us, self._config.max_integration_time_us

    def wavelengths(self) -> np.ndarray:
        return np.asarray(self._spec.wavelengths_nm, dtype=np.float64)

    def intensities(self, correct_dark_counts: bool = False, correct_nonlinearity: bool = False) -> np.ndarray:
        return self._spec.capture(1)[0]

    def integration_time_micros(self, integration_time_micros: int) -> None:
        self._spec.set_integration_time_us(int(integration_time_micros))

    def close(self) -> None:
        pass


class RTDEControlOnWorld:
    """``rtde_control.RTDEControlInterface`` on the world's arm: an asynchronous moveL takes the time the
    simulated arm takes (its speed, its repeatability), stopL halts it where it is by then."""

    def __init__(self, rig: EmulatedRig) -> None:
        self._rig, self._sim = rig, rig.sim
        self._motion: tuple[int, Pose, np.ndarray, ArmMove] | None = None  # start ns, start pose, joints, move
        self.protective_stop = False

    def moveL(self, pose: list, *args: float | bool) -> bool:  # noqa: N802
        """moveL(pose, speed, acceleration, asynchronous) or the path form moveL(path, asynchronous)."""
        path = [p[:6] for p in pose] if pose and isinstance(pose[0], list | tuple) else [pose]
        asynchronous = bool(args[-1]) if args else False
        if self._motion is not None or self.protective_stop:
            return False
        try:
            with self._rig.released():  # the servos and the board keep answering while the path is checked
                move = self._sim.arm.plan_path([(np.asarray(p[:3], dtype=float), rotvec_to_matrix(p[3:]))
                                                for p in path])
        except UnreachablePoseError:
            return False
        world = self._sim.world
        self._motion = (world.clock.now_ns(), world.tool_pose(), world.arm_joints_rad, move)
        if not asynchronous:
            world.clock.advance_by(move.duration_ns)
            self.update()
        return True

    def update(self) -> None:
        """Finish the motion once its time is up."""
        if self._motion is not None and self._sim.clock.now_ns() >= self._motion[0] + self._motion[3].duration_ns:
            move = self._motion[3]
            self._motion = None
            self._sim.world.place_tool(move.pose, move.joints_rad)

    def getAsyncOperationProgress(self) -> int:  # noqa: N802
        self.update()
        return 0 if self._motion is not None else -1

    def _along(self) -> tuple[float, Pose]:
        """How far (0..1) the motion in progress has come by now, and where the tool is: on the straight
        line from its start to its end (a path's via poses are not followed in between)."""
        start_ns, start, _, move = self._motion  # type: ignore[misc]
        f = min(1.0, (self._sim.clock.now_ns() - start_ns) / max(move.duration_ns, 1))
        turn = matrix_to_rotvec(move.pose.rotation @ start.rotation.T)
        return f, Pose(start.translation + f * (move.pose.translation - start.translation),
                       rotvec_to_matrix(f * turn) @ start.rotation)

    def stopL(self, a: float = 10.0, asynchronous: bool = False) -> None:  # noqa: N802
        self.update()
        if self._motion is None:
            return
        f, here = self._along()
        _, _, q0, move = self._motion
        self._motion = None
        self._sim.world.place_tool(here, q0 + f * (move.joints_rad - q0))

    def isPoseWithinSafetyLimits(self, pose: list[float]) -> bool:  # noqa: N802
        return True  # the emulated controller has no safety planes configured

    def getInverseKinematicsHasSolution(self, x: list[float]) -> bool:  # noqa: N802
        world = self._sim.world
        result = world.arm_model.inverse(np.asarray(x[:3], dtype=float), rotvec_to_matrix(x[3:]),
                                         q0=world.arm_joints_rad)
        return bool(result.success)

    def setTcp(self, tcp_offset: list[float]) -> bool:  # noqa: N802
        raise RuntimeError("the emulated arm's TCP is the Stewart base: leave [arm.ur] tcp_offset unset")

    def triggerProtectiveStop(self) -> bool:  # noqa: N802
        self.stopL()
        self.protective_stop = True
        return True

    def stopScript(self) -> None:  # noqa: N802
        pass

    def disconnect(self) -> None:
        pass

    def tool_pose(self) -> Pose:
        """Where the tool is now (mid-motion: on the straight line, as moveL goes)."""
        self.update()
        return self._sim.world.tool_pose() if self._motion is None else self._along()[1]


class RTDEReceiveOnWorld:
    """``rtde_receive.RTDEReceiveInterface`` of the emulated controller."""

    def __init__(self, control: RTDEControlOnWorld) -> None:
        self._control = control

    def getActualTCPPose(self) -> list[float]:  # noqa: N802
        pose = self._control.tool_pose()
        return [*pose.translation.tolist(), *matrix_to_rotvec(pose.rotation).tolist()]

    def isProtectiveStopped(self) -> bool:  # noqa: N802
        return self._control.protective_stop

    def isEmergencyStopped(self) -> bool:  # noqa: N802
        return False

    def disconnect(self) -> None:
        pass


# --- the socket ---------------------------------------------------------------------------------------

_SDK_ERRORS = {"seabreeze": "SeaBreezeError", "rtde_control": "RuntimeError", "rtde_receive": "RuntimeError"}
_WORLD_DEVICES = ("servo", "tof_lamp", "spectrometer", "arm", "camera")


class ApiServer:
    """Serves `targets` on a local Unix socket: each request (target, name, args) is a method call (or
    a property read) run through `run`; one thread per connection. The world's own devices are never
    closed by a client: they belong to the emulator."""

    def __init__(self, path: str, targets: Mapping[str, object], run: Callable[[Callable[[], object]], object]) -> None:
        self.path, self._targets, self._run = path, dict(targets), run
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        if p.exists() or p.is_symlink():
            if _alive(path):
                raise ConfigError(f"emulator.socket: another emulated rig is serving {path}: stop it, or use "
                                  "another path")
            p.unlink()  # left behind by an emulator that died
        self._listener = Listener(path, family="AF_UNIX", authkey=AUTHKEY)
        os.chmod(path, 0o600)
        self._stop = False
        self._conns: list[Connection] = []
        self._thread = threading.Thread(target=self._accept, name="emulator-api", daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        while not self._stop:
            try:
                conn = self._listener.accept()
            except Exception as e:  # a client that failed the handshake (EOF, reset, wrong key), or the listener closed
                if self._stop:
                    return
                log.warning("emulator: refused a connection: %s", e)
                continue
            if self._stop:
                conn.close()
                return
            self._conns.append(conn)
            threading.Thread(target=self._serve, args=(conn,), name="emulator-client", daemon=True).start()

    def _serve(self, conn: Connection) -> None:
        while True:
            try:
                target, name, args = conn.recv()
            except (EOFError, OSError):
                return
            except Exception as e:  # not a request at all
                log.warning("emulator: dropped a malformed request: %s", e)
                return
            try:
                reply = ("ok", self._call(target, name, tuple(args)))
            except Exception as e:
                kind = _SDK_ERRORS.get(target, type(e).__name__)
                reply = ("error", (kind, str(e)))
            try:
                conn.send(reply)
            except (OSError, ValueError):
                return

    def _call(self, target: str, name: str, args: tuple) -> object:
        obj = self._targets.get(target)
        if obj is None:
            raise DriverError(f"the emulated rig has no {target!r} (it has {', '.join(self._targets)})")
        attr = args[0] if name in ("__kind__", "__get__") else name
        if not isinstance(attr, str) or attr.startswith("_") or not hasattr(obj, attr):
            raise AttributeError(f"{target} has no {attr!r}")
        if name == "__kind__":
            return "method" if callable(getattr(obj, attr)) else "value"
        if name == "__get__":
            return self._run(lambda: getattr(obj, attr))
        if name == "close" and target in _WORLD_DEVICES:
            return None
        return self._run(lambda: getattr(obj, attr)(*args))

    def close(self) -> None:
        self._stop = True
        # wakes accept() with a bare connection that never answers its challenge: accept fails and the
        # loop sees the stop (a handshaking Client would wait forever on an accept loop already gone)
        with contextlib.suppress(OSError), socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as wake:
            wake.settimeout(1.0)
            wake.connect(self.path)
        self._thread.join(timeout=5.0)
        self._listener.close()
        for conn in self._conns:
            conn.close()
        Path(self.path).unlink(missing_ok=True)


def _alive(path: str) -> bool:
    try:
        Client(path, family="AF_UNIX", authkey=AUTHKEY).close()
        return True
    except (OSError, EOFError):
        return False

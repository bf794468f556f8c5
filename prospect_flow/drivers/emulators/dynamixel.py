"""A chain of XL330-M288-T servos speaking Dynamixel Protocol 2.0, on a pseudo-terminal.

Wire format (ROBOTIS Protocol 2.0): FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAMS | CRC_L CRC_H, where
LEN counts INST..CRC after byte stuffing (FF FF FD -> FF FF FD FD in INST and PARAMS) and the CRC-16
(polynomial 0x8005, initial value 0, not reflected) covers everything before it, stuffed. A status
packet has INST 0x55 followed by an error byte. This module is its own codec, written from the
spec and independent of dynamixel_sdk, so the SDK is tested against it.
"""

from __future__ import annotations

import enum
import os
from dataclasses import dataclass, field

from prospect_flow.drivers.emulators.pty import PtyEmulator
from prospect_flow.drivers.xl330 import (
    ALERT_BIT,
    CONTROL_TABLE_SIZE,
    EEPROM_END,
    Instruction,
    OperatingMode,
    PacketError,
    Reg,
    Register,
)

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
_MAX_PACKET = 1024


def crc16(data: bytes) -> int:
    """CRC-16 of the ROBOTIS Protocol 2.0 spec: polynomial 0x8005, init 0, MSB first, no final xor."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else crc << 1
        crc &= 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Byte stuffing: an FD after FF FF gets a second FD, so the header never appears inside a packet."""
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and out[-3:-1] == b"\xff\xff":
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    return body.replace(b"\xff\xff\xfd\xfd", b"\xff\xff\xfd")


def encode_packet(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    """A complete Protocol 2.0 packet: header, id, length, stuffed instruction + params, CRC."""
    body = stuff(bytes([instruction]) + params)
    head = HEADER + bytes([servo_id]) + (len(body) + 2).to_bytes(2, "little")
    packet = head + body
    return packet + crc16(packet).to_bytes(2, "little")


def encode_status(servo_id: int, error: int, params: bytes = b"") -> bytes:
    return encode_packet(servo_id, Instruction.STATUS, bytes([error]) + params)


@dataclass(frozen=True, slots=True)
class Packet:
    """One instruction packet as the emulator received it (``raw`` exactly as on the wire)."""

    servo_id: int
    instruction: int
    params: bytes
    raw: bytes
    crc_ok: bool


def decode_stream(buffer: bytearray) -> list[Packet]:
    """Take every complete packet off the front of ``buffer``; garbage before a header is dropped."""
    packets = []
    while True:
        start = buffer.find(HEADER)
        if start < 0:
            del buffer[: max(0, len(buffer) - 3)]  # keep a possible partial header
            return packets
        del buffer[:start]
        if len(buffer) < 7:
            return packets
        length = int.from_bytes(buffer[5:7], "little")
        if length < 3 or length > _MAX_PACKET:
            del buffer[:1]
            continue
        total = 7 + length
        if len(buffer) < total:
            return packets
        raw = bytes(buffer[:total])
        del buffer[:total]
        crc_ok = crc16(raw[:-2]) == int.from_bytes(raw[-2:], "little")
        body = unstuff(raw[7:-2])
        packets.append(Packet(raw[4], body[0], body[1:], raw, crc_ok))


class _Reply(enum.Enum):
    ALWAYS = 0
    READ_ONLY = 1  # Status Return Level 1: ping and read answer
    PING_ONLY = 2  # Status Return Level 0


_DEFAULTS = bytearray(CONTROL_TABLE_SIZE)
for _r in Reg.all():
    _DEFAULTS[_r.address : _r.address + _r.size] = _r.default.to_bytes(_r.size, "little", signed=_r.default < 0)
_READ_ONLY = {a for r in Reg.all() if not r.writable for a in range(r.address, r.address + r.size)}
_VALID_MODES = {int(m) for m in OperatingMode}


@dataclass
class Servo:
    """One emulated XL330: its control table and whether it is on the bus."""

    servo_id: int
    table: bytearray = field(default_factory=lambda: bytearray(_DEFAULTS))
    online: bool = True
    reboots: int = 0
    ideal: bool = True  # the shaft is at the goal at once; False: a physics model sets Present Position

    def __post_init__(self) -> None:
        self.table[Reg.ID.address] = self.servo_id
        self.set(Reg.PRESENT_POSITION, 2048)
        self.set(Reg.GOAL_POSITION, 2048)

    def get(self, reg: Register) -> int:
        raw = self.table[reg.address : reg.address + reg.size]
        return int.from_bytes(raw, "little", signed=reg.size == 4)

    def set(self, reg: Register, value: int) -> None:
        self.table[reg.address : reg.address + reg.size] = value.to_bytes(reg.size, "little", signed=value < 0)

    @property
    def hardware_error(self) -> int:
        return self.table[Reg.HARDWARE_ERROR_STATUS.address]

    @property
    def torque(self) -> bool:
        return bool(self.table[Reg.TORQUE_ENABLE.address])

    def error_byte(self, error: PacketError = PacketError.NONE) -> int:
        return int(error) | (ALERT_BIT if self.hardware_error else 0)

    def reboot(self) -> None:
        """RAM back to factory defaults, hardware error cleared; EEPROM and the shaft position stay."""
        present = self.get(Reg.PRESENT_POSITION)
        self.table[EEPROM_END:] = _DEFAULTS[EEPROM_END:]
        self.set(Reg.PRESENT_POSITION, present)
        self.set(Reg.GOAL_POSITION, present)
        self.reboots += 1

    def write(self, address: int, data: bytes) -> PacketError:
        """Apply a write as the firmware would: refuse read-only, EEPROM with torque on, and bad values."""
        end = address + len(data)
        if not data or end > CONTROL_TABLE_SIZE:
            return PacketError.DATA_LENGTH
        if any(a in _READ_ONLY for a in range(address, end)):
            return PacketError.ACCESS
        if address < EEPROM_END and self.torque:
            return PacketError.ACCESS
        staged = bytearray(self.table)
        staged[address:end] = data
        if staged[Reg.OPERATING_MODE.address] not in _VALID_MODES:
            return PacketError.DATA_RANGE
        if staged[Reg.TORQUE_ENABLE.address] not in (0, 1):
            return PacketError.DATA_RANGE
        goal = int.from_bytes(staged[116:120], "little", signed=True)
        lo = int.from_bytes(staged[52:56], "little", signed=True)
        hi = int.from_bytes(staged[48:52], "little", signed=True)
        mode = staged[Reg.OPERATING_MODE.address]
        touches_goal = address < 120 and end > 116
        if touches_goal and mode == OperatingMode.POSITION and not lo <= goal <= hi:
            return PacketError.DATA_LIMIT
        if staged[Reg.TORQUE_ENABLE.address] and self.hardware_error:
            # Torque stays off until a reboot clears the hardware error.
            staged[Reg.TORQUE_ENABLE.address] = 0
        self.table[:] = staged
        if self.torque and self.ideal:
            # Ideal servo: the shaft reaches the goal at once (tests set present positions explicitly).
            self.set(Reg.PRESENT_POSITION, self.get(Reg.GOAL_POSITION))
        return PacketError.NONE

    def read(self, address: int, length: int) -> tuple[PacketError, bytes]:
        if length == 0 or address + length > CONTROL_TABLE_SIZE:
            return PacketError.DATA_RANGE, b""
        return PacketError.NONE, bytes(self.table[address : address + length])


class ServoChainEmulator(PtyEmulator):
    """XL330 servos on one Protocol 2.0 bus, served on a pty; faults are injected through methods.

    ``packets`` records every instruction packet received (raw bytes included); each one counts as
    handled for ``wait_handled`` after the emulator has answered it.
    """

    name = "servo-chain"

    def __init__(
        self, ids: tuple[int, ...] = (1, 2, 3, 4, 5, 6), *, link: str | os.PathLike[str] | None = None
    ) -> None:
        self.servos = {i: Servo(i) for i in ids}
        self.packets: list[Packet] = []
        self._buffer = bytearray()
        self._stalled = False
        self._corrupt_next = 0
        self._truncate_next: int | None = None
        self._truncate_count = 0
        super().__init__(link=link)

    # --- fault injection -------------------------------------------------------------------------

    def set_online(self, servo_id: int, online: bool) -> None:
        """A servo that is offline never answers (a missing servo, or a cut cable)."""
        with self._cond:
            self.servos[servo_id].online = online

    def inject_hardware_error(self, servo_id: int, bits: int) -> None:
        """Set Hardware Error Status bits: torque goes off, every status packet carries the alert bit."""
        with self._cond:
            servo = self.servos[servo_id]
            servo.table[Reg.HARDWARE_ERROR_STATUS.address] = bits
            servo.table[Reg.TORQUE_ENABLE.address] = 0

    def stall(self, stalled: bool = True) -> None:
        """The whole bus stops answering (the packets are still received and counted)."""
        with self._cond:
            self._stalled = stalled

    def corrupt_next(self, count: int = 1) -> None:
        """The next ``count`` status packets go out with a wrong CRC."""
        with self._cond:
            self._corrupt_next = count

    def truncate_next(self, n_bytes: int, count: int = 1) -> None:
        """The next ``count`` status packets are cut after ``n_bytes`` bytes."""
        with self._cond:
            self._truncate_next, self._truncate_count = n_bytes, count

    def set_present(self, servo_id: int, ticks: int) -> None:
        with self._cond:
            self.servos[servo_id].set(Reg.PRESENT_POSITION, ticks)

    def register(self, servo_id: int, reg: Register) -> int:
        with self._cond:
            return self.servos[servo_id].get(reg)

    # --- protocol ----------------------------------------------------------------------------------

    def on_bytes(self, data: bytes) -> None:
        with self._cond:
            self._buffer += data
            for packet in decode_stream(self._buffer):
                self.packets.append(packet)
                if not self._stalled:
                    if packet.crc_ok:
                        self.before_packet(packet)
                    replies = self._handle(packet)
                    if packet.crc_ok:
                        self.after_packet(packet)
                    self.write(b"".join(self._send(s) for s in replies))
                self.mark_handled()

    # --- physics hooks (subclasses: prospect_flow.sim.emulated) ------------------------------------

    def before_packet(self, packet: Packet) -> None:
        """Called (under the lock) before a well-formed packet is handled: e.g. refresh Present Position."""

    def after_packet(self, packet: Packet) -> None:
        """Called (under the lock) after a well-formed packet was applied: e.g. start the move to new goals."""

    def _send(self, status: bytes) -> bytes:
        if self._corrupt_next:
            self._corrupt_next -= 1
            status = status[:-2] + bytes([status[-2] ^ 0xFF, status[-1]])
        if self._truncate_count:
            self._truncate_count -= 1
            status = status[: self._truncate_next]
        return status

    def _reply_level(self, servo: Servo) -> _Reply:
        level = servo.table[Reg.STATUS_RETURN_LEVEL.address]
        return {0: _Reply.PING_ONLY, 1: _Reply.READ_ONLY}.get(level, _Reply.ALWAYS)

    def _handle(self, p: Packet) -> list[bytes]:
        targets = [s for s in self.servos.values() if s.online and p.servo_id in (s.servo_id, BROADCAST_ID)]
        broadcast = p.servo_id == BROADCAST_ID
        if not p.crc_ok:
            return [] if broadcast else [encode_status(s.servo_id, s.error_byte(PacketError.CRC)) for s in targets]
        if p.instruction == Instruction.SYNC_READ:
            return self._sync_read(p.params)
        if p.instruction == Instruction.SYNC_WRITE:
            self._sync_write(p.params)
            return []
        replies = []
        for servo in targets:
            reply = self._instruction(servo, p)
            # Broadcast instructions are obeyed silently, except ping, which every servo answers.
            if reply is not None and (not broadcast or p.instruction == Instruction.PING):
                replies.append(reply)
        return replies

    def _instruction(self, servo: Servo, p: Packet) -> bytes | None:
        level = self._reply_level(servo)
        if p.instruction == Instruction.PING:
            params = servo.table[0:2] + servo.table[6:7]
            return encode_status(servo.servo_id, servo.error_byte(), bytes(params))
        if p.instruction == Instruction.READ:
            if len(p.params) != 4:
                error, data = PacketError.DATA_LENGTH, b""
            else:
                address = int.from_bytes(p.params[0:2], "little")
                error, data = servo.read(address, int.from_bytes(p.params[2:4], "little"))
            if level is _Reply.PING_ONLY:
                return None
            return encode_status(servo.servo_id, servo.error_byte(error), data)
        if p.instruction == Instruction.WRITE:
            error = PacketError.DATA_LENGTH if len(p.params) < 3 else PacketError.NONE
            if not error:
                error = servo.write(int.from_bytes(p.params[0:2], "little"), p.params[2:])
            return encode_status(servo.servo_id, servo.error_byte(error)) if level is _Reply.ALWAYS else None
        if p.instruction == Instruction.REBOOT:
            # The status goes out before the servo restarts.
            reply = encode_status(servo.servo_id, servo.error_byte())
            servo.reboot()
            return reply if level is _Reply.ALWAYS else None
        return encode_status(servo.servo_id, servo.error_byte(PacketError.INSTRUCTION))

    def _sync_read(self, params: bytes) -> list[bytes]:
        if len(params) < 5:
            return []
        address = int.from_bytes(params[0:2], "little")
        length = int.from_bytes(params[2:4], "little")
        replies = []
        for servo_id in params[4:]:
            servo = self.servos.get(servo_id)
            if servo is None or not servo.online:
                continue  # a missing servo leaves a gap: the host times out waiting for it
            error, data = servo.read(address, length)
            replies.append(encode_status(servo_id, servo.error_byte(error), data))
        return replies

    def _sync_write(self, params: bytes) -> None:
        if len(params) < 4:
            return
        address = int.from_bytes(params[0:2], "little")
        length = int.from_bytes(params[2:4], "little")
        body = params[4:]
        step = 1 + length
        for i in range(0, len(body) - step + 1, step):
            servo = self.servos.get(body[i])
            if servo is not None and servo.online:
                servo.write(address, body[i + 1 : i + step])

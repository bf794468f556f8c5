"""ROBOTIS XL330-M288-T control table (Protocol 2.0), shared by the Dynamixel driver and its emulator.

Addresses, sizes and factory defaults from the XL330-M288-T e-manual. EEPROM (addr < 64) is writable
only with torque off and survives a reboot; RAM (addr >= 64) returns to its defaults on reboot.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

MODEL_NUMBER = 1200  # XL330-M288-T
TICKS_PER_REV = 4096
DEFAULT_BAUDRATE = 57600
EEPROM_END = 64  # first RAM address


class Instruction(enum.IntEnum):
    """Protocol 2.0 instruction bytes."""

    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83


class PacketError(enum.IntEnum):
    """The error field of a status packet (bit 7, ALERT, flags a hardware error and is kept apart)."""

    NONE = 0
    RESULT_FAIL = 1
    INSTRUCTION = 2
    CRC = 3
    DATA_RANGE = 4
    DATA_LENGTH = 5
    DATA_LIMIT = 6
    ACCESS = 7


ALERT_BIT = 0x80


class HardwareError(enum.IntFlag):
    """Hardware Error Status (addr 70) bits; the servo turns torque off on the bits set in Shutdown (63)."""

    INPUT_VOLTAGE = 0x01  # bit 0
    OVERHEATING = 0x04  # bit 2
    MOTOR_ENCODER = 0x08  # bit 3
    ELECTRICAL_SHOCK = 0x10  # bit 4
    OVERLOAD = 0x20  # bit 5

    @classmethod
    def describe(cls, bits: int) -> str:
        names = [f.name.lower() for f in cls if bits & f.value]
        unknown = bits & ~sum(f.value for f in cls)
        if unknown:
            names.append(f"unknown 0x{unknown:02x}")
        return ", ".join(n.replace("_", " ") for n in names) or "none"


class OperatingMode(enum.IntEnum):
    CURRENT = 0
    VELOCITY = 1
    POSITION = 3
    EXTENDED_POSITION = 4
    CURRENT_BASED_POSITION = 5
    PWM = 16


@dataclass(frozen=True, slots=True)
class Register:
    address: int
    size: int
    writable: bool
    default: int = 0

    @property
    def eeprom(self) -> bool:
        return self.address < EEPROM_END


class Reg:
    """The XL330 registers the driver and the emulator use (address, size in bytes, writable, default)."""

    MODEL_NUMBER = Register(0, 2, False, MODEL_NUMBER)
    MODEL_INFORMATION = Register(2, 4, False)
    FIRMWARE_VERSION = Register(6, 1, False, 52)
    ID = Register(7, 1, True, 1)
    BAUD_RATE = Register(8, 1, True, 1)  # 1 = 57600 bps
    RETURN_DELAY_TIME = Register(9, 1, True, 250)  # 2 µs units
    DRIVE_MODE = Register(10, 1, True, 0)
    OPERATING_MODE = Register(11, 1, True, OperatingMode.POSITION)
    SECONDARY_ID = Register(12, 1, True, 255)
    PROTOCOL_TYPE = Register(13, 1, True, 2)
    HOMING_OFFSET = Register(20, 4, True)
    MOVING_THRESHOLD = Register(24, 4, True, 10)
    TEMPERATURE_LIMIT = Register(31, 1, True, 70)
    MAX_VOLTAGE_LIMIT = Register(32, 2, True, 70)
    MIN_VOLTAGE_LIMIT = Register(34, 2, True, 35)
    PWM_LIMIT = Register(36, 2, True, 885)
    CURRENT_LIMIT = Register(38, 2, True, 1750)
    VELOCITY_LIMIT = Register(44, 4, True, 445)
    MAX_POSITION_LIMIT = Register(48, 4, True, TICKS_PER_REV - 1)
    MIN_POSITION_LIMIT = Register(52, 4, True, 0)
    STARTUP_CONFIGURATION = Register(60, 1, True, 0)
    PWM_SLOPE = Register(62, 1, True, 140)
    SHUTDOWN = Register(63, 1, True, 0x35)  # overload, electrical shock, overheating, input voltage
    TORQUE_ENABLE = Register(64, 1, True)
    LED = Register(65, 1, True)
    STATUS_RETURN_LEVEL = Register(68, 1, True, 2)
    REGISTERED_INSTRUCTION = Register(69, 1, False)
    HARDWARE_ERROR_STATUS = Register(70, 1, False)
    VELOCITY_I_GAIN = Register(76, 2, True, 1600)
    VELOCITY_P_GAIN = Register(78, 2, True, 180)
    POSITION_D_GAIN = Register(80, 2, True, 0)
    POSITION_I_GAIN = Register(82, 2, True, 0)
    POSITION_P_GAIN = Register(84, 2, True, 400)
    FEEDFORWARD_2ND_GAIN = Register(88, 2, True)
    FEEDFORWARD_1ST_GAIN = Register(90, 2, True)
    BUS_WATCHDOG = Register(98, 1, True)
    GOAL_PWM = Register(100, 2, True, 885)
    GOAL_CURRENT = Register(102, 2, True, 1750)
    GOAL_VELOCITY = Register(104, 4, True)
    PROFILE_ACCELERATION = Register(108, 4, True)
    PROFILE_VELOCITY = Register(112, 4, True)
    GOAL_POSITION = Register(116, 4, True)
    REALTIME_TICK = Register(120, 2, False)
    MOVING = Register(122, 1, False)
    MOVING_STATUS = Register(123, 1, False)
    PRESENT_PWM = Register(124, 2, False)
    PRESENT_CURRENT = Register(126, 2, False)
    PRESENT_VELOCITY = Register(128, 4, False)
    PRESENT_POSITION = Register(132, 4, False)
    VELOCITY_TRAJECTORY = Register(136, 4, False)
    POSITION_TRAJECTORY = Register(140, 4, False)
    PRESENT_INPUT_VOLTAGE = Register(144, 2, False, 50)  # 0.1 V units
    PRESENT_TEMPERATURE = Register(146, 1, False, 30)  # °C

    @classmethod
    def all(cls) -> tuple[Register, ...]:
        regs = (v for v in vars(cls).values() if isinstance(v, Register))
        return tuple(sorted(regs, key=lambda r: r.address))


CONTROL_TABLE_SIZE = Reg.PRESENT_TEMPERATURE.address + Reg.PRESENT_TEMPERATURE.size

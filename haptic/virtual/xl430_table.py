"""The XL430-W250's whole control table as the twin holds it (ROBOTIS e-manual, Protocol 2.0).

Written from the e-manual's table rather than taken from the driver's
(:mod:`haptic.drivers.dxl_registers`, which lists only what the toolkit touches), so that a
wrong address or default on either side shows up in the differential test instead of being
mirrored. Registers the driver also names are the driver's objects where they agree, so
code on both sides can pass them around; the test checks every one against the e-manual.
"""

from __future__ import annotations

from ..drivers import dxl_registers as reg
from ..drivers.dxl_registers import Register

TABLE_SIZE = 662  #: one past Indirect Data 56
EEPROM_END = 64


def _rw(name: str, address: int, size: int, default: int = 0, signed: bool = False) -> Register:
    return Register(name, address, size, signed=signed, writable=True, default=default)


def _ro(name: str, address: int, size: int, signed: bool = False) -> Register:
    return Register(name, address, size, signed=signed)


SECONDARY_ID = _rw("Secondary(Shadow) ID", 12, 1, 255)
HOMING_OFFSET = _rw("Homing Offset", 20, 4, signed=True)
MOVING_THRESHOLD = _rw("Moving Threshold", 24, 4, 10)
STARTUP_CONFIGURATION = _rw("Startup Configuration", 60, 1)
REGISTERED_INSTRUCTION = _ro("Registered Instruction", 69, 1)
VELOCITY_I_GAIN = _rw("Velocity I Gain", 76, 2, 1000)
VELOCITY_P_GAIN = _rw("Velocity P Gain", 78, 2, 100)
POSITION_D_GAIN = _rw("Position D Gain", 80, 2, 4000)
POSITION_I_GAIN = _rw("Position I Gain", 82, 2, 0)
POSITION_P_GAIN = _rw("Position P Gain", 84, 2, 640)
FEEDFORWARD_2ND_GAIN = _rw("Feedforward 2nd Gain", 88, 2)
FEEDFORWARD_1ST_GAIN = _rw("Feedforward 1st Gain", 90, 2)
GOAL_VELOCITY = _rw("Goal Velocity", 104, 4, signed=True)
PROFILE_ACCELERATION = _rw("Profile Acceleration", 108, 4)
PROFILE_VELOCITY = _rw("Profile Velocity", 112, 4)
REALTIME_TICK = _ro("Realtime Tick", 120, 2)
MOVING = _ro("Moving", 122, 1)
MOVING_STATUS = _ro("Moving Status", 123, 1)
VELOCITY_TRAJECTORY = _ro("Velocity Trajectory", 136, 4, signed=True)
POSITION_TRAJECTORY = _ro("Position Trajectory", 140, 4, signed=True)
BACKUP_READY = _ro("Backup Ready", 147, 1)

#: Indirect Address n (2 bytes each) and the Indirect Data byte it maps: 1..28, then 29..56
INDIRECT_BLOCKS = ((168, 224, 28), (578, 634, 28))
INDIRECT_TARGET_MIN, INDIRECT_TARGET_MAX = 64, 661


def _indirect() -> list[Register]:
    out = []
    n = 1
    for addr0, data0, count in INDIRECT_BLOCKS:
        for k in range(count):
            out.append(_rw(f"Indirect Address {n + k}", addr0 + 2 * k, 2, data0 + k))
        for k in range(count):
            out.append(_rw(f"Indirect Data {n + k}", data0 + k, 1))
        n += count
    return out


TABLE: tuple[Register, ...] = tuple(
    sorted(
        [
            reg.MODEL_NUMBER,
            reg.MODEL_INFORMATION,
            reg.FIRMWARE_VERSION,
            reg.ID,
            reg.BAUD_RATE,
            reg.RETURN_DELAY_TIME,
            reg.DRIVE_MODE,
            reg.OPERATING_MODE,
            SECONDARY_ID,
            reg.PROTOCOL_TYPE,
            HOMING_OFFSET,
            MOVING_THRESHOLD,
            reg.TEMPERATURE_LIMIT,
            reg.MAX_VOLTAGE_LIMIT,
            reg.MIN_VOLTAGE_LIMIT,
            reg.PWM_LIMIT,
            reg.VELOCITY_LIMIT,
            reg.MAX_POSITION_LIMIT,
            reg.MIN_POSITION_LIMIT,
            STARTUP_CONFIGURATION,
            reg.SHUTDOWN,
            reg.TORQUE_ENABLE,
            reg.LED,
            reg.STATUS_RETURN_LEVEL,
            REGISTERED_INSTRUCTION,
            reg.HARDWARE_ERROR_STATUS,
            VELOCITY_I_GAIN,
            VELOCITY_P_GAIN,
            POSITION_D_GAIN,
            POSITION_I_GAIN,
            POSITION_P_GAIN,
            FEEDFORWARD_2ND_GAIN,
            FEEDFORWARD_1ST_GAIN,
            reg.BUS_WATCHDOG,
            reg.GOAL_PWM,
            GOAL_VELOCITY,
            PROFILE_ACCELERATION,
            PROFILE_VELOCITY,
            reg.GOAL_POSITION,
            REALTIME_TICK,
            MOVING,
            MOVING_STATUS,
            reg.PRESENT_PWM,
            reg.PRESENT_LOAD,
            reg.PRESENT_VELOCITY,
            reg.PRESENT_POSITION,
            VELOCITY_TRAJECTORY,
            POSITION_TRAJECTORY,
            reg.PRESENT_INPUT_VOLTAGE,
            reg.PRESENT_TEMPERATURE,
            BACKUP_READY,
            *_indirect(),
        ],
        key=lambda r: r.address,
    )
)

#: address -> the register that starts there; every byte -> the register that covers it
BY_ADDRESS: dict[int, Register] = {r.address: r for r in TABLE}
COVER: list[Register | None] = [None] * TABLE_SIZE
for _r in TABLE:
    for _a in range(_r.address, _r.address + _r.size):
        COVER[_a] = _r
del _r, _a


def indirect_target_register(data_address: int) -> Register | None:
    """The Indirect Address register that maps the Indirect Data byte at ``data_address``."""
    for addr0, data0, count in INDIRECT_BLOCKS:
        if data0 <= data_address < data0 + count:
            return BY_ADDRESS[addr0 + 2 * (data_address - data0)]
    return None


#: Drive Mode bits
DRIVE_REVERSE = 0x01
DRIVE_TIME_BASED = 0x04

#: FACTORY RESET options: what survives
RESET_ALL, RESET_KEEP_ID, RESET_KEEP_ID_BAUD = 0xFF, 0x01, 0x02
#: the CLEAR instruction's parameters for "clear multi-turn" (the e-manual's fixed key)
CLEAR_MULTI_TURN = bytes([0x01, 0x44, 0x58, 0x4C, 0x22])

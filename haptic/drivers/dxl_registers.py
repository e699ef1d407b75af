"""The XL430-W250 control table (Protocol 2.0): every register the toolkit touches, in one place.

Addresses, sizes, signedness and units come from the ROBOTIS e-manual (XL430-W250, firmware
v38+). Both the driver and the servo emulator read this table, so an address is never a
literal in their logic.
"""

from __future__ import annotations

from dataclasses import dataclass

MODEL_NUMBER_XL430_W250 = 1060
PWM_FULL_SCALE = 885  #: Goal/Present PWM of 885 is 100 % duty cycle
DEG_PER_PULSE = 0.088  #: Present Position resolution (360 / 4096, rounded as in the e-manual)
RPM_PER_VELOCITY_UNIT = 0.229
LOAD_FULL_SCALE = 1000  #: Present Load is in 0.1 % steps, -1000..1000
VOLT_PER_UNIT = 0.1
RETURN_DELAY_S_PER_UNIT = 2e-6
BUS_WATCHDOG_S_PER_UNIT = 0.020
EEPROM_END = 64  #: addresses below this are EEPROM: writable only while torque is off
CONTROL_TABLE_SIZE = 148

OPERATING_MODE_VELOCITY = 1
OPERATING_MODE_POSITION = 3
OPERATING_MODE_EXTENDED_POSITION = 4
OPERATING_MODE_PWM = 16
OPERATING_MODES = (
    OPERATING_MODE_VELOCITY,
    OPERATING_MODE_POSITION,
    OPERATING_MODE_EXTENDED_POSITION,
    OPERATING_MODE_PWM,
)


@dataclass(frozen=True)
class Register:
    name: str
    address: int
    size: int  #: bytes, little-endian on the wire
    signed: bool = False
    writable: bool = False
    default: int = 0  #: factory value, used by the emulator
    unit: str = ""

    @property
    def eeprom(self) -> bool:
        return self.address < EEPROM_END

    def encode(self, value: int) -> bytes:
        return int(value).to_bytes(self.size, "little", signed=self.signed)

    def decode(self, raw: int | bytes) -> int:
        """Raw register bits (as the SDK's getData returns them, or bytes) -> integer value."""
        if isinstance(raw, (bytes, bytearray)):
            return int.from_bytes(raw[: self.size], "little", signed=self.signed)
        raw &= (1 << (8 * self.size)) - 1
        if self.signed and raw >= 1 << (8 * self.size - 1):
            raw -= 1 << (8 * self.size)
        return raw


MODEL_NUMBER = Register("Model Number", 0, 2, default=MODEL_NUMBER_XL430_W250)
MODEL_INFORMATION = Register("Model Information", 2, 4)
FIRMWARE_VERSION = Register("Firmware Version", 6, 1, default=46)
ID = Register("ID", 7, 1, writable=True, default=1)
BAUD_RATE = Register(
    "Baud Rate",
    8,
    1,
    writable=True,
    default=1,
    unit="0:9600 1:57600 2:115200 3:1M 4:2M 5:3M 6:4M 7:4.5M",
)
RETURN_DELAY_TIME = Register("Return Delay Time", 9, 1, writable=True, default=250, unit="2 us")
DRIVE_MODE = Register("Drive Mode", 10, 1, writable=True)
OPERATING_MODE = Register("Operating Mode", 11, 1, writable=True, default=OPERATING_MODE_POSITION)
PROTOCOL_TYPE = Register("Protocol Type", 13, 1, writable=True, default=2)
TEMPERATURE_LIMIT = Register("Temperature Limit", 31, 1, writable=True, default=72, unit="1 deg C")
MAX_VOLTAGE_LIMIT = Register("Max Voltage Limit", 32, 2, writable=True, default=140, unit="0.1 V")
MIN_VOLTAGE_LIMIT = Register("Min Voltage Limit", 34, 2, writable=True, default=60, unit="0.1 V")
PWM_LIMIT = Register("PWM Limit", 36, 2, writable=True, default=PWM_FULL_SCALE, unit="1/885")
VELOCITY_LIMIT = Register("Velocity Limit", 44, 4, writable=True, default=265, unit="0.229 rpm")
MAX_POSITION_LIMIT = Register(
    "Max Position Limit", 48, 4, writable=True, default=4095, unit="pulse"
)
MIN_POSITION_LIMIT = Register("Min Position Limit", 52, 4, writable=True, default=0, unit="pulse")
SHUTDOWN = Register("Shutdown", 63, 1, writable=True, default=0b0011_0100, unit="error bits")
TORQUE_ENABLE = Register("Torque Enable", 64, 1, writable=True)
LED = Register("LED", 65, 1, writable=True)
STATUS_RETURN_LEVEL = Register("Status Return Level", 68, 1, writable=True, default=2)
HARDWARE_ERROR_STATUS = Register("Hardware Error Status", 70, 1, unit="error bits")
BUS_WATCHDOG = Register("Bus Watchdog", 98, 1, signed=True, writable=True, unit="20 ms")
GOAL_PWM = Register(
    "Goal PWM", 100, 2, signed=True, writable=True, default=PWM_FULL_SCALE, unit="1/885"
)
GOAL_POSITION = Register("Goal Position", 116, 4, signed=True, writable=True, unit="pulse")
PRESENT_PWM = Register("Present PWM", 124, 2, signed=True, unit="1/885")
PRESENT_LOAD = Register("Present Load", 126, 2, signed=True, unit="0.1 %")
PRESENT_VELOCITY = Register("Present Velocity", 128, 4, signed=True, unit="0.229 rpm")
PRESENT_POSITION = Register("Present Position", 132, 4, signed=True, unit="0.088 deg")
PRESENT_INPUT_VOLTAGE = Register("Present Input Voltage", 144, 2, unit="0.1 V")
PRESENT_TEMPERATURE = Register("Present Temperature", 146, 1, unit="1 deg C")

REGISTERS: tuple[Register, ...] = (
    MODEL_NUMBER,
    MODEL_INFORMATION,
    FIRMWARE_VERSION,
    ID,
    BAUD_RATE,
    RETURN_DELAY_TIME,
    DRIVE_MODE,
    OPERATING_MODE,
    PROTOCOL_TYPE,
    TEMPERATURE_LIMIT,
    MAX_VOLTAGE_LIMIT,
    MIN_VOLTAGE_LIMIT,
    PWM_LIMIT,
    VELOCITY_LIMIT,
    MAX_POSITION_LIMIT,
    MIN_POSITION_LIMIT,
    SHUTDOWN,
    TORQUE_ENABLE,
    LED,
    STATUS_RETURN_LEVEL,
    HARDWARE_ERROR_STATUS,
    BUS_WATCHDOG,
    GOAL_PWM,
    GOAL_POSITION,
    PRESENT_PWM,
    PRESENT_LOAD,
    PRESENT_VELOCITY,
    PRESENT_POSITION,
    PRESENT_INPUT_VOLTAGE,
    PRESENT_TEMPERATURE,
)
BY_ADDRESS: dict[int, Register] = {r.address: r for r in REGISTERS}

#: the block one GroupSyncRead fetches per sample: Present PWM .. Present Position
SAMPLE_START = PRESENT_PWM.address
SAMPLE_LENGTH = PRESENT_POSITION.address + PRESENT_POSITION.size - SAMPLE_START  # 12 bytes

#: the block the EP's state poll reads from each servo in ONE READ: Torque Enable (64) ..
#: Bus Watchdog (98), so one transaction gives Torque Enable, Hardware Error Status (70) and
#: the Bus Watchdog, which a restart (power cycle, REBOOT) resets to 0 from what the EP armed
STATE_START = TORQUE_ENABLE.address
STATE_LENGTH = BUS_WATCHDOG.address + BUS_WATCHDOG.size - STATE_START  # 35 bytes

# Hardware Error Status bits (also the bits of the Shutdown register)
HW_INPUT_VOLTAGE = 1 << 0
HW_OVERHEATING = 1 << 2
HW_MOTOR_ENCODER = 1 << 3
HW_ELECTRICAL_SHOCK = 1 << 4
HW_OVERLOAD = 1 << 5
HARDWARE_ERROR_BITS = {
    HW_INPUT_VOLTAGE: "input voltage",
    HW_OVERHEATING: "overheating",
    HW_MOTOR_ENCODER: "motor encoder",
    HW_ELECTRICAL_SHOCK: "electrical shock",
    HW_OVERLOAD: "overload",
}

# Status packet error byte (Protocol 2.0): bit 7 is the alert flag, the low 7 bits a number
ERR_ALERT = 0x80
ERR_RESULT_FAIL = 1
ERR_INSTRUCTION = 2
ERR_CRC = 3
ERR_DATA_RANGE = 4
ERR_DATA_LENGTH = 5
ERR_DATA_LIMIT = 6
ERR_ACCESS = 7
STATUS_ERRORS = {
    ERR_RESULT_FAIL: "result fail",
    ERR_INSTRUCTION: "instruction error",
    ERR_CRC: "CRC error",
    ERR_DATA_RANGE: "data range error",
    ERR_DATA_LENGTH: "data length error",
    ERR_DATA_LIMIT: "data limit error",
    ERR_ACCESS: "access error",
}

#: Baud Rate register value -> bit/s
BAUD_RATES = {
    0: 9600,
    1: 57600,
    2: 115200,
    3: 1_000_000,
    4: 2_000_000,
    5: 3_000_000,
    6: 4_000_000,
    7: 4_500_000,
}


def hardware_error_names(bits: int) -> list[str]:
    return [name for bit, name in HARDWARE_ERROR_BITS.items() if bits & bit] or [f"0x{bits:02x}"]


def status_error_name(error: int) -> str:
    code = error & ~ERR_ALERT
    return STATUS_ERRORS.get(code, f"error 0x{code:02x}")


def deg_from_pulses(pulses: int) -> float:
    return pulses * DEG_PER_PULSE


def pulses_from_deg(deg: float) -> int:
    return int(round(deg / DEG_PER_PULSE))


def dps_from_velocity_units(units: int) -> float:
    return units * RPM_PER_VELOCITY_UNIT * 6.0


def velocity_units_from_dps(dps: float) -> int:
    return int(round(dps / (RPM_PER_VELOCITY_UNIT * 6.0)))

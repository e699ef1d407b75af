"""The XL430-W250 as the EP sees it: its identity, one sample of both fingers, its faults.

The registers themselves (addresses, sizes, units) are :mod:`.dxl_registers`, the one
table; this module turns what they hold into the driver's values and messages.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass

import numpy as np

from ..errors import ServoError, ServoHardwareError, ServoWatchdogError
from . import dxl_registers as reg

#: Present PWM (124, int16), Load (126, int16), Velocity (128, int32), Position (132, int32)
_SAMPLE = struct.Struct("<hhii")
assert _SAMPLE.size == reg.SAMPLE_LENGTH and reg.PRESENT_POSITION.address - reg.SAMPLE_START == 8
_PWM_LOAD = struct.Struct("<hh")
_PWM, _LOAD = 1 / reg.PWM_FULL_SCALE, 1 / reg.LOAD_FULL_SCALE
_DPS, _DEG = reg.RPM_PER_VELOCITY_UNIT * 6.0, reg.DEG_PER_PULSE

#: Bus Watchdog armed for the EP, in its units of 20 ms: 5 = 100 ms. The EP sends an
#: instruction every 10 ms control step and the longest legitimate gap between two is one
#: sync-read reply timeout before its retry (the SDK's ~34 ms), so 100 ms is ten missed
#: steps and never a normal loop; a finger at the EP's top PWM moves only a few degrees in
#: 100 ms, and a SIGKILLed host leaves the servos stopped well inside half a second.
EP_BUS_WATCHDOG = 5
assert EP_BUS_WATCHDOG * reg.BUS_WATCHDOG_S_PER_UNIT <= 0.1
#: how long a servo may take to answer again after REBOOT
REBOOT_WAIT_S = 2.0


@dataclass(frozen=True)
class ServoInfo:
    servo_id: int
    model_number: int
    firmware_version: int
    input_voltage_v: float
    temperature_c: float
    hardware_error_status: int


@dataclass(frozen=True)
class ServoSample:
    t_s: float  #: time.monotonic() half-way through the sync read
    position_deg: np.ndarray  #: (2,) left, right; zero offsets applied
    pwm_frac: np.ndarray  #: (2,) Present PWM / 885
    load_frac: np.ndarray  #: (2,) Present Load / 1000
    velocity_dps: np.ndarray | None = None  #: (2,) Present Velocity in deg/s


def decode_sample(d0, d1, zero: tuple[float, float], t_s: float) -> ServoSample:
    """Both servos' 12 bytes of Present PWM, Load, Velocity, Position (signed) as a sample."""
    # one unpack per servo, plain floats, then four small arrays: a third of the time of
    # one (2, 4) array's maths
    p0, l0, v0, x0 = _SAMPLE.unpack(bytes(d0))
    p1, l1, v1, x1 = _SAMPLE.unpack(bytes(d1))
    z0, z1 = zero
    return ServoSample(
        t_s=t_s,
        position_deg=np.array((x0 * _DEG - z0, x1 * _DEG - z1)),
        pwm_frac=np.array((p0 * _PWM, p1 * _PWM)),
        load_frac=np.array((l0 * _LOAD, l1 * _LOAD)),
        velocity_dps=np.array((v0 * _DPS, v1 * _DPS)),
    )


def implausible(ids, samples, log: logging.Logger, where: str) -> int | None:
    """The servo whose sample no XL430 reports (Present PWM beyond +-885, Load beyond
    +-1000), or None: a packet whose CRC-16 holds by chance is noise all the same."""
    for servo_id, d in zip(ids, samples, strict=True):
        pwm, load = _PWM_LOAD.unpack_from(bytes(d))
        if abs(pwm) > reg.PWM_FULL_SCALE or abs(load) > reg.LOAD_FULL_SCALE:
            log.info("%s: servo %d sent an impossible sample", where, servo_id)
            return servo_id
    return None


def wrong_model_error(servo_id: int, model: int, where: str) -> ServoError:
    """Another Dynamixel than an XL430-W250 answered on a finger's id."""
    return ServoError(
        f"servo {servo_id} on {where} is model number {model}, not an XL430-W250 "
        f"({reg.MODEL_NUMBER_XL430_W250})",
        port=where,
        servo_id=servo_id,
        hint="check servos.left_id / right_id: another Dynamixel answers on that id",
    )


def watchdog_error(servo_id: int, where: str) -> ServoWatchdogError:
    """The servo stopped on its own (its Bus Watchdog tripped) and refuses goals."""
    ms = EP_BUS_WATCHDOG * reg.BUS_WATCHDOG_S_PER_UNIT * 1e3
    return ServoWatchdogError(
        f"servo {servo_id} on {where} stopped itself: its Bus Watchdog saw no "
        f"instruction for more than {ms:.0f} ms; torque is off",
        port=where,
        servo_id=servo_id,
        hint="the computer stalled or the bus dropped out; close other heavy programs and record again",
    )


def hardware_error(bad: list[tuple[int, int]], where: str) -> ServoHardwareError:
    """(servo id, Hardware Error Status) of each faulty servo, after torque off and REBOOT."""
    servo_id, bits = bad[0]
    names = ", ".join(reg.hardware_error_names(bits))
    hint = {
        reg.HW_OVERLOAD: "the finger was blocked or squeezed too hard: lower ep.pwm_max or check the mechanism",
        reg.HW_OVERHEATING: "let the servo cool down",
        reg.HW_INPUT_VOLTAGE: "check the supply voltage (XL430-W250: 6.5 to 12 V)",
    }.get(bits & -bits, "check the servo, its wiring and its supply")
    others = "".join(f"; servo {i}: {', '.join(reg.hardware_error_names(b))}" for i, b in bad[1:])
    return ServoHardwareError(
        f"servo {servo_id} on {where} reported a hardware error: {names} (0x{bits:02x}){others}; "
        "torque is off and the servo was rebooted",
        status=bits,
        port=where,
        servo_id=servo_id,
        hint=hint,
    )

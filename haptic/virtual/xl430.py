"""One virtual XL430-W250: its control table and the firmware's rules for reading and writing it.

The table is the e-manual's whole table (:mod:`.xl430_table`): EEPROM below address 64,
writable only while torque is off; RAM above, reset on power-on and REBOOT; the indirect
addresses and data; the goal values' ranges (Goal PWM within the PWM Limit, Goal Velocity
within the Velocity Limit, Goal Position within the position limits in position mode).
Present values come from the plant. In PWM mode Goal PWM drives the plant as written; in
velocity, position and extended position modes the servo's own controllers
(:mod:`.xl430_motion`) compute the PWM at every :meth:`Xl430.step`.

The position frame: the plant's shaft angle in pulses, negated with Drive Mode's reverse
bit, less a whole number of turns (so that position mode starts within one turn and CLEAR
brings it back there), plus the Homing Offset.
"""

from __future__ import annotations

import math
import time

from ..drivers import dxl_registers as reg
from ..drivers.dxl_registers import Register
from . import xl430_motion as motion
from . import xl430_table as tbl
from .plant import Plant

#: position mode's goal range; extended position mode's is +-256 turns
POSITION_MODE_RANGE = (0, 4095)
EXTENDED_RANGE = 1_048_575
#: within this many pulses of the goal once the profile is done: In-Position (Moving Status)
IN_POSITION_PULSES = 20

_POSITION_MODES = (reg.OPERATING_MODE_POSITION, reg.OPERATING_MODE_EXTENDED_POSITION)
#: writes that change what the controllers do
_MOTION_REGS = {
    reg.TORQUE_ENABLE,
    reg.GOAL_PWM,
    reg.OPERATING_MODE,
    reg.GOAL_POSITION,
    tbl.GOAL_VELOCITY,
    reg.DRIVE_MODE,
    tbl.HOMING_OFFSET,
}


# The servo's own conversions, written from the XL430 e-manual rather than taken from the
# driver (haptic.drivers.dxl_registers), so that a conversion bug in the driver fails the
# tests instead of being mirrored here: Present Position in pulses of 0.088 deg, Present
# Velocity in units of 0.229 rpm (= 1.374 deg/s).
def _position_pulses(angle_deg: float) -> int:
    return int(round(angle_deg / 0.088))


def _velocity_units(velocity_dps: float) -> int:
    return int(round(velocity_dps / (0.229 * 360.0 / 60.0)))


class Xl430:
    """One servo: its control table and the firmware's rules for reading and writing it."""

    def __init__(self, servo_id: int, finger: int, plant: Plant, *, clock=time.monotonic) -> None:
        self.finger = finger
        self.plant = plant
        self._clock = clock
        self._t0 = clock()
        self.mem = bytearray(tbl.TABLE_SIZE)
        self._turns = 0  #: whole turns (pulses) taken off the plant's angle
        self._traj = motion.Trajectory()
        self._vloop = motion.VelocityLoop()
        self._profile = motion.Profile(None, None)
        self._last_step: float | None = None
        self._pending: tuple[int, bytes] | None = None  #: REG WRITE waiting for ACTION
        #: answers at any line speed until its Baud Rate is written (see ServoBusEmulator)
        self.strict_baud = False
        self._power_on()
        self.set(reg.ID, servo_id)

    # -- table access ------------------------------------------------------------------
    def get(self, r: Register) -> int:
        return r.decode(bytes(self.mem[r.address : r.address + r.size]))

    def set(self, r: Register, value: int) -> None:
        self.mem[r.address : r.address + r.size] = r.encode(value)

    @property
    def servo_id(self) -> int:
        return self.mem[reg.ID.address]

    @property
    def baudrate(self) -> int:
        return reg.BAUD_RATES.get(self.mem[reg.BAUD_RATE.address], 0)

    @property
    def torque_on(self) -> bool:
        return self.mem[reg.TORQUE_ENABLE.address] == 1

    @property
    def hardware_error(self) -> int:
        return self.mem[reg.HARDWARE_ERROR_STATUS.address]

    @property
    def return_delay_s(self) -> float:
        return self.mem[reg.RETURN_DELAY_TIME.address] * reg.RETURN_DELAY_S_PER_UNIT

    @property
    def mode(self) -> int:
        return self.mem[reg.OPERATING_MODE.address]

    def _power_on(self) -> None:
        """RAM back to its power-on values; EEPROM is kept (also what REBOOT does)."""
        eeprom = bytes(self.mem[: tbl.EEPROM_END])
        first = not any(eeprom)
        self.mem[:] = bytes(tbl.TABLE_SIZE)
        for r in tbl.TABLE:
            if r.default and (first or not r.eeprom):
                self.set(r, r.default)
        if not first:
            self.mem[: tbl.EEPROM_END] = eeprom
        self.set(reg.GOAL_PWM, self.get(reg.PWM_LIMIT))
        self._pending = None
        self._turns = 0
        self._enter_mode()
        self._refresh_present()
        # the servo holds where it is when torque goes on: its goal starts at its position
        self.set(reg.GOAL_POSITION, self.get(reg.PRESENT_POSITION))
        self._drive()

    def reboot(self) -> None:
        self._power_on()

    def factory_reset(self, option: int) -> None:
        """Every EEPROM value back to the factory's (ID and baud kept as ``option`` says),
        then a power-on."""
        keep = {}
        if option in (tbl.RESET_KEEP_ID, tbl.RESET_KEEP_ID_BAUD):
            keep[reg.ID] = self.get(reg.ID)
        if option == tbl.RESET_KEEP_ID_BAUD:
            keep[reg.BAUD_RATE] = self.get(reg.BAUD_RATE)
        model = self.get(reg.MODEL_NUMBER)  # what the servo is, not a setting
        firmware = self.get(reg.FIRMWARE_VERSION)
        self.mem[: tbl.EEPROM_END] = bytes(tbl.EEPROM_END)
        self._power_on()
        self.set(reg.MODEL_NUMBER, model)
        self.set(reg.FIRMWARE_VERSION, firmware)
        for r, v in keep.items():
            self.set(r, v)
        if reg.BAUD_RATE not in keep:
            self.strict_baud = True

    def status_error(self) -> int:
        """The alert bit every status packet carries while a hardware error is latched."""
        return reg.ERR_ALERT if self.hardware_error else 0

    @property
    def watchdog_tripped(self) -> bool:
        return self.get(reg.BUS_WATCHDOG) == -1

    # -- position frame and controllers ------------------------------------------------
    def _raw_pulses(self, position_deg: float) -> int:
        p = _position_pulses(position_deg)
        return -p if self.mem[reg.DRIVE_MODE.address] & tbl.DRIVE_REVERSE else p

    def _plant_position(self) -> int:
        st = self.plant.servo_state(self.finger)
        return self._raw_pulses(st.position_deg) - self._turns + self.get(tbl.HOMING_OFFSET)

    def _enter_mode(self) -> None:
        """Position mode starts within one turn (e-manual: Present Position is reset to an
        absolute value within one rotation when the mode becomes position control)."""
        if self.mode == reg.OPERATING_MODE_POSITION:
            p = self._plant_position()
            if not POSITION_MODE_RANGE[0] <= p <= POSITION_MODE_RANGE[1]:
                self._turns += 4096 * math.floor(p / 4096)
        self._vloop.reset()

    def clear_multi_turn(self) -> int:
        """CLEAR: back within one turn; refused (result fail) while the servo moves."""
        self._refresh_present()
        if self.mem[tbl.MOVING.address]:
            return reg.ERR_RESULT_FAIL
        p = self._plant_position()
        self._turns += 4096 * math.floor(p / 4096)
        self._refresh_present()
        here = self.get(reg.PRESENT_POSITION)
        self.set(reg.GOAL_POSITION, here)
        self._traj.reset(here)
        return 0

    def _drive(self) -> None:
        """Apply what the goals say now: PWM mode as written; other modes via :meth:`step`."""
        on = self.torque_on
        pwm = 0.0
        if on and not self.watchdog_tripped:
            if self.mode == reg.OPERATING_MODE_PWM:
                pwm = self.get(reg.GOAL_PWM) / reg.PWM_FULL_SCALE
            else:
                pwm = self._control(self._clock())
        if self.mem[reg.DRIVE_MODE.address] & tbl.DRIVE_REVERSE:
            pwm = -pwm  # the servo's positive direction is the shaft's negative one
        self.plant.command(self.finger, pwm, on)

    def _control(self, now: float) -> float:
        last, self._last_step = self._last_step, now
        dt = 0.0 if last is None else max(0.0, now - last)
        self._refresh_present()
        present = self.get(reg.PRESENT_POSITION)
        limit = self.get(reg.PWM_LIMIT)
        if self.mode == reg.OPERATING_MODE_VELOCITY:
            goal = self.get(tbl.GOAL_VELOCITY) * motion.PULSES_PER_S_PER_VELOCITY_UNIT
            acc = self.get(tbl.PROFILE_ACCELERATION)
            self._traj.ramp_velocity(
                goal, acc * motion.PULSES_PER_S2_PER_ACCEL_UNIT if acc else None, dt
            )
            measured = self.get(reg.PRESENT_VELOCITY) * motion.PULSES_PER_S_PER_VELOCITY_UNIT
            return self._vloop.pwm(
                self._traj.velocity,
                measured,
                self.get(tbl.VELOCITY_P_GAIN),
                self.get(tbl.VELOCITY_I_GAIN),
                dt,
                limit,
            )
        self._traj.step_to(self.get(reg.GOAL_POSITION), self._profile, dt)
        velocity = self.get(reg.PRESENT_VELOCITY) * motion.PULSES_PER_S_PER_VELOCITY_UNIT
        gains = (self.get(tbl.POSITION_P_GAIN), self.get(tbl.POSITION_D_GAIN))
        return motion.position_pwm(self._traj, present, velocity, gains, dt, limit)

    def step(self) -> None:
        """One firmware tick of the controllers (non-PWM modes, torque on); a servo at rest
        or in PWM mode has nothing to compute, and its present values are read on demand."""
        if self.torque_on and self.mode != reg.OPERATING_MODE_PWM:
            self._drive()

    def _new_profile(self) -> None:
        pv, pa = self.get(tbl.PROFILE_VELOCITY), self.get(tbl.PROFILE_ACCELERATION)
        if self.mem[reg.DRIVE_MODE.address] & tbl.DRIVE_TIME_BASED:
            dist = self.get(reg.GOAL_POSITION) - self._traj.position
            self._profile = motion.time_profile(pv, pa, dist)
        else:
            self._profile = motion.velocity_profile(pv, pa, self.get(reg.VELOCITY_LIMIT))

    def _refresh_present(self) -> None:
        st = self.plant.servo_state(self.finger)
        rev = -1 if self.mem[reg.DRIVE_MODE.address] & tbl.DRIVE_REVERSE else 1
        pos = self._raw_pulses(st.position_deg) - self._turns + self.get(tbl.HOMING_OFFSET)
        vel = rev * _velocity_units(st.velocity_dps)
        self.set(reg.PRESENT_POSITION, pos)
        self.set(reg.PRESENT_VELOCITY, vel)
        self.set(reg.PRESENT_PWM, rev * int(round(st.pwm_frac * reg.PWM_FULL_SCALE)))
        self.set(reg.PRESENT_LOAD, rev * int(round(st.load_frac * reg.LOAD_FULL_SCALE)))
        self.set(reg.PRESENT_INPUT_VOLTAGE, int(round(st.input_voltage_v / reg.VOLT_PER_UNIT)))
        self.set(reg.PRESENT_TEMPERATURE, int(round(st.temperature_c)))
        self.set(tbl.REALTIME_TICK, int((self._clock() - self._t0) * 1000) % 32768)
        self._moving_flags(pos, vel)
        if st.overload and self.torque_on:
            self.trip(reg.HW_OVERLOAD)

    def _moving_flags(self, pos: int, vel: int) -> None:
        positional = self.mode in _POSITION_MODES and self.torque_on
        busy = self.torque_on and self._traj.busy
        moving = busy or abs(vel) > self.get(tbl.MOVING_THRESHOLD)
        status = (self._profile.kind << 4) if positional else 0
        if busy:
            status |= 0x02
        if positional and not busy:
            if abs(self.get(reg.GOAL_POSITION) - pos) <= IN_POSITION_PULSES:
                status |= 0x01
            else:
                status |= 0x08  # following error: the profile is done, the shaft is not
        self.mem[tbl.MOVING.address] = int(moving)
        self.mem[tbl.MOVING_STATUS.address] = status
        self.set(
            tbl.VELOCITY_TRAJECTORY,
            int(round(self._traj.velocity / motion.PULSES_PER_S_PER_VELOCITY_UNIT)),
        )
        self.set(tbl.POSITION_TRAJECTORY, int(round(self._traj.position)))

    def trip(self, bits: int) -> None:
        """Latch hardware error bits; those in the Shutdown mask turn the torque off."""
        self.mem[reg.HARDWARE_ERROR_STATUS.address] |= bits
        if bits & self.mem[reg.SHUTDOWN.address]:
            self.set(reg.TORQUE_ENABLE, 0)
            self._drive()

    # -- instructions ------------------------------------------------------------------
    def read(self, address: int, length: int) -> tuple[int, bytes]:
        if address < 0 or length < 1 or address + length > tbl.TABLE_SIZE:
            return reg.ERR_ACCESS, b""
        self._refresh_present()
        out = bytearray(self.mem[address : address + length])
        for i in range(length):
            target = self._indirect_target(address + i)
            if target is not None:
                out[i] = self.mem[target]
        return 0, bytes(out)

    def _indirect_target(self, address: int) -> int | None:
        r = tbl.indirect_target_register(address)
        return None if r is None else self.get(r)

    def write(self, address: int, data: bytes) -> int:
        """Apply a WRITE; the status error number (0: done). Nothing is written on error."""
        end = address + len(data)
        if not data or address < 0 or end > tbl.TABLE_SIZE:
            return reg.ERR_ACCESS
        # indirect data bytes stand for the bytes they map: split into runs of real addresses
        runs: list[tuple[int, bytearray]] = []
        for i, b in enumerate(data):
            a = self._indirect_target(address + i)
            a = address + i if a is None else a
            if runs and runs[-1][0] + len(runs[-1][1]) == a:
                runs[-1][1].append(b)
            else:
                runs.append((a, bytearray([b])))
        for a, chunk in runs:
            err = self._write_direct(a, bytes(chunk), apply=False)
            if err:
                return err
        for a, chunk in runs:
            self._write_direct(a, bytes(chunk), apply=True)
        return 0

    def _write_direct(self, address: int, data: bytes, *, apply: bool) -> int:
        end = address + len(data)
        if end > tbl.TABLE_SIZE:
            return reg.ERR_ACCESS
        touched = list(dict.fromkeys(r for r in tbl.COVER[address:end] if r is not None))
        for r in touched:
            if r.address < address or r.address + r.size > end:
                return reg.ERR_DATA_LENGTH
            if not r.writable:
                return reg.ERR_ACCESS
            if r.eeprom and self.torque_on:
                return reg.ERR_ACCESS
        values = {
            r: r.decode(data[r.address - address : r.address - address + r.size]) for r in touched
        }
        for r, v in values.items():
            err = self._check(r, v, values)
            if err:
                return err
        if not apply:
            return 0
        was_on = self.torque_on
        self.mem[address:end] = data
        if reg.BAUD_RATE in values:
            self.strict_baud = True
        if reg.OPERATING_MODE in values:
            # the firmware resets Goal PWM to the PWM Limit whenever the mode is written
            self.set(reg.GOAL_PWM, self.get(reg.PWM_LIMIT))
            self._enter_mode()
        if reg.TORQUE_ENABLE in values and self.torque_on and not was_on:
            self._refresh_present()
            self._traj.reset(self.get(reg.PRESENT_POSITION))
            self._vloop.reset()
            self._last_step = None
            self._new_profile()
        if reg.GOAL_POSITION in values or tbl.PROFILE_VELOCITY in values:
            self._new_profile()
        if _MOTION_REGS.intersection(values):
            self._drive()
        return 0

    def _check(self, r: Register, v: int, values: dict) -> int:
        if r is reg.TORQUE_ENABLE:
            if v not in (0, 1):
                return reg.ERR_DATA_RANGE
            if v == 1 and self.hardware_error & self.mem[reg.SHUTDOWN.address]:
                return reg.ERR_RESULT_FAIL  # shut down: only a REBOOT brings the torque back
        elif r is reg.OPERATING_MODE and v not in reg.OPERATING_MODES:
            return reg.ERR_DATA_RANGE
        elif r is reg.PWM_LIMIT and not 0 <= v <= reg.PWM_FULL_SCALE:
            return reg.ERR_DATA_RANGE
        elif r is reg.GOAL_PWM:
            if self.watchdog_tripped:
                return reg.ERR_DATA_RANGE  # e-manual: goal values are read-only while tripped
            limit = values.get(reg.PWM_LIMIT, self.get(reg.PWM_LIMIT))
            if abs(v) > limit:
                return reg.ERR_DATA_LIMIT
        elif r is tbl.GOAL_VELOCITY:
            if self.watchdog_tripped:
                return reg.ERR_DATA_RANGE
            if abs(v) > self.get(reg.VELOCITY_LIMIT):
                return reg.ERR_DATA_LIMIT
        elif r is reg.GOAL_POSITION:
            if self.watchdog_tripped:
                return reg.ERR_DATA_RANGE
            return self._check_goal_position(v)
        elif r is reg.BUS_WATCHDOG:
            if not 0 <= v <= 127:
                return reg.ERR_DATA_RANGE  # -1 is the firmware's to set, never the host's
            if v and self.watchdog_tripped:
                # the e-manual names 0 as what clears the error; the emulator keeps the
                # error latched against anything else rather than guess
                return reg.ERR_DATA_RANGE
        elif r is reg.ID and not 0 <= v <= 252:
            return reg.ERR_DATA_RANGE
        elif r is reg.BAUD_RATE and v not in reg.BAUD_RATES:
            return reg.ERR_DATA_RANGE
        elif r is reg.RETURN_DELAY_TIME and not 0 <= v <= 254:
            return reg.ERR_DATA_RANGE
        elif r is reg.STATUS_RETURN_LEVEL and v not in (0, 1, 2):
            return reg.ERR_DATA_RANGE
        elif r is reg.DRIVE_MODE and v & ~0x0D:
            return reg.ERR_DATA_RANGE
        elif r.name.startswith("Indirect Address") and not (
            tbl.INDIRECT_TARGET_MIN <= v <= tbl.INDIRECT_TARGET_MAX
        ):
            return reg.ERR_DATA_RANGE
        elif r in (reg.MAX_POSITION_LIMIT, reg.MIN_POSITION_LIMIT) and not 0 <= v <= 4095:
            return reg.ERR_DATA_RANGE
        elif r is tbl.HOMING_OFFSET and not -1_044_479 <= v <= 1_044_479:
            return reg.ERR_DATA_RANGE
        return 0

    def _check_goal_position(self, v: int) -> int:
        if self.mode == reg.OPERATING_MODE_POSITION:
            if not self.get(reg.MIN_POSITION_LIMIT) <= v <= self.get(reg.MAX_POSITION_LIMIT):
                return reg.ERR_DATA_LIMIT
        elif self.mode == reg.OPERATING_MODE_EXTENDED_POSITION and abs(v) > EXTENDED_RANGE:
            return reg.ERR_DATA_LIMIT
        return 0

    # -- REG WRITE / ACTION ------------------------------------------------------------
    def reg_write(self, address: int, data: bytes) -> int:
        """Hold a write for ACTION; checked now as the write itself would be (not applied)."""
        end = address + len(data)
        if not data or address < 0 or end > tbl.TABLE_SIZE:
            return reg.ERR_ACCESS
        self._pending = (address, bytes(data))
        self.mem[tbl.REGISTERED_INSTRUCTION.address] = 1
        return 0

    def action(self) -> int:
        if self._pending is None:
            return 0
        address, data = self._pending
        self._pending = None
        self.mem[tbl.REGISTERED_INSTRUCTION.address] = 0
        return self.write(address, data)

    # -- Bus Watchdog ------------------------------------------------------------------
    def watchdog_expired(self, silent_s: float) -> bool:
        """Trip the Bus Watchdog when armed, torque on and ``silent_s`` (since the last
        instruction packet) exceeds it: Bus Watchdog -1, the motor stops; True when it tripped."""
        wd = self.get(reg.BUS_WATCHDOG)
        if wd > 0 and self.torque_on and silent_s > wd * reg.BUS_WATCHDOG_S_PER_UNIT:
            self.set(reg.BUS_WATCHDOG, -1)
            self._drive()
            return True
        return False

    def watchdog_limit_s(self) -> float | None:
        """How long a silence trips this servo now, or None (off, tripped or torque off)."""
        wd = self.get(reg.BUS_WATCHDOG)
        return wd * reg.BUS_WATCHDOG_S_PER_UNIT if wd > 0 and self.torque_on else None

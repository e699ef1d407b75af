"""A virtual XL430-W250 servo bus that the unmodified dynamixel-sdk talks to over a pty.

One :class:`ServoBusEmulator` serves one pty (one RS-485 bus) on which several
:class:`Xl430` servos answer, each with its control table (EEPROM below address 64, RAM
above), the status errors of the real firmware, the Goal PWM reset on a mode change, a
Return Delay Time, a Bus Watchdog (as the e-manual has it; firmware_notes/servo_setup.md)
and a REBOOT. Present values come from the rig's
:class:`~haptic.virtual.plant.Plant`, stepped on every read; Goal PWM and Torque Enable
drive it.

It must run in a process other than the client's: the SDK busy-waits for replies and
would starve an emulator thread beside it. Several emulators may share the rig process.

Instructions served: PING (also broadcast), READ, WRITE, SYNC READ, SYNC WRITE, REBOOT.
Other unicast instructions get an instruction error; other broadcasts (FAST SYNC READ,
BULK READ/WRITE, ACTION) go unanswered, so an SDK call using them times out.

Faults (``--fault servos.NAME[=VALUE][@T]``; T counts from the first Torque Enable on the
bus, without it a fault is active from the start, an overload from the first torque on):
see :data:`SERVO_FAULTS`.
"""

from __future__ import annotations

import random
import threading
import time

from ..config import RigConfig
from ..drivers import dxl_registers as reg
from ..errors import UsageError
from ..priority import raise_this_thread
from .dxl_packet import (
    BROADCAST_ID,
    INST_PING,
    INST_READ,
    INST_REBOOT,
    INST_STATUS,
    INST_SYNC_READ,
    INST_SYNC_WRITE,
    INST_WRITE,
    Packet,
    PacketError,
    PacketParser,
    encode_status,
)
from .faults import FaultSpec, faults_for
from .plant import LEFT, RIGHT, Plant
from .pty import PtyEndpoint

SERVO_FAULTS = {
    "drop_reply": "[=P][@T] drop each status packet with probability P (default 1)",
    "corrupt_crc": "[=P][@T] corrupt the CRC of each status packet with probability P (default 1)",
    "overload": "[=ID][@T] servo ID (default the left one) trips its overload protection: Hardware Error "
    "Status bit 5, torque off, alert bit in every status, until REBOOT",
    "stall": "[=ID][@T] servo ID (default: every servo) stops answering, for good",
    "model": "=N the servos report model number N (a wrong servo on the bus; XL330-M288 is 1200)",
    "late_reply": "[=N][@T] N status packets in a row (default 1) come late: each is held until the host's "
    "next instruction packet has arrived, then sent ahead of that packet's own reply (a reply that "
    "missed the driver's timeout and lands in its next transaction)",
}

#: a partial packet older than this is dropped, like the servo's own receive timeout
INTER_BYTE_TIMEOUT_S = 0.05
#: how long a servo stays deaf after REBOOT
BOOT_S = 0.05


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

    def __init__(self, servo_id: int, finger: int, plant: Plant) -> None:
        self.finger = finger
        self.plant = plant
        self.mem = bytearray(reg.CONTROL_TABLE_SIZE)
        self._power_on()
        self.set(reg.ID, servo_id)

    # -- table access ------------------------------------------------------------------
    def get(self, r: reg.Register) -> int:
        return r.decode(bytes(self.mem[r.address : r.address + r.size]))

    def set(self, r: reg.Register, value: int) -> None:
        self.mem[r.address : r.address + r.size] = r.encode(value)

    @property
    def servo_id(self) -> int:
        return self.mem[reg.ID.address]

    @property
    def torque_on(self) -> bool:
        return self.mem[reg.TORQUE_ENABLE.address] == 1

    @property
    def hardware_error(self) -> int:
        return self.mem[reg.HARDWARE_ERROR_STATUS.address]

    @property
    def return_delay_s(self) -> float:
        return self.mem[reg.RETURN_DELAY_TIME.address] * reg.RETURN_DELAY_S_PER_UNIT

    def _power_on(self) -> None:
        """RAM back to its power-on values; EEPROM is kept (also what REBOOT does)."""
        eeprom = bytes(self.mem[: reg.EEPROM_END])
        first = not any(eeprom)
        self.mem[:] = bytes(reg.CONTROL_TABLE_SIZE)
        for r in reg.REGISTERS:
            if r.default and (first or not r.eeprom):
                self.set(r, r.default)
        if not first:
            self.mem[: reg.EEPROM_END] = eeprom
        self.set(reg.GOAL_PWM, self.get(reg.PWM_LIMIT))
        self._drive()

    def reboot(self) -> None:
        self._power_on()

    def status_error(self) -> int:
        """The alert bit every status packet carries while a hardware error is latched."""
        return reg.ERR_ALERT if self.hardware_error else 0

    @property
    def watchdog_tripped(self) -> bool:
        return self.get(reg.BUS_WATCHDOG) == -1

    def _drive(self) -> None:
        on = self.torque_on
        pwm = 0.0
        # a tripped watchdog stops the motor with torque on; Goal PWM keeps its value but is
        # read-only until Bus Watchdog is written 0
        if (
            on
            and not self.watchdog_tripped
            and self.get(reg.OPERATING_MODE) == reg.OPERATING_MODE_PWM
        ):
            pwm = self.get(reg.GOAL_PWM) / reg.PWM_FULL_SCALE
        self.plant.command(self.finger, pwm, on)

    def _refresh_present(self) -> None:
        st = self.plant.servo_state(self.finger)
        self.set(reg.PRESENT_POSITION, _position_pulses(st.position_deg))
        self.set(reg.PRESENT_VELOCITY, _velocity_units(st.velocity_dps))
        self.set(reg.PRESENT_PWM, int(round(st.pwm_frac * reg.PWM_FULL_SCALE)))
        self.set(reg.PRESENT_LOAD, int(round(st.load_frac * reg.LOAD_FULL_SCALE)))
        self.set(reg.PRESENT_INPUT_VOLTAGE, int(round(st.input_voltage_v / reg.VOLT_PER_UNIT)))
        self.set(reg.PRESENT_TEMPERATURE, int(round(st.temperature_c)))
        if st.overload and self.torque_on:
            self.trip(reg.HW_OVERLOAD)

    def trip(self, bits: int) -> None:
        """Latch hardware error bits; those in the Shutdown mask turn the torque off."""
        self.mem[reg.HARDWARE_ERROR_STATUS.address] |= bits
        if bits & self.mem[reg.SHUTDOWN.address]:
            self.set(reg.TORQUE_ENABLE, 0)
            self._drive()

    # -- instructions ------------------------------------------------------------------
    def read(self, address: int, length: int) -> tuple[int, bytes]:
        if address < 0 or length < 1 or address + length > reg.CONTROL_TABLE_SIZE:
            return reg.ERR_ACCESS, b""
        self._refresh_present()
        return 0, bytes(self.mem[address : address + length])

    def write(self, address: int, data: bytes) -> int:
        """Apply a WRITE; the status error number (0: done). Nothing is written on error."""
        end = address + len(data)
        if not data or address < 0 or end > reg.CONTROL_TABLE_SIZE:
            return reg.ERR_ACCESS
        touched = [r for r in reg.REGISTERS if r.address < end and address < r.address + r.size]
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
        self.mem[address:end] = data
        if reg.OPERATING_MODE in values:
            # the firmware resets Goal PWM to the PWM Limit whenever the mode is written
            self.set(reg.GOAL_PWM, self.get(reg.PWM_LIMIT))
        if reg.TORQUE_ENABLE in values or reg.GOAL_PWM in values or reg.OPERATING_MODE in values:
            self._drive()
        return 0

    def _check(self, r: reg.Register, v: int, values: dict) -> int:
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
        return 0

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


class ServoBusEmulator:
    """The virtual device "servos": two XL430-W250 on one pty."""

    name = "servos"

    def __init__(self, plant: Plant, faults: list[FaultSpec], config: RigConfig) -> None:
        self.faults = faults_for(self.name, list(faults), SERVO_FAULTS)
        self.config = config
        self.plant = plant
        s = config.servos
        self.servos = [Xl430(s.left_id, LEFT, plant), Xl430(s.right_id, RIGHT, plant)]
        self._check_fault_values()
        for f in self.faults:
            if f.name == "model" and f.value is not None:
                for sv in self.servos:
                    sv.set(reg.MODEL_NUMBER, int(f.value))
        self._rng = random.Random(20210101)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pty: PtyEndpoint | None = None
        self._torque_t0: float | None = None
        self._deaf_until: dict[int, float] = {}
        self._overload_done = False
        #: late_reply: status packets still to hold back, and those held (in order, bytes)
        self._late_left = next(
            (int(f.value or 1) for f in self.faults if f.name == "late_reply"), 0
        )
        self._held: list[bytes] = []
        self._late = b""  #: released late replies not yet written
        self.late_replies = 0  #: status packets sent late (late_reply), for tests
        self.watchdog_trips = 0  #: Bus Watchdog trips on this bus (any servo), for tests
        self.lock = threading.Lock()  # held while a packet is handled (tests peek at tables)

    def _check_fault_values(self) -> None:
        ids = [sv.servo_id for sv in self.servos]
        for f in self.faults:
            v = f.value
            bad = None
            if f.name in ("drop_reply", "corrupt_crc") and v is not None and not 0.0 <= v <= 1.0:
                bad = "a probability from 0 to 1"
            elif f.name == "late_reply" and v is not None and (v != int(v) or not 1 <= v <= 1000):
                bad = "a count of replies from 1 to 1000"
            elif f.name in ("overload", "stall") and v is not None and v not in ids:
                bad = "one of the servo ids " + ", ".join(map(str, ids))
            elif f.name == "model" and (v is None or v != int(v) or not 0 <= v <= 0xFFFF):
                bad = "a model number from 0 to 65535"
            if bad:
                raise UsageError(f"fault {f}: the value must be {bad}")

    # -- VirtualDevice -----------------------------------------------------------------
    def start(self) -> dict:
        self._pty = PtyEndpoint()
        self._thread = threading.Thread(target=self._serve, name="servo-bus", daemon=True)
        self._thread.start()
        return {
            "port": self._pty.path,
            "baudrate": self.config.servos.baudrate,
            "ids": [sv.servo_id for sv in self.servos],
        }

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._pty is not None:
            self._pty.close()

    # -- faults ------------------------------------------------------------------------
    def _active(self, name: str, now: float) -> FaultSpec | None:
        for f in self.faults:
            if f.name != name:
                continue
            if f.after_s is None and name != "overload":
                return f
            if self._torque_t0 is not None and now - self._torque_t0 >= (f.after_s or 0.0):
                return f
        return None

    def _by_id(self, servo_id: int) -> Xl430 | None:
        for sv in self.servos:
            if sv.servo_id == servo_id:
                return sv
        return None

    def _tick(self, now: float, last_rx: float) -> None:
        if self._torque_t0 is None and any(sv.torque_on for sv in self.servos):
            self._torque_t0 = now
        if not self._overload_done:
            f = self._active("overload", now)
            if f is not None:
                target = self._by_id(int(f.value)) if f.value is not None else self.servos[0]
                if target is not None:
                    target.trip(reg.HW_OVERLOAD)
                self._overload_done = True
        silent_s = now - last_rx
        limits = [lim for sv in self.servos if (lim := sv.watchdog_limit_s()) is not None]
        if not limits or silent_s <= min(limits):
            return
        # silence is measured in instruction packets, not in this thread's own wake-ups: on a
        # loaded machine it may have slept long past its 10 ms poll while the host kept
        # sending; bytes waiting in the pty mean the host is alive, so no trip until read
        if self._pty is not None and self._pty.has_input():
            return
        for sv in self.servos:
            if sv.watchdog_expired(silent_s):
                self.watchdog_trips += 1

    # -- serving -----------------------------------------------------------------------
    def _serve(self) -> None:
        assert self._pty is not None
        # a servo's firmware is never starved by the host's other work: on a busy machine
        # this thread goes first where the system allows it (haptic.priority)
        raise_this_thread()
        parser = PacketParser()
        last_rx = time.monotonic()  # the last instruction packet: what the Bus Watchdog times
        last_byte = last_rx
        while not self._stop.is_set():
            data = self._pty.read(0.01)
            now = time.monotonic()
            if data:
                parser.feed(data)
                last_byte = now
            elif parser.pending and now - last_byte > INTER_BYTE_TIMEOUT_S:
                parser.reset()
            with self.lock:
                while True:
                    try:
                        pkt = parser.next_packet()
                    except PacketError as exc:
                        sv = self._by_id(exc.servo_id) if exc.reason == "crc" else None
                        if sv is not None and self._listening(sv, now):
                            self._reply(sv, reg.ERR_CRC)
                        continue
                    if pkt is None:
                        break
                    if pkt.instruction != INST_STATUS:
                        # e-manual: "the communication is defined as all the Instruction
                        # Packet"; garbage bytes and bad CRCs do not feed the watchdog
                        last_rx = now
                    self._on_packet(pkt, time.monotonic())
                self._tick(time.monotonic(), last_rx)

    def _on_packet(self, pkt: Packet, now: float) -> None:
        if pkt.instruction != INST_STATUS:
            self._release_held()
        self._handle(pkt, now)
        self._flush_late()

    def _stalled(self, sv: Xl430, now: float) -> bool:
        f = self._active("stall", now)
        return f is not None and (f.value is None or int(f.value) == sv.servo_id)

    def _listening(self, sv: Xl430, now: float) -> bool:
        if self._stalled(sv, now):
            return False
        return now >= self._deaf_until.get(sv.servo_id, 0.0)

    def _reply(self, sv: Xl430, error: int, params: bytes = b"") -> None:
        now = time.monotonic()
        if self._stalled(sv, now):
            return
        pkt = bytearray(encode_status(sv.servo_id, error | sv.status_error(), params))
        f = self._active("drop_reply", now)
        if f is not None and self._rng.random() < (1.0 if f.value is None else f.value):
            return
        f = self._active("corrupt_crc", now)
        if f is not None and self._rng.random() < (1.0 if f.value is None else f.value):
            pkt[-1] ^= 0x5A
        if self._late_left and self._active("late_reply", now) is not None:
            # held, not lost: it goes out once the host has moved on to its next packet, after
            # the SDK's clearPort, which is exactly what a reply later than the timeout does
            self._late_left -= 1
            self._held.append(bytes(pkt))
            return
        if sv.return_delay_s:
            time.sleep(sv.return_delay_s)
        assert self._pty is not None
        late, self._late = self._late, b""
        self._pty.write(late + bytes(pkt))

    def _release_held(self) -> None:
        """The held late replies (late_reply) go out with the new packet's own reply, ahead of
        it and in ONE write, so that the host always finds both together (a deterministic
        test, whatever the load)."""
        if self._held:
            self.late_replies += len(self._held)
            self._late += b"".join(self._held)
            self._held.clear()

    def _flush_late(self) -> None:
        """Late replies the new packet gave no reply to carry (a broadcast write, or its own
        reply held as well): sent now."""
        if self._late and self._pty is not None:
            late, self._late = self._late, b""
            self._pty.write(late)

    def _handle(self, pkt: Packet, now: float) -> None:
        if pkt.instruction == INST_STATUS:
            return  # another device's answer on the bus
        if pkt.servo_id == BROADCAST_ID:
            targets = [sv for sv in self.servos if self._listening(sv, now)]
            if pkt.instruction == INST_PING:
                for sv in targets:
                    self._ping(sv)
            elif pkt.instruction == INST_SYNC_READ:
                self._sync_read(pkt.params, targets)
            elif pkt.instruction == INST_SYNC_WRITE:
                self._sync_write(pkt.params, targets)
            # other broadcasts (action, bulk, reboot-all...) are not used by the toolkit
            return
        sv = self._by_id(pkt.servo_id)
        if sv is None or not self._listening(sv, now):
            return
        level = sv.mem[reg.STATUS_RETURN_LEVEL.address]
        p = pkt.params
        if pkt.instruction == INST_PING:
            self._ping(sv)
        elif pkt.instruction == INST_READ:
            if len(p) != 4:
                err, data = reg.ERR_DATA_LENGTH, b""
            else:
                err, data = sv.read(p[0] | p[1] << 8, p[2] | p[3] << 8)
            if level >= 1:
                self._reply(sv, err, data)
        elif pkt.instruction == INST_WRITE:
            err = reg.ERR_DATA_LENGTH if len(p) < 3 else sv.write(p[0] | p[1] << 8, p[2:])
            if level >= 2:
                self._reply(sv, err)
        elif pkt.instruction == INST_REBOOT:
            if level >= 2:
                self._reply(sv, 0)
            sv.reboot()
            self._deaf_until[sv.servo_id] = time.monotonic() + BOOT_S
        elif level >= 2:
            self._reply(sv, reg.ERR_INSTRUCTION)

    def _ping(self, sv: Xl430) -> None:
        model = sv.get(reg.MODEL_NUMBER)
        self._reply(sv, 0, bytes([model & 0xFF, model >> 8, sv.get(reg.FIRMWARE_VERSION)]))

    def _sync_read(self, p: bytes, targets: list[Xl430]) -> None:
        if len(p) < 5:
            return
        address, length = p[0] | p[1] << 8, p[2] | p[3] << 8
        for servo_id in p[4:]:
            # each listed servo answers in turn, in the order of the request
            sv = next((s for s in targets if s.servo_id == servo_id), None)
            if sv is None:
                continue
            err, data = sv.read(address, length)
            self._reply(sv, err, data)

    def _sync_write(self, p: bytes, targets: list[Xl430]) -> None:
        if len(p) < 4:
            return
        address, length = p[0] | p[1] << 8, p[2] | p[3] << 8
        block = p[4:]
        step = 1 + length
        if length < 1 or len(block) % step:
            return  # malformed: a real servo ignores it too (no status to a broadcast)
        for i in range(0, len(block), step):
            sv = next((s for s in targets if s.servo_id == block[i]), None)
            if sv is not None:
                sv.write(address, block[i + 1 : i + step])

    # -- for tests -----------------------------------------------------------------------
    def peek(self, servo_id: int, r: reg.Register) -> int:
        with self.lock:
            sv = self._by_id(servo_id)
            assert sv is not None
            return sv.get(r)

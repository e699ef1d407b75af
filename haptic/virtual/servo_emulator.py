"""A virtual XL430-W250 servo bus that the unmodified dynamixel-sdk talks to over a pty.

One :class:`ServoBusEmulator` serves one pty (one RS-485 bus) on which several
:class:`~haptic.virtual.xl430.Xl430` servos answer, each with the e-manual's whole control
table, its operating modes and the status errors of the real firmware, a Return Delay Time,
a Status Return Level, a Bus Watchdog (as the e-manual has it; firmware_notes/servo_setup.md)
and a REBOOT. Present values come from the rig's :class:`~haptic.virtual.plant.Plant`; the
servos' own position and velocity controllers are stepped at every packet and every 10 ms.

The line speed: a servo answers only at its own Baud Rate once that register has been
written on this bus (or for servos as they leave the factory, ``factory=True``), read from
the pty's termios as the client set it; until then it answers at any speed, so clients that
never set one keep working. A new ID or baud rate takes effect after the status packet.

It must run in a process other than the client's: the SDK busy-waits for replies and
would starve an emulator thread beside it. Several emulators may share the rig process.

Instructions served: PING (also broadcast), READ, WRITE, REG WRITE, ACTION, FACTORY RESET,
REBOOT, CLEAR, SYNC READ/WRITE, FAST SYNC READ, BULK READ/WRITE and FAST BULK READ
(:mod:`.dxl_group`). Another instruction gets an instruction error.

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
from .dxl_group import INST_FAST_BULK_READ, bulk_read_items, bulk_write_items, fast_reply
from .dxl_packet import (
    BROADCAST_ID,
    INST_ACTION,
    INST_BULK_READ,
    INST_BULK_WRITE,
    INST_CLEAR,
    INST_FACTORY_RESET,
    INST_FAST_SYNC_READ,
    INST_PING,
    INST_READ,
    INST_REBOOT,
    INST_REG_WRITE,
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
from .xl430 import Xl430
from .xl430_table import CLEAR_MULTI_TURN, RESET_ALL

__all__ = ["SERVO_FAULTS", "ServoBusEmulator", "Xl430"]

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


class ServoBusEmulator:
    """The virtual device "servos": two XL430-W250 on one pty."""

    name = "servos"

    def __init__(
        self, plant: Plant, faults: list[FaultSpec], config: RigConfig, *, factory: bool = False
    ) -> None:
        self.faults = faults_for(self.name, list(faults), SERVO_FAULTS)
        self.config = config
        self.plant = plant
        self.factory = factory
        s = config.servos
        if factory:
            # as they leave the factory: both ID 1, 57600 bit/s, every value the e-manual's;
            # and, as the set-up wants them, connected one at a time (connect_next)
            self.servos = [Xl430(1, LEFT, plant), Xl430(1, RIGHT, plant)]
            for sv in self.servos:
                sv.strict_baud = True
            self._unplugged = [self.servos.pop()]
        else:
            self.servos = [Xl430(s.left_id, LEFT, plant), Xl430(s.right_id, RIGHT, plant)]
            code = next((k for k, v in reg.BAUD_RATES.items() if v == s.baudrate), None)
            for sv in self.servos:
                if code is not None:
                    sv.set(reg.BAUD_RATE, code)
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
        self._collided = False  #: the reply being sent now collides with another servo's
        self._silent = False  #: a colliding servo whose answer is already in the garble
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

    def connect_next(self) -> bool:
        """Plug in the next servo not yet on the bus (``factory``); False when none is left."""
        left = getattr(self, "_unplugged", [])
        if not left:
            return False
        with self.lock:
            self.servos.append(left.pop(0))
        return True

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
            "baudrate": self.servos[0].baudrate if self.factory else self.config.servos.baudrate,
            "ids": list(dict.fromkeys(sv.servo_id for sv in self.servos)),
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
                for sv in self.servos:
                    sv.step()  # the servos' own controllers run whether or not asked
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
        if sv.strict_baud and self._pty is not None:
            line = getattr(self._pty, "baudrate", lambda: None)()
            if line is not None and line != sv.baudrate:
                return False  # bytes at another speed are noise to it
        return now >= self._deaf_until.get(id(sv), 0.0)

    def _reply(
        self, sv: Xl430, error: int, params: bytes = b"", servo_id: int | None = None
    ) -> None:
        now = time.monotonic()
        if self._stalled(sv, now) or self._silent:
            return
        sid = sv.servo_id if servo_id is None else servo_id
        pkt = bytearray(encode_status(sid, error | sv.status_error(), params))
        if self._collided:
            # two servos driving the line at once: the host reads garbage
            pkt[7:] = bytes(b & 0x5A for b in pkt[7:])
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
            self._broadcast(pkt, [sv for sv in self.servos if self._listening(sv, now)])
            return
        # two servos sharing an ID (new ones do) both act, and both answer: a collision
        hit = [s for s in self.servos if s.servo_id == pkt.servo_id and self._listening(s, now)]
        self._collided = len(hit) > 1
        try:
            for i, sv in enumerate(hit):
                self._silent = i > 0  # one garbled answer stands for all of them
                self._unicast(sv, pkt)
        finally:
            self._collided = self._silent = False

    def _broadcast(self, pkt: Packet, targets: list[Xl430]) -> None:
        inst, p = pkt.instruction, pkt.params
        if inst == INST_PING:
            ids = [sv.servo_id for sv in targets]
            for sv in targets:
                self._collided = ids.count(sv.servo_id) > 1
                self._ping(sv)
            self._collided = False
        elif inst == INST_SYNC_READ:
            self._sync_read(p, targets)
        elif inst == INST_SYNC_WRITE:
            self._sync_write(p, targets)
        elif inst == INST_FAST_SYNC_READ and len(p) >= 5:
            address, length = p[0] | p[1] << 8, p[2] | p[3] << 8
            self._fast_read(targets, [(sid, address, length) for sid in p[4:]])
        elif inst == INST_BULK_READ:
            for sid, address, length in bulk_read_items(p):
                for sv in (s for s in targets if s.servo_id == sid):
                    self._reply(sv, *sv.read(address, length))
        elif inst == INST_FAST_BULK_READ:
            self._fast_read(targets, list(bulk_read_items(p)))
        elif inst == INST_BULK_WRITE:
            for sid, address, data in bulk_write_items(p):
                for sv in (s for s in targets if s.servo_id == sid):
                    sv.write(address, data)
        elif inst == INST_ACTION:
            for sv in targets:
                sv.action()
        elif inst == INST_REBOOT:
            for sv in targets:
                self._reboot(sv)
        elif inst == INST_FACTORY_RESET and p and p[0] != RESET_ALL:
            # e-manual: a broadcast reset-all is ignored, so one packet cannot take every
            # servo on the bus back to ID 1
            for sv in targets:
                sv.factory_reset(p[0])
        elif inst == INST_WRITE and len(p) >= 3:
            for sv in targets:
                sv.write(p[0] | p[1] << 8, p[2:])

    def _unicast(self, sv: Xl430, pkt: Packet) -> None:
        level = sv.mem[reg.STATUS_RETURN_LEVEL.address]
        sid, inst, p = pkt.servo_id, pkt.instruction, pkt.params
        if inst == INST_PING:
            self._ping(sv)
            return
        if inst == INST_READ:
            if len(p) != 4:
                err, data = reg.ERR_DATA_LENGTH, b""
            else:
                err, data = sv.read(p[0] | p[1] << 8, p[2] | p[3] << 8)
            if level >= 1:
                self._reply(sv, err, data, servo_id=sid)
            return
        if inst == INST_REBOOT:
            if level >= 2:
                self._reply(sv, 0, servo_id=sid)
            self._reboot(sv)
            return
        if inst == INST_WRITE:
            err = reg.ERR_DATA_LENGTH if len(p) < 3 else sv.write(p[0] | p[1] << 8, p[2:])
        elif inst == INST_REG_WRITE:
            err = reg.ERR_DATA_LENGTH if len(p) < 3 else sv.reg_write(p[0] | p[1] << 8, p[2:])
        elif inst == INST_ACTION:
            # no status for ACTION: the SDK never waits for one, so a reply would land in the
            # host's next transaction as that one's answer
            sv.action()
            return
        elif inst == INST_CLEAR:
            err = sv.clear_multi_turn() if p == CLEAR_MULTI_TURN else reg.ERR_DATA_RANGE
        elif inst == INST_FACTORY_RESET:
            if len(p) != 1 or p[0] not in (0x01, 0x02, RESET_ALL):
                err = reg.ERR_DATA_RANGE
            else:
                # the answer goes out first, from the servo as it was (its ID, at its speed)
                if level >= 2:
                    self._reply(sv, 0, servo_id=sid)
                sv.factory_reset(p[0])
                self._deaf_until[id(sv)] = time.monotonic() + BOOT_S
                return
        else:
            err = reg.ERR_INSTRUCTION
        if level >= 2:
            self._reply(sv, err, servo_id=sid)

    def _reboot(self, sv: Xl430) -> None:
        sv.reboot()
        self._deaf_until[id(sv)] = time.monotonic() + BOOT_S

    def _fast_read(self, targets: list[Xl430], items: list[tuple[int, int, int]]) -> None:
        """One status packet for every listed servo present, in the order of the request."""
        blocks = []
        first = None
        for sid, address, length in items:
            sv = next((s for s in targets if s.servo_id == sid), None)
            if sv is None or self._stalled(sv, time.monotonic()):
                continue
            err, data = sv.read(address, length)
            blocks.append((sid, err | sv.status_error(), data))
            first = first or sv
        if first is None:
            return
        if first.return_delay_s:
            time.sleep(first.return_delay_s)
        assert self._pty is not None
        late, self._late = self._late, b""
        self._pty.write(late + fast_reply(blocks))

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
            for sv in (s for s in targets if s.servo_id == block[i]):
                sv.write(address, block[i + 1 : i + step])

    # -- for tests -----------------------------------------------------------------------
    def peek(self, servo_id: int, r: reg.Register) -> int:
        with self.lock:
            sv = self._by_id(servo_id)
            assert sv is not None
            return sv.get(r)

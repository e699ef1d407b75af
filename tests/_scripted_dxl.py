"""A scripted servo bus in-process, for fuzzing the ServoBus driver's reading of status packets.

The driver runs unchanged on the unmodified dynamixel-sdk: only the pyserial object under
its PortHandler is replaced (:class:`ScriptedSerial`), and the PortHandler's clock is a
device clock advanced by every read (:class:`DeviceClock`), so reply timeouts, late replies
and a babbling bus are deterministic and cost no wall-clock time. Two virtual XL430s
(``haptic.virtual.servo_emulator.Xl430``, the virtual rig's own control table and rules)
answer every instruction with the status packet the project's encoder
(``haptic.virtual.dxl_packet.encode_status``) makes; a schedule then mutates the k-th reply.

A mutant that is a CRC-valid status packet of the servo asked, with as many parameters as
asked but other ones, is what that servo could have sent: neither the SDK nor the driver can
tell it from a good reply. The responder marks
those bytes, and a call that read any of them may return their value (``forged_read``);
every other call must return exactly what the servos hold or raise a ServoError.
"""

from __future__ import annotations

import random
from contextlib import contextmanager
from dataclasses import dataclass
from unittest import mock

from dynamixel_sdk import PacketHandler

from haptic.drivers import dxl_registers as reg
from haptic.drivers import dynamixel
from haptic.virtual import dxl_packet as dxl
from haptic.virtual.plant import ServoPlantState
from haptic.virtual.servo_emulator import Xl430

#: device time one read of the port costs when nothing is waiting (the SDK polls), and per
#: byte (1 Mbaud, 10 bits a byte)
EMPTY_READ_MS = 0.5
BYTE_MS = 0.01
#: how soon a servo answers, and how late a "late" reply comes (past the SDK's ~34 ms timeout)
REPLY_MS = 0.1
LATE_MS = (40.0, 400.0)


class Hang(Exception):
    """The hang detector: far more reads or device time than any bounded wait needs."""


class DeviceClock:
    def __init__(self, limit_ms: float) -> None:
        self.now_ms = 0.0
        self.limit_ms = limit_ms

    def advance(self, ms: float) -> None:
        self.now_ms += ms
        if self.now_ms > self.limit_ms:
            raise Hang(f"device clock past {self.limit_ms} ms in one call")


@dataclass
class Chunk:
    at_ms: float
    data: bytes
    forged: bool = False


class _Plant:
    """Fixed raw readings per finger; the XL430 model converts them back to the same units."""

    def __init__(self, raw: list[dict]) -> None:
        self.raw = raw

    def command(self, finger, pwm_frac, torque_on) -> None:
        pass

    def servo_state(self, finger) -> ServoPlantState:
        r = self.raw[finger]
        return ServoPlantState(
            position_deg=r["position"] * 0.088,
            velocity_dps=r["velocity"] * (0.229 * 360.0 / 60.0),
            pwm_frac=r["pwm"] / reg.PWM_FULL_SCALE,
            load_frac=r["load"] / reg.LOAD_FULL_SCALE,
            input_voltage_v=r["voltage"] * reg.VOLT_PER_UNIT,
            temperature_c=float(r["temperature"]),
        )


def _sdk_view(pkt: bytes) -> tuple[int, int, bytes] | None:
    """(id, error, parameters) as dynamixel-sdk reads a status packet, None when it would not
    take it as one (a bad CRC, not a status)."""
    if len(pkt) < 11 or pkt[:4] != dxl.HEADER or pkt[7] != dxl.INST_STATUS:
        return None
    n = pkt[5] | pkt[6] << 8
    if len(pkt) != n + 7 or dxl.crc16(pkt[:-2]) != (pkt[-2] | pkt[-1] << 8):
        return None
    out = PacketHandler(2.0).removeStuffing(list(pkt))
    m = out[5] | out[6] << 8
    return pkt[4], out[8], bytes(out[9 : 9 + m - 4])


def _reencode(servo_id: int, error: int, params: bytes) -> bytes:
    return dxl.encode_status(servo_id, error, params)


#: what can happen to one status packet: name -> fn(valid packet, (id, error, params), rng)
#: -> list of (delay ms, bytes); None as the bytes of a chunk means "babble until the next
#: instruction"
def _mut_drop(pkt, info, rng):
    return []


def _mut_flip(pkt, info, rng):
    from _stream_mutators import flip_bits

    return [(REPLY_MS, flip_bits(pkt, rng))]


def _mut_bad_crc(pkt, info, rng):
    x = rng.randint(1, 0xFFFF)
    return [(REPLY_MS, pkt[:-2] + bytes((pkt[-2] ^ (x & 0xFF), pkt[-1] ^ (x >> 8))))]


def _mut_wrong_id(pkt, info, rng):
    sid, err, params = info
    other = rng.choice([i for i in (1, 2, 3, 0, 0xFC, rng.randint(0, 0xFC)) if i != sid])
    return [(REPLY_MS, _reencode(other, err, params))]


def _mut_wrong_length(pkt, info, rng):
    sid, err, params = info
    if params and rng.random() < 0.5:
        params = params[:-1] if rng.random() < 0.5 else params[1:]
    else:
        params = params + rng.randbytes(rng.randint(1, 4))
    return [(REPLY_MS, _reencode(sid, err, params))]


def _mut_forge_param(pkt, info, rng):
    sid, err, params = info
    if not params:
        return _mut_wrong_length(pkt, info, rng)
    p = bytearray(params)
    p[rng.randrange(len(p))] ^= rng.randint(1, 255)
    return [(REPLY_MS, _reencode(sid, err, bytes(p)))]


def _mut_error_byte(pkt, info, rng):
    sid, err, params = info
    e = rng.choice((reg.ERR_ALERT, reg.ERR_CRC, reg.ERR_RESULT_FAIL, reg.ERR_ACCESS, 0x7F, 0xFF))
    return [(REPLY_MS, _reencode(sid, e, params))]


def _mut_truncate(pkt, info, rng):
    return [(REPLY_MS, pkt[: rng.randrange(len(pkt))])]


def _mut_duplicate(pkt, info, rng):
    return [(REPLY_MS, pkt + pkt)]


def _mut_late(pkt, info, rng):
    return [(rng.uniform(*LATE_MS), pkt)]


def _mut_late_duplicate(pkt, info, rng):
    # the servo answered twice, the second copy after the host has moved on: no status
    # packet says which request it answers, so it is indistinguishable from the next reply
    return [(REPLY_MS, pkt), (rng.uniform(*LATE_MS), pkt, True)]


def _mut_garbage_around(pkt, info, rng):
    before = rng.randbytes(rng.randint(0, 40))
    after = rng.randbytes(rng.randint(0, 40))
    return [(REPLY_MS, before + pkt + after)]


def _mut_fake_header(pkt, info, rng):
    n = rng.randint(3, 1024)
    head = dxl.HEADER + bytes((rng.randint(0, 0xFC), n & 0xFF, n >> 8, dxl.INST_STATUS, 0))
    return [(REPLY_MS, head + pkt)]


def _mut_unstuff(pkt, info, rng):
    """The stuffing FD removed: keeping LEN and CRC (a broken packet), or re-framed with a
    right LEN and CRC around the raw, unstuffed body (the SDK then reads it as data)."""
    body = pkt[7:-2]
    raw = dxl.unstuff(body)
    if raw == body:
        return _mut_flip(pkt, info, rng)
    if rng.random() < 0.5:
        return [(REPLY_MS, pkt[:7] + raw + pkt[-2:])]
    n = len(raw) + 2
    head = dxl.HEADER + bytes((pkt[4], n & 0xFF, n >> 8))
    crc = dxl.crc16(head + raw)
    return [(REPLY_MS, head + raw + bytes((crc & 0xFF, crc >> 8)))]


def _mut_babble(pkt, info, rng):
    return [(REPLY_MS, None)]


MUTATIONS = {
    "drop": _mut_drop,
    "flip": _mut_flip,
    "bad_crc": _mut_bad_crc,
    "wrong_id": _mut_wrong_id,
    "wrong_length": _mut_wrong_length,
    "forge_param": _mut_forge_param,
    "error_byte": _mut_error_byte,
    "truncate": _mut_truncate,
    "duplicate": _mut_duplicate,
    "late": _mut_late,
    "late_duplicate": _mut_late_duplicate,
    "garbage_around": _mut_garbage_around,
    "fake_header": _mut_fake_header,
    "unstuff": _mut_unstuff,
    "babble": _mut_babble,
}


class ScriptedServos:
    """Two XL430s behind a scripted serial line. ``plan`` maps a reply number (0, 1, ...
    over the whole session, retries included) to ``(mutation name, seed)``."""

    def __init__(self, raw: list[dict], plan: dict[int, tuple[str, int]], ids=(1, 2)) -> None:
        self.plant = _Plant(raw)
        self.servos = {i: Xl430(i, f, self.plant) for f, i in enumerate(ids)}
        self.plan = plan
        self.replies = 0
        self.parser = dxl.PacketParser()
        self.applied: list[str] = []

    def valid_value(self, servo_id: int, r: reg.Register) -> int:
        sv = self.servos[servo_id]
        sv.read(r.address, r.size)  # refreshes the present values from the plant
        return sv.get(r)

    def answer(self, data: bytes, now_ms: float) -> list[tuple[float, bytes | None, bool]]:
        self.parser.feed(data)
        out: list[tuple[float, bytes | None, bool]] = []
        for pkt in self.parser.packets():
            for sid, err, params in self._replies(pkt):
                valid = dxl.encode_status(sid, err, params)
                k, self.replies = self.replies, self.replies + 1
                name, seed = self.plan.get(k, ("none", 0))
                if name == "none":
                    chunks = [(REPLY_MS, valid)]
                else:
                    self.applied.append(name)
                    chunks = MUTATIONS[name](valid, (sid, err, params), random.Random(seed))
                for c in chunks:
                    delay, b = c[0], c[1]
                    forged = len(c) > 2 and c[2]
                    if b is not None and not forged:
                        seen = _sdk_view(b)
                        # CRC-valid, from the servo asked, as many parameters as asked, but
                        # other ones: what that servo could have sent. Another id or length
                        # is the driver's to refuse, and stays under the strict check.
                        forged = (
                            seen is not None
                            and seen[0] == sid
                            and len(seen[2]) == len(params)
                            and seen[2] != params
                        )
                    out.append((now_ms + delay, b, forged))
        return out

    def _replies(self, pkt: dxl.Packet) -> list[tuple[int, int, bytes]]:
        p = pkt.params
        if pkt.instruction == dxl.INST_SYNC_READ:
            address, length = p[0] | p[1] << 8, p[2] | p[3] << 8
            out = []
            for sid in p[4:]:
                if sid in self.servos:
                    err, data = self.servos[sid].read(address, length)
                    out.append((sid, err, data))
            return out
        if pkt.instruction == dxl.INST_SYNC_WRITE:
            address, length = p[0] | p[1] << 8, p[2] | p[3] << 8
            block = p[4:]
            for i in range(0, len(block), 1 + length):
                if block[i] in self.servos:
                    self.servos[block[i]].write(address, block[i + 1 : i + 1 + length])
            return []
        sv = self.servos.get(pkt.servo_id)
        if sv is None:
            return []
        if pkt.instruction == dxl.INST_PING:
            model = sv.get(reg.MODEL_NUMBER)
            return [
                (pkt.servo_id, 0, bytes((model & 0xFF, model >> 8, sv.get(reg.FIRMWARE_VERSION))))
            ]
        if pkt.instruction == dxl.INST_READ:
            err, data = sv.read(p[0] | p[1] << 8, p[2] | p[3] << 8)
            return [(pkt.servo_id, err, data)]
        if pkt.instruction == dxl.INST_WRITE:
            return [(pkt.servo_id, sv.write(p[0] | p[1] << 8, p[2:]), b"")]
        if pkt.instruction == dxl.INST_REBOOT:
            sv.reboot()
            return [(pkt.servo_id, 0, b"")]
        return [(pkt.servo_id, reg.ERR_INSTRUCTION, b"")]


class _TimedLine:
    """What both scripted lines share: chunks of bytes that arrive at a device time, read
    in order once their time has come, and the rest of pyserial's surface the SDK uses."""

    def __init__(self, clock: DeviceClock) -> None:
        self.clock = clock
        self.chunks: list[Chunk] = []
        self.forged_read = False
        self.is_open = True

    def _take(self, n: int) -> bytearray:
        """Up to ``n`` bytes of the chunks that have arrived."""
        out = bytearray()
        now = self.clock.now_ms
        while self.chunks and self.chunks[0].at_ms <= now and len(out) < n:
            c = self.chunks[0]
            take = c.data[: n - len(out)]
            out += take
            self.forged_read |= c.forged and bool(take)
            if len(take) == len(c.data):
                self.chunks.pop(0)
            else:
                c.data = c.data[len(take) :]
        return out

    def reset_input_buffer(self) -> None:
        now = self.clock.now_ms
        self.chunks = [c for c in self.chunks if c.at_ms > now]

    @property
    def in_waiting(self) -> int:
        now = self.clock.now_ms
        return sum(len(c.data) for c in self.chunks if c.at_ms <= now)

    def close(self) -> None:
        self.is_open = False


class ScriptedSerial(_TimedLine):
    """The pyserial surface the SDK's PortHandler uses, answering from a responder.

    ``responder.answer(bytes, now_ms)`` gives (deliver at ms, bytes or None for babble,
    forged) chunks; ``forged_read`` becomes True when a read returns bytes of a forged chunk
    (the test resets it per driver call)."""

    def __init__(self, responder, clock: DeviceClock, *, max_reads: int = 400_000) -> None:
        super().__init__(clock)
        self.responder = responder
        self.babble: random.Random | None = None
        self.reads = 0
        self.max_reads = max_reads
        self.babbled_bytes = 0

    # what dynamixel_sdk.PortHandler calls
    def write(self, data) -> int:
        data = bytes(data)
        self.clock.advance(len(data) * BYTE_MS)
        self.babble = None
        for at, b, forged in self.responder.answer(data, self.clock.now_ms):
            if b is None:
                self.babble = random.Random(int(at * 1000))
            else:
                self.chunks.append(Chunk(at, b, forged))
        self.chunks.sort(key=lambda c: c.at_ms)
        return len(data)

    def read(self, n: int) -> bytes:
        self.reads += 1
        if self.reads > self.max_reads:
            raise Hang(f"more than {self.max_reads} reads of the port in one call")
        out = self._take(n)
        if self.babble is not None and len(out) < n:
            extra = self.babble.randbytes(n - len(out))
            self.babbled_bytes += len(extra)
            out += extra
        self.clock.advance(EMPTY_READ_MS if not out else len(out) * BYTE_MS)
        return bytes(out)


@contextmanager
def scripted_bus(serial: ScriptedSerial, clock: DeviceClock):
    """ServoBus.open() gets a PortHandler (the driver's own subclass) on ``serial``, timed by
    ``clock``; everything else is the driver's and the SDK's code."""
    base = dynamixel.port_handler_class()

    class ScriptedPort(base):
        def setupPort(self, cflag_baud):
            self.ser = serial
            self.is_open = True
            self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
            return True

        def getCurrentTime(self):
            return clock.now_ms

    with mock.patch.object(dynamixel, "port_handler_class", lambda: ScriptedPort):
        yield


class ExpectedSerial(_TimedLine):
    """A serial line that expects exactly the bytes of a script (PyMeasure's
    ``expected_protocol``): a list of (bytes the host must write, what the line answers).

    The answer is bytes, delivered right after the write, or a list of (ms after the write,
    bytes) chunks; None for no answer. A write other than the next one scripted fails at
    once, naming the step; :meth:`assert_done` fails when steps are left. Reads cost device
    time (:class:`DeviceClock`), so reply timeouts run on the device clock."""

    def __init__(self, script, clock: DeviceClock) -> None:
        super().__init__(clock)
        self.script = list(script)
        self.step = 0
        self.written: list[bytes] = []

    def write(self, data) -> int:
        data = bytes(data)
        self.written.append(data)
        if self.step >= len(self.script):
            raise AssertionError(f"write {self.step + 1}: none scripted, got {data.hex(' ')}")
        want, answer = self.script[self.step]
        if data != want:
            raise AssertionError(
                f"write {self.step + 1}: expected {want.hex(' ')}, got {data.hex(' ')}"
            )
        self.step += 1
        self.clock.advance(len(data) * BYTE_MS)
        now = self.clock.now_ms
        if isinstance(answer, bytes | bytearray):
            answer = [(REPLY_MS, bytes(answer))]
        for delay, b in answer or ():
            self.chunks.append(Chunk(now + delay, bytes(b)))
        self.chunks.sort(key=lambda c: c.at_ms)
        return len(data)

    def read(self, n: int) -> bytes:
        out = self._take(n)
        self.clock.advance(EMPTY_READ_MS if not out else len(out) * BYTE_MS)
        return bytes(out)

    def assert_done(self) -> None:
        left = self.script[self.step :]
        assert not left, f"{len(left)} scripted write(s) never came: {left[0][0].hex(' ')} first"

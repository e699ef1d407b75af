"""Random and mutated device byte streams into each driver: its documented error, never a hang,
never a wrong value taken for good (docs/fuzzing.md, "The device byte streams", says what each fuzz asserts).

Servo bus: status packets through a scripted in-process serial line under the unmodified
dynamixel-sdk (tests/_scripted_dxl.py). ADC board: frame streams through the codec and the
pyserial driver. Tekscan bridge: message streams through the codec and the TCP client.
Every generator is seeded (hypothesis derandomized, or a fixed seed): a failure reproduces.
"""

from __future__ import annotations

import os
import random
import socket
import threading
import time
import zlib
from unittest import mock

import numpy as np
import pytest
import serial
from _scripted_dxl import MUTATIONS, DeviceClock, Hang, ScriptedSerial, ScriptedServos, scripted_bus
from _stream_mutators import BLIND, REORDER, chunked, mutate_stream
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from haptic.drivers import adc_protocol as proto
from haptic.drivers import dxl_registers as reg
from haptic.drivers import tekscan_bridge as tb
from haptic.drivers.dynamixel import ServoBus, ServoInfo
from haptic.drivers.potentiometer import PotentiometerBoard
from haptic.errors import AdcError, ServoCommunicationError, ServoError, TekscanError

#: examples per hypothesis test; a longer run: HAPTIC_DEVICE_FUZZ_EXAMPLES=500 pytest ...
EXAMPLES = int(os.environ.get("HAPTIC_DEVICE_FUZZ_EXAMPLES", "60"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

# -- servo bus -------------------------------------------------------------------------------

#: device time and port reads one driver call may take before the hang detector fires: a
#: call's worst legitimate case (4 tries, each a resync and a transaction timing out) is
#: about 0.5 s of device time and a few thousand reads
CALL_LIMIT_MS = 60_000.0
CALL_MAX_READS = 400_000
IDS = (1, 2)
READ_REGS = (
    reg.PRESENT_TEMPERATURE,
    reg.PRESENT_INPUT_VOLTAGE,
    reg.HARDWARE_ERROR_STATUS,
    reg.PRESENT_POSITION,
    reg.PRESENT_LOAD,
    reg.MODEL_NUMBER,
    reg.FIRMWARE_VERSION,
    reg.PWM_LIMIT,
    reg.LED,
)


def _raw_strategy():
    # values near the byte patterns that need stuffing (FF FF FD) are drawn often
    i32 = st.one_of(
        st.integers(-(2**31), 2**31 - 1),
        st.sampled_from([-1, -2, -3, 0xFDFFFF, -0x020001, 0x00FDFFFF, 0x7FFFFFFF, -(2**31)]),
    )
    return st.fixed_dictionaries(
        {
            "position": i32,
            "velocity": i32,
            "pwm": st.one_of(st.integers(-885, 885), st.sampled_from([-1, -3, 0xFD - 0x100])),
            "load": st.one_of(st.integers(-1000, 1000), st.just(-1)),
            "voltage": st.integers(60, 140),
            "temperature": st.integers(0, 80),
        }
    )


_op = st.one_of(
    st.tuples(st.just("read"), st.sampled_from(IDS), st.sampled_from(READ_REGS)),
    st.tuples(st.just("write"), st.sampled_from(IDS), st.integers(0, 1)),
    st.tuples(st.just("sample")),
)
#: reply numbers: open() takes 10 replies, each later call 1 or 2, a retry 1 to 4 more
_plan = st.dictionaries(
    st.integers(0, 32),
    st.tuples(st.sampled_from(sorted(MUTATIONS)), st.integers(0, 2**32)),
    min_size=1,
    max_size=12,
)


class _Call:
    """Runs one driver call under the hang detector; the outcome and whether it read forged
    bytes (a CRC-valid status packet with other parameters: indistinguishable)."""

    def __init__(self, ser: ScriptedSerial, clock: DeviceClock) -> None:
        self.ser, self.clock = ser, clock

    def __call__(self, fn, *args):
        self.ser.reads = 0
        self.ser.forged_read = False
        self.clock.limit_ms = self.clock.now_ms + CALL_LIMIT_MS
        try:
            value = fn(*args)
        except Hang:
            raise AssertionError(f"{fn.__name__}{args} hung") from None
        except ServoError as exc:
            msg = str(exc)
            assert "\n" not in msg and "fuzz://servo" in msg, msg
            return exc, self.ser.forged_read
        return value, self.ser.forged_read


def _sample_expected(servos: ScriptedServos):
    out = []
    for i in IDS:
        out.append(
            tuple(
                servos.valid_value(i, r)
                for r in (
                    reg.PRESENT_PWM,
                    reg.PRESENT_LOAD,
                    reg.PRESENT_VELOCITY,
                    reg.PRESENT_POSITION,
                )
            )
        )
    return out


def _sample_got(s) -> list[tuple[int, ...]]:
    return [
        (
            round(s.pwm_frac[k] * reg.PWM_FULL_SCALE),
            round(s.load_frac[k] * reg.LOAD_FULL_SCALE),
            round(s.velocity_dps[k] / (reg.RPM_PER_VELOCITY_UNIT * 6.0)),
            round(s.position_deg[k] / reg.DEG_PER_PULSE),
        )
        for k in range(2)
    ]


def run_servo_session(raw, plan, ops) -> list[str]:
    """Open, run ``ops``, close, under the mutation ``plan``; asserts the invariant of every
    call. Returns the outcome of each call ("ok", "error", "forged") for the caller's counts."""
    servos = ScriptedServos(raw, plan, IDS)
    clock = DeviceClock(CALL_LIMIT_MS)
    ser = ScriptedSerial(servos, clock, max_reads=CALL_MAX_READS)
    call = _Call(ser, clock)
    outcomes = []
    with scripted_bus(ser, clock):
        bus = ServoBus("fuzz://servo", ids=IDS, retries=3)
        got, forged = call(bus.open)
        if isinstance(got, ServoError):
            assert isinstance(got, ServoError)
            return ["error"]
        if not forged:
            want = [
                ServoInfo(
                    i,
                    reg.MODEL_NUMBER_XL430_W250,
                    46,
                    round(servos.valid_value(i, reg.PRESENT_INPUT_VOLTAGE) * reg.VOLT_PER_UNIT, 1),
                    float(servos.valid_value(i, reg.PRESENT_TEMPERATURE)),
                    servos.valid_value(i, reg.HARDWARE_ERROR_STATUS),
                )
                for i in IDS
            ]
            assert got == want
        outcomes.append("forged" if forged else "ok")
        for op in ops:
            if op[0] == "read":
                _, sid, r = op
                got, forged = call(bus.read_register, sid, r)
                if not isinstance(got, ServoError) and not forged:
                    assert got == servos.valid_value(sid, r), (op, got)
            elif op[0] == "write":
                _, sid, value = op
                got, forged = call(bus.write_register, sid, reg.LED, value)
                if got is None:
                    # acknowledged: the servo holds it (a forged ack still means a write)
                    assert servos.valid_value(sid, reg.LED) == value
            else:
                got, forged = call(bus.read_sample)
                if not isinstance(got, ServoError):
                    # even a forged sample is one an XL430 could report
                    for pwm, load, _, _ in _sample_got(got):
                        assert abs(pwm) <= reg.PWM_FULL_SCALE and abs(load) <= reg.LOAD_FULL_SCALE
                    if not forged:
                        assert _sample_got(got) == _sample_expected(servos), (got, servos.applied)
            outcomes.append(
                "error" if isinstance(got, ServoError) else "forged" if forged else "ok"
            )
        got, _ = call(bus.close)
        assert not isinstance(got, Exception), "close() must never raise"
    return outcomes


@FUZZ
@given(
    raw=st.lists(_raw_strategy(), min_size=2, max_size=2),
    plan=_plan,
    ops=st.lists(_op, min_size=1, max_size=6),
)
# found by this test: a CRC-valid sample with a Present Load of -26424 (beyond +-1000) was
# returned as a load of -26.4 times full scale
@example(
    raw=[dict(position=1000, velocity=5, pwm=100, load=200, voltage=110, temperature=30)] * 2,
    plan={12: ("forge_param", 3)},
    ops=[("sample",)],
)
def test_servo_status_packets_mutated(raw, plan, ops):
    run_servo_session(raw, plan, ops)


def test_servo_status_packets_seeded_random_loop():
    """A plain seeded loop beside hypothesis: every reply mutated with probability 0.3."""
    rng = random.Random(18)
    names = sorted(MUTATIONS)
    counts = {"ok": 0, "error": 0, "forged": 0}
    for _ in range(40):
        raw = [
            {
                "position": rng.randint(-(2**31), 2**31 - 1),
                "velocity": rng.choice([rng.randint(-(2**31), 2**31 - 1), 0xFDFFFF]),
                "pwm": rng.randint(-885, 885),
                "load": rng.choice([-1, rng.randint(-1000, 1000)]),
                "voltage": rng.randint(60, 140),
                "temperature": rng.randint(0, 80),
            }
            for _ in IDS
        ]
        plan = {
            k: (rng.choice(names), rng.getrandbits(32)) for k in range(80) if rng.random() < 0.3
        }
        ops = [
            ("sample",) if rng.random() < 0.5 else ("read", rng.choice(IDS), rng.choice(READ_REGS))
            for _ in range(6)
        ]
        for o in run_servo_session(raw, plan, ops):
            counts[o] += 1
    # the loop exercises both sides of the invariant, not only errors
    assert counts["ok"] > 20 and counts["error"] > 5, counts


class _RandomServos:
    """Every instruction answered with random bytes (or a babbling line): no servo at all."""

    def __init__(self, seed: int, babble: bool = False) -> None:
        self.rng = random.Random(seed)
        self.babble = babble

    def answer(self, data, now_ms):
        if self.babble:
            return [(now_ms, None, False)]
        return [(now_ms + 0.1, self.rng.randbytes(self.rng.randint(0, 64)), False)]


@pytest.mark.parametrize("babble", [False, True], ids=["random-replies", "babbling-line"])
def test_servo_random_streams_are_a_communication_error(babble):
    for seed in range(6 if babble else 30):
        clock = DeviceClock(CALL_LIMIT_MS)
        ser = ScriptedSerial(_RandomServos(seed, babble), clock, max_reads=CALL_MAX_READS)
        with scripted_bus(ser, clock):
            bus = ServoBus("fuzz://servo", ids=IDS, retries=3)
            try:
                bus.open()
            except Hang:
                raise AssertionError(
                    f"open() hung on a {'babbling' if babble else 'random'} line (seed {seed})"
                ) from None
            except ServoCommunicationError as exc:
                assert "fuzz://servo" in str(exc)
            else:
                raise AssertionError(f"seed {seed}: random bytes were taken for two XL430s")


# -- ADC board -------------------------------------------------------------------------------

_blind_plan = st.lists(
    st.tuples(
        st.integers(0, 45), st.sampled_from(sorted(BLIND) + list(REORDER)), st.integers(0, 2**32)
    ),
    max_size=8,
)


def _adc_packets(seq0: int, t0_us: int, counts: list[tuple[int, int]], acks: int) -> list[bytes]:
    """A board's stream: DATA frames every 5 ms from ``seq0``/``t0_us`` (both wrap as on the
    board), with ACKs between them."""
    out = []
    for k, c in enumerate(counts):
        out.append(proto.encode_frame(seq0 + k, t0_us + 5000 * k, c))
        if k < acks:
            out.append(proto.encode_ack(proto.CMD_START))
    return out


def _adc_crc_valid(stream: bytes) -> set[tuple[int, bytes]]:
    """Every (type, payload) that some SYNC in ``stream`` starts with a right CRC: the most
    any decoder may accept (written from the protocol note, not from the decoder)."""
    out = set()
    i = stream.find(proto.SYNC)
    while i >= 0:
        if i + 4 <= len(stream):
            n = stream[i + 3]
            end = i + 4 + n + 2
            body = stream[i + 2 : end - 2]
            if end <= len(stream) and n <= proto.MAX_PAYLOAD:
                if proto.crc16(body) == int.from_bytes(stream[end - 2 : end], "little"):
                    out.add((body[0], bytes(body[2:])))
        i = stream.find(proto.SYNC, i + 1)
    return out


def _frame_key(f: proto.AdcFrame) -> tuple[int, bytes]:
    return (proto.MSG_DATA, proto.encode_frame(f.seq, f.t_device_us, f.counts)[4:-2])


_adc_counts = st.lists(
    st.tuples(st.integers(0, 4095), st.integers(0, 4095)), min_size=1, max_size=30
)


@FUZZ
@given(
    seq0=st.one_of(st.integers(0, 0xFFFF), st.just(0xFFF0)),
    t0=st.one_of(st.integers(0, 2**32 - 1), st.just(2**32 - 20_000)),
    counts=_adc_counts,
    acks=st.integers(0, 5),
    plan=_blind_plan,
    split_seed=st.integers(0, 2**16),
)
def test_adc_decoder_takes_only_crc_valid_packets(seq0, t0, counts, acks, plan, split_seed):
    packets = _adc_packets(seq0, t0, counts, acks)
    # a live stream goes on: the zeros resolve any false sync still waiting for its bytes
    stream = mutate_stream(packets, plan) + bytes(proto.MAX_PAYLOAD + 8)
    whole = proto.FrameDecoder()
    frames_whole = whole.feed(stream)
    dec = proto.FrameDecoder()
    frames = []
    for chunk in chunked(stream, random.Random(split_seed)):
        frames += dec.feed(chunk)
        # bounded: at most one packet in progress is held, whatever the stream
        assert len(dec._buf) < proto.HEADER_SIZE + proto.MAX_PAYLOAD + proto.CRC_SIZE
    assert frames == frames_whole  # the split into reads changes nothing
    allowed = _adc_crc_valid(stream)
    assert {_frame_key(f) for f in frames} <= allowed
    assert {(m.type, m.payload) for m in dec.messages} <= allowed
    # an intact frame survives whatever was done around it
    for p in packets:
        if p[2] == proto.MSG_DATA and p in stream:
            assert (proto.MSG_DATA, p[4:-2]) in {_frame_key(f) for f in frames}


def test_adc_decoder_random_bytes_and_no_sync_stay_bounded():
    rng = random.Random(18)
    dec = proto.FrameDecoder()
    for _ in range(2000):
        dec.feed(rng.randbytes(rng.randint(1, 512)))
        assert len(dec._buf) < proto.HEADER_SIZE + proto.MAX_PAYLOAD + proto.CRC_SIZE
    assert dec.garbage_bytes > 0
    # a line that never sends the sync byte pair: nothing kept, nothing grows
    dec = proto.FrameDecoder()
    for _ in range(1000):
        assert dec.feed(b"\xa5\x00" * 256) == []
        assert len(dec._buf) <= 1
    # a false sync that announces the longest payload holds at most that many bytes
    dec = proto.FrameDecoder()
    false = proto.SYNC + bytes((proto.MSG_INFO, proto.MAX_PAYLOAD))
    for _ in range(1000):
        dec.feed(false + rng.randbytes(40))
        assert len(dec._buf) < proto.HEADER_SIZE + proto.MAX_PAYLOAD + proto.CRC_SIZE


class _ScriptedAdcSerial:
    """The pyserial surface PotentiometerBoard uses; answers its commands with the codec's
    encoders and, after START, hands out ``stream`` in chunks of ``split`` sizes."""

    def __init__(self, stream: bytes, rng: random.Random, channels: int = 2, reply_plan=()) -> None:
        self.stream, self.rng = stream, rng
        #: (reply number, mutator, seed): the board's k-th reply (INFO or ACK) mutated
        self.reply_plan = {k: (name, seed) for k, name, seed in reply_plan}
        self.replies = 0
        self.bits = 12
        self.channels = channels
        self.timeout = 0
        self.out = bytearray()
        self.commands = proto.FrameDecoder(any_type=True)
        self.streaming = False

    def write(self, data):
        self.commands.feed(bytes(data))
        while self.commands.messages:
            m = self.commands.messages.popleft()
            if m.type == proto.CMD_IDENTIFY:
                reply = proto.encode_info("1.0.0", self.channels, self.bits, 200.0, False)
            else:
                reply = proto.encode_ack(m.type)
            name, seed = self.reply_plan.get(self.replies, (None, 0))
            self.replies += 1
            self.out += BLIND[name](reply, random.Random(seed)) if name else reply
            if m.type == proto.CMD_START and not self.streaming:
                self.streaming = True
                self.out += self.stream
        return len(data)

    def read(self, n):
        if not self.out:
            if self.timeout:
                time.sleep(min(self.timeout, 0.002))  # a real port waits in select()
            return b""
        k = min(n, self.rng.randint(1, 200))
        data, self.out = bytes(self.out[:k]), self.out[k:]
        return data

    def reset_input_buffer(self):
        self.out.clear()

    def close(self):
        pass


def _adc_board(ser) -> PotentiometerBoard:
    with mock.patch.object(serial, "serial_for_url", lambda *a, **k: ser):
        adc = PotentiometerBoard("fuzz://adc", timeout_s=0.2)
        adc.open()
    return adc


@FUZZ
@given(
    seq0=st.one_of(st.integers(0, 0xFFFF), st.just(0xFFF0)),
    t0=st.one_of(st.integers(0, 2**32 - 1), st.just(2**32 - 20_000)),
    counts=_adc_counts,
    plan=_blind_plan
    | st.lists(
        st.tuples(st.integers(0, 29), st.just("forge_count"), st.integers(0, 2**32)), max_size=3
    ),
    seed=st.integers(0, 2**16),
)
# found by this test: a replayed frame was taken as a new sample, 65536 frames and 71.6 min
# later (both counters unwrapped one more time), and so was every frame after it
@example(
    seq0=65520,
    t0=4_294_947_296,
    counts=[(1, 2211), (1965, 256)],
    plan=[(0, "replay_packet", 0)],
    seed=5598,
)
# found by this test: a CRC-valid frame with a count of 4096 from a 12-bit board was taken
@example(seq0=0, t0=0, counts=[(1, 2)], plan=[(0, "forge_count", 0)], seed=0)
def test_adc_driver_samples_carry_only_what_the_board_sent(seq0, t0, counts, plan, seed):
    """Every sample is a frame the board sent, with its counter and clock unwrapped right
    (the k-th frame sent: seq0 + k, t0 + 5000 k), in order; then the documented timeout."""
    packets = _adc_packets(seq0, t0, counts, 0)
    blind = [p for p in plan if p[1] != "forge_count"]
    for index, _, value in (p for p in plan if p[1] == "forge_count"):
        if index < len(packets):
            # a right CRC around a count no 12-bit ADC reads (4096..65535)
            k, f = index, proto.FrameDecoder().feed(packets[index])[0]
            c = list(f.counts)
            c[value % 2] = 4096 + value % (65536 - 4096)
            packets[k] = proto.encode_frame(f.seq, f.t_device_us, c)
    stream = mutate_stream(packets, blind)
    allowed = _adc_crc_valid(stream)
    ser = _ScriptedAdcSerial(stream, random.Random(seed))
    adc = _adc_board(ser)
    adc.start()
    samples = []
    for _ in range(10_000):  # the hang detector: the stream is a few kB
        got = adc.read_available()
        samples += got
        if not ser.out and not got:
            break
    else:
        raise AssertionError("read_available() never drained the stream")
    with pytest.raises(AdcError, match="fuzz://adc stopped streaming"):
        adc.read(1, timeout_s=0.05)
    sent = {(p[4:-2]): k for k, p in enumerate(packets)}
    last = None
    for s in samples:
        assert s.counts.max() <= 4095, s  # the INFO said 12 bits
        key = proto.encode_frame(s.seq, s.t_device_us, s.counts)[4:-2]
        assert (proto.MSG_DATA, key) in allowed, s
        k = sent.get(key)
        if k is None:
            continue  # a CRC-valid packet the mutation made: not the board's, never its clock
        assert (s.seq, s.t_device_us) == (seq0 + k, t0 + 5000 * k), (k, s, plan)
        assert last is None or k > last, (k, last, plan)
        last = k
    adc.close()


# -- Tekscan bridge --------------------------------------------------------------------------

TK_ROWS, TK_COLS = 4, 6


def _tk_frames(seq0: int, images: list[bytes]) -> list[bytes]:
    return [
        tb.encode_frame(
            seq0 + k, 1_000_000 + 10_000 * k, np.frombuffer(img, np.uint8).reshape(TK_ROWS, TK_COLS)
        )
        for k, img in enumerate(images)
    ]


def _tk_reshaped(frame: bytes, rng: random.Random) -> bytes:
    """The same cells re-encoded (right CRC) with another shape of the same size: a FRAME
    that is well-formed, of the right length, and not this sensor's."""
    _, _, _, _, seq, t_us = tb.HEADER.unpack_from(frame)
    cells = np.frombuffer(frame[tb.HEADER_SIZE + 4 : -4], np.uint8)
    rows = rng.choice([r for r in (1, 2, 3, 8, 12, 24) if r != TK_ROWS])
    return tb.encode_frame(seq, t_us, cells.reshape(rows, -1))


def _tk_crc_valid(stream: bytes) -> set[tuple[int, int, int, bytes]]:
    """Every (type, seq, t_us, payload) some magic in ``stream`` starts with a right CRC."""
    out = set()
    i = stream.find(tb.MAGIC)
    while i >= 0:
        if i + tb.HEADER_SIZE <= len(stream):
            _, _, mtype, n, seq, t_us = tb.HEADER.unpack_from(stream, i)
            end = i + tb.HEADER_SIZE + n
            if end + 4 <= len(stream) and zlib.crc32(stream[i:end]) == int.from_bytes(
                stream[end : end + 4], "little"
            ):
                out.add((mtype, seq, t_us, stream[i + tb.HEADER_SIZE : end]))
        i = stream.find(tb.MAGIC, i + 1)
    return out


_tk_images = st.lists(
    st.binary(min_size=TK_ROWS * TK_COLS, max_size=TK_ROWS * TK_COLS), min_size=1, max_size=12
)
_tk_plan = st.lists(
    st.tuples(
        st.integers(0, 14),
        st.sampled_from(sorted(BLIND) + list(REORDER) + ["reshape"]),
        st.integers(0, 2**32),
    ),
    max_size=6,
)


def _tk_mutate(packets: list[bytes], plan) -> bytes:
    packets = list(packets)
    blind = []
    for index, name, seed in plan:
        if name == "reshape":
            if index < len(packets):
                packets[index] = _tk_reshaped(packets[index], random.Random(seed))
        else:
            blind.append((index, name, seed))
    return mutate_stream(packets, blind)


HELLO = tb.BridgeHello(TK_ROWS, TK_COLS, 100.0, "6077", "fuzz")


@FUZZ
@given(
    seq0=st.integers(0, 2**32 - 1),
    images=_tk_images,
    plan=_tk_plan,
    split_seed=st.integers(0, 2**16),
)
def test_tekscan_decoder_takes_only_crc_valid_messages(seq0, images, plan, split_seed):
    packets = [tb.encode_hello(HELLO)] + _tk_frames(seq0, images)
    # a live stream goes on: the zeros resolve any false header still waiting for its bytes
    stream = _tk_mutate(packets, plan) + bytes(tb.MAX_PAYLOAD[tb.MSG_ERROR] + 64)
    payload = tb.FRAME_HEAD.size + TK_ROWS * TK_COLS  # as the client sets it from the HELLO
    whole = tb.BridgeDecoder()
    whole.frame_payload = payload
    whole = whole.feed(stream)
    dec = tb.BridgeDecoder()
    dec.frame_payload = payload
    got = []
    for chunk in chunked(stream, random.Random(split_seed)):
        got += dec.feed(chunk)
        assert len(dec._buf) < tb.HEADER_SIZE + tb.MAX_PAYLOAD[tb.MSG_FRAME] + tb.CRC_SIZE
    assert got == whole
    allowed = _tk_crc_valid(stream)
    assert {(m.type, m.seq, m.t_us, m.payload) for m in got} <= allowed
    for p in packets:
        if p in stream:
            assert any(
                tb.encode_message(m.type, m.payload, seq=m.seq, t_us=m.t_us) == p for m in got
            )


class _ScriptedBridge:
    """A one-connection bridge on 127.0.0.1: ``hello`` on connect, ``stream`` after START, then
    a FRAME no mutation touched (the end marker) and silence."""

    def __init__(self, hello: bytes, stream: bytes, end: bytes, seed: int) -> None:
        self.hello, self.stream, self.end = hello, stream, end
        self.rng = random.Random(seed)
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        self.listener.settimeout(10)
        try:
            conn, _ = self.listener.accept()
        except OSError:
            return
        with conn:
            conn.settimeout(10)
            try:
                conn.sendall(self.hello)
                got = b""
                while tb.encode_start() not in got:
                    more = conn.recv(4096)
                    if not more:
                        return
                    got += more
                data = self.stream + self.end + bytes(tb.MAX_PAYLOAD[tb.MSG_ERROR] + 64)
                for c in chunked(data, self.rng, 700):
                    conn.sendall(c)
                self.done.wait(10)
            except OSError:
                pass

    def close(self) -> None:
        self.done.set()
        self.listener.close()
        self.thread.join(10)


@settings(FUZZ, max_examples=max(1, EXAMPLES * 2 // 3))
@given(
    seq0=st.integers(0, 2**32 - 1),
    images=_tk_images,
    plan=_tk_plan,
    hello_plan=st.lists(
        st.tuples(st.just(0), st.sampled_from(sorted(BLIND)), st.integers(0, 2**32)), max_size=1
    ),
    seed=st.integers(0, 2**16),
)
def test_tekscan_client_delivers_only_frames_the_bridge_sent(seq0, images, plan, hello_plan, seed):
    """Each LiveFrame is a FRAME the bridge sent, whole, of the HELLO's shape, in order; a
    broken HELLO or a lost stream is the documented TekscanError naming host:port."""
    frames = _tk_frames(seq0, images)
    hello = mutate_stream([tb.encode_hello(HELLO)], hello_plan)
    end_seq = (seq0 + len(images) + 100) % tb.SEQ_MODULO
    end = tb.encode_frame(end_seq, 9_000_000_000, np.zeros((TK_ROWS, TK_COLS), np.uint8))
    bridge = _ScriptedBridge(hello, _tk_mutate(frames, plan), end, seed)
    client = tb.TekscanBridgeClient("127.0.0.1", bridge.port, timeout_s=0.3, reconnect=False)
    got = []
    try:
        client.open()
        for _ in range(200):  # the hang detector: each read waits at most timeout_s
            got += client.read(1)
            if got[-1].index == end_seq:
                break
        else:
            raise AssertionError("the end marker never came")
    except TekscanError as exc:
        assert f"127.0.0.1:{bridge.port}" in str(exc) and "\n" not in str(exc)
    finally:
        client.close()
        bridge.close()
    sent = {tb.HEADER.unpack_from(p)[4]: p for p in frames}
    last = None
    for f in got:
        assert f.raw.shape == (TK_ROWS, TK_COLS), f.raw.shape
        if f.index == end_seq:
            continue
        p = sent.get(f.index)
        assert p is not None and tb.encode_frame(f.index, round(f.t_s * 1e6), f.raw) == p, f
        assert last is None or (f.index - last) % tb.SEQ_MODULO < tb.SEQ_MODULO // 2
        last = f.index


def test_tekscan_false_headers_before_the_hello_cost_no_huge_checksums():
    """Before its HELLO the client takes no FRAME length: 1 MiB of headers announcing the
    largest FRAME costs checksums over a few times the bytes received, not 1 MiB each
    (counted in bytes checksummed, not timed), and the HELLO behind them is found."""
    false_frame = tb.HEADER.pack(tb.MAGIC, 1, tb.MSG_FRAME, tb.MAX_PAYLOAD[tb.MSG_FRAME], 0, 0)
    junk = false_frame * ((1 << 20) // len(false_frame))
    end = tb.encode_frame(7, 1, np.zeros((TK_ROWS, TK_COLS), np.uint8))
    bridge = _ScriptedBridge(junk + tb.encode_hello(HELLO), b"", end, 18)
    checksummed = [0]
    crc32 = zlib.crc32

    def counting(data, *a):
        checksummed[0] += len(data)
        return crc32(data, *a)

    client = tb.TekscanBridgeClient("127.0.0.1", bridge.port, timeout_s=30.0, reconnect=False)
    try:
        with mock.patch.object(tb.zlib, "crc32", counting):
            assert client.open() == HELLO
            assert [f.index for f in client.read(1)] == [7]
    finally:
        client.close()
        bridge.close()
    assert checksummed[0] < 4 * len(junk), checksummed[0]


def test_tekscan_decoder_memory_is_bounded_on_any_stream():
    false_frame = tb.HEADER.pack(tb.MAGIC, 1, tb.MSG_FRAME, 0xFFFFFFFF, 0, 0)
    rng = random.Random(18)
    for stream in (false_frame * 4000, b"TK" * 40_000, rng.randbytes(80_000), b"T\x00" * 40_000):
        dec = tb.BridgeDecoder()
        dec.frame_payload = tb.FRAME_HEAD.size + TK_ROWS * TK_COLS
        for i in range(0, len(stream), 4096):
            assert dec.feed(stream[i : i + 4096]) == []
            # a declared 4 GiB message is a false magic: nothing waits for it
            assert len(dec._buf) <= tb.HEADER_SIZE + tb.MAX_PAYLOAD[tb.MSG_ERROR] + tb.CRC_SIZE
        assert dec.garbage_bytes > 0


@settings(FUZZ, max_examples=max(1, EXAMPLES // 3))
@given(
    reply_plan=st.lists(
        st.tuples(st.integers(0, 5), st.sampled_from(sorted(BLIND)), st.integers(0, 2**32)),
        min_size=1,
        max_size=4,
    )
)
def test_adc_driver_mutated_replies_give_the_right_info_or_its_error(reply_plan):
    """INFO and ACKs mutated (a resend may still get a good one): open() and start() give
    the board's own INFO, or an AdcError naming the port, within the timeout."""
    ser = _ScriptedAdcSerial(b"", random.Random(0), reply_plan=reply_plan)
    try:
        with mock.patch.object(serial, "serial_for_url", lambda *a, **k: ser):
            adc = PotentiometerBoard("fuzz://adc", timeout_s=0.2)
            info = adc.open()
        assert (info.firmware_version, info.channels, info.resolution_bits, info.rate_hz) == (
            "1.0.0",
            2,
            12,
            200.0,
        )
        adc.start()
        adc.close()
    except AdcError as exc:
        assert "fuzz://adc" in str(exc) and "\n" not in str(exc), str(exc)


@pytest.mark.parametrize("bits", [0, 17, 255])
def test_adc_info_with_an_impossible_resolution_is_refused(bits):
    """Counts travel as u16: an INFO (CRC right) saying 0 or more than 16 bits is not this
    protocol's board, and would make every channel look stuck or no count out of range."""
    ser = _ScriptedAdcSerial(b"", random.Random(0))
    ser.bits = bits
    with pytest.raises(AdcError, match=f"fuzz://adc reports a {bits}-bit ADC, expected 1 to 16"):
        _adc_board(ser)


def test_servo_late_reply_then_a_lost_one_is_never_the_next_answer():
    """A reply later than its timeout, then the next request's replies lost: the late one
    arrives while the driver waits for another register, with the same id and often the
    same length. Only the resynchronising marker keeps it from being taken."""
    raw = [
        dict(position=123456, velocity=77, pwm=100, load=200, voltage=110, temperature=30),
        dict(position=-654321, velocity=-5, pwm=-300, load=-20, voltage=120, temperature=41),
    ]
    ops = [("read", 1, r) for r in READ_REGS] + [("sample",), ("read", 2, reg.PRESENT_TEMPERATURE)]
    for k in range(24):
        for seed in range(4):
            # k late; its retry (k + 1) answered; the next request's first two tries lost,
            # so that it waits while the late reply comes in
            plan = {k: ("late", seed), k + 2: ("drop", 0), k + 3: ("drop", 0)}
            run_servo_session(raw, plan, ops)

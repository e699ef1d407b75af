"""One test suite, two boards: the ADC driver against the Python twin and the real firmware.

The firmware is ``firmware_notes/adc_firmware/adc_firmware.ino`` built for the Uno and run in
simavr (``haptic.virtual.adc_firmware``); its tests skip, naming the Debian packages, where
the toolchain is absent. The twin is configured as the Uno is (10 bits, 1..1000 Hz, no
noise), so that both boards must give the same counts and the same replies. Rates are
checked on the board's own clock (DATA ``t_us``), which for the firmware is simulated time.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
import serial

from haptic.config import ChannelCalibration
from haptic.drivers import adc_protocol as proto
from haptic.drivers.potentiometer import PotentiometerBoard, counts_to_deg
from haptic.errors import AdcError
from haptic.virtual import adc_firmware
from haptic.virtual.adc_board import VirtualAdcBoard
from haptic.virtual.faults import parse_fault

#: degrees == counts: the plant's angle is the count the twin sends
IDENTITY = ChannelCalibration(counts_a=0.0, deg_a=0.0, counts_b=1000.0, deg_b=1000.0)
CAL = ChannelCalibration(counts_a=100.0, deg_a=0.0, counts_b=900.0, deg_b=80.0)
BOARDS = ("twin", "firmware")


class CountsPlant:
    def __init__(self, c0: float, c1: float) -> None:
        self.angles = (c0, c1)

    def distal_deg(self) -> tuple[float, float]:
        return self.angles


class Board:
    """A started board of either kind, with the same controls."""

    def __init__(self, kind: str, faults: tuple[str, ...], counts: tuple[int, int]) -> None:
        self.kind = kind
        specs = [parse_fault(f) for f in faults]
        if kind == "twin":
            self._plant = CountsPlant(*counts)
            self.dev = VirtualAdcBoard(
                self._plant,
                (IDENTITY, IDENTITY),
                specs,
                resolution_bits=10,
                max_rate_hz=1000.0,
                noise_counts=0.0,
                seed=3,
            )
        else:
            self.dev = adc_firmware.FirmwareAdcBoard(
                None, faults=specs, seed=3, initial_counts=counts
            )
        self.dev.start()
        self.port = self.dev.port
        for ch, c in enumerate(counts):
            self.set_counts(ch, c)

    def set_counts(self, ch: int, counts: int) -> None:
        if self.kind == "twin":
            a = list(self._plant.angles)
            a[ch] = counts
            self._plant.angles = tuple(a)
        else:
            self.dev.set_counts(ch, counts)

    def stop(self) -> None:
        self.dev.stop()


@pytest.fixture(scope="session")
def firmware_built():
    missing = adc_firmware.missing_packages()
    if missing:
        pytest.skip("the simulated ADC firmware needs the Debian packages " + " ".join(missing))
    adc_firmware.build()


@pytest.fixture(params=BOARDS)
def make_board(request):
    if request.param == "firmware":
        request.getfixturevalue("firmware_built")
    made: list[Board] = []

    def make(*faults: str, counts: tuple[int, int] = (300, 700)) -> Board:
        b = Board(request.param, faults, counts)
        made.append(b)
        return b

    yield make
    for b in made:
        b.stop()


def driver(b: Board, timeout_s: float = 1.0, rate_hz: float = 200.0) -> PotentiometerBoard:
    return PotentiometerBoard(b.port, calibration=(CAL, CAL), rate_hz=rate_hz, timeout_s=timeout_s)


def test_identify(make_board):
    b = make_board()
    with driver(b) as adc:
        info = adc.info
    assert (info.firmware_version, info.channels, info.resolution_bits, info.rate_hz) == (
        "1.0.0",
        2,
        10,
        200.0,
    )


def test_start_and_stop(make_board):
    b = make_board()
    with driver(b) as adc:
        adc.start()
        assert len(adc.read(20)) >= 20
        adc.stop()
        # Frames sent before STOP's ACK came before it on the line; after it there are none.
        time.sleep(0.1)
        assert adc.read_available() == []
        adc.start()
        assert len(adc.read(5)) >= 5


@pytest.mark.parametrize("rate_hz", [50.0, 200.0, 500.0])
def test_rate_on_the_board_clock(make_board, rate_hz):
    b = make_board()
    with driver(b, rate_hz=rate_hz) as adc:
        adc.start()
        samples = adc.read(40)
        adc.stop()
    seqs = [s.seq for s in samples]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))) and adc.stats.dropped == 0
    period_us = np.diff([s.t_device_us for s in samples])
    # micros() on the AVR has a 4 us step; the twin's clock is exact
    assert abs(float(np.median(period_us)) - 1e6 / rate_hz) <= 8


def test_sequence_gaps_are_counted_exactly(make_board):
    b = make_board()
    # The twin is told to lose frames; the firmware loses them for real above what
    # 115200 baud carries (16-byte frames: about 720 Hz), spending their sequence numbers.
    if b.kind == "twin":
        b.stop()
        b = make_board("adc.gap=0.25")
    rate = 500.0 if b.kind == "twin" else 1000.0
    with driver(b, rate_hz=rate) as adc:
        adc.start()
        samples = adc.read(300)
        adc.stop()
    seqs = [s.seq for s in samples]
    missing = (seqs[-1] - seqs[0] + 1) - len(seqs)
    assert missing > 0 and adc.stats.dropped == missing and adc.stats.crc_errors == 0
    # a lost frame's tick still happened: the board clock advances one period per seq
    span_us = samples[-1].t_device_us - samples[0].t_device_us
    assert abs(span_us / (seqs[-1] - seqs[0]) - 1e6 / rate) <= 8


def test_counts_and_calibration(make_board):
    b = make_board(counts=(300, 700))
    with driver(b) as adc:
        adc.start()
        first = adc.read(10)
        b.set_counts(0, 900)
        b.set_counts(1, 100)
        deadline = time.monotonic() + 5
        later = []
        while time.monotonic() < deadline and not (later and list(later[-1].counts) == [900, 100]):
            later = adc.read(1)
    assert [list(s.counts) for s in first[-3:]] == [[300, 700]] * 3
    np.testing.assert_allclose(
        first[-1].angle_deg, [counts_to_deg(300, CAL), counts_to_deg(700, CAL)]
    )
    np.testing.assert_allclose(first[-1].angle_deg, [20.0, 60.0])
    assert list(later[-1].counts) == [900, 100]
    np.testing.assert_allclose(later[-1].angle_deg, [80.0, 0.0])


def test_stuck_rail_is_flagged(make_board):
    b = make_board("adc.stuck=1")
    with driver(b) as adc:
        adc.start()
        samples = adc.read(50)
        assert adc.stuck_channels(samples) == [1]
    assert all(s.counts[1] >= 1022 for s in samples) and all(s.counts[0] == 300 for s in samples)


def test_healthy_channels_are_not_stuck(make_board):
    b = make_board()
    with driver(b) as adc:
        adc.start()
        assert adc.stuck_channels(adc.read(50)) == []


def test_resync_after_garbage(make_board):
    b = make_board("adc.garbage=0.3")
    with driver(b) as adc:
        adc.start()
        samples = adc.read(150)
        adc.stop()
    s = adc.stats
    assert s.garbage_bytes > 0 and s.resyncs > 0
    assert all(list(x.counts) == [300, 700] for x in samples)


def test_bad_crc_from_the_board_is_a_counted_gap(make_board):
    b = make_board("adc.crc=0.2")
    with driver(b) as adc:
        adc.start()
        samples = adc.read(150)
        adc.stop()
    s = adc.stats
    assert s.crc_errors > 0 and s.dropped >= 1
    assert all(list(x.counts) == [300, 700] for x in samples)  # nothing corrupt gets through


def test_bad_crc_to_the_board_is_ignored(make_board):
    b = make_board()
    with serial.Serial(b.port, 115200, timeout=0) as ser:
        dec = proto.FrameDecoder()
        bad = bytearray(proto.encode_command(proto.CMD_IDENTIFY))
        bad[-1] ^= 0xFF
        ser.write(bytes(bad))
        _pump(ser, dec, 0.3)
        assert not dec.messages
        ser.write(proto.encode_command(proto.CMD_IDENTIFY))
        assert _reply(ser, dec).type == proto.MSG_INFO


def test_stall_times_out_naming_the_port_and_keeps_what_was_read(make_board):
    b = make_board("adc.stall@0.2")
    with driver(b, timeout_s=0.5) as adc:
        adc.start()
        with pytest.raises(AdcError, match=f"ADC board on {b.port} stopped streaming"):
            adc.read(100_000)
        kept = adc.read_available()
    # 0.2 s of the board's time at 200 Hz: everything sent before the stall is kept
    assert 20 <= len(kept) <= 60


def test_mute_board_gives_the_identify_timeout(make_board):
    b = make_board("adc.mute")
    adc = driver(b, timeout_s=0.3)
    with pytest.raises(AdcError, match=f"no reply from the ADC board on {b.port} within 0.3 s"):
        adc.open()


def test_disconnect_raises_naming_the_port(make_board):
    b = make_board("adc.disconnect@0.2")
    adc = driver(b)
    adc.open()
    adc.start()
    with pytest.raises(AdcError, match="disconnected"):
        adc.read(100_000, timeout_s=3.0)
    adc.close()


# ---- the differential test: one command script, both boards, the same replies --------------


def _pump(ser, dec, seconds: float) -> list[proto.AdcFrame]:
    frames = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ser.timeout = max(min(end - time.monotonic(), 0.05), 0)
        frames += dec.feed(ser.read(4096))
    return frames


def _reply(
    ser, dec, timeout_s: float = 2.0, what: str = "", frames: list[proto.AdcFrame] | None = None
) -> proto.Message:
    """The next message; frames decoded meanwhile go to ``frames``."""
    end = time.monotonic() + timeout_s
    while not dec.messages and time.monotonic() < end:
        got = _pump(ser, dec, 0.02)
        if frames is not None:
            frames += got
    assert dec.messages, f"no reply to {what}" if what else "no reply"
    return dec.messages.popleft()


def _bad_crc(packet: bytes) -> bytes:
    b = bytearray(packet)
    b[-2] ^= 0x55
    return bytes(b)


SCRIPT: list[tuple[str, bytes, bool]] = [  # (what, bytes sent, whether a reply is due)
    ("stop when idle", proto.encode_command(proto.CMD_STOP), True),
    ("identify", proto.encode_command(proto.CMD_IDENTIFY), True),
    ("set rate 250 Hz", proto.encode_command(proto.CMD_SET_RATE, 250.0), True),
    ("identify at 250 Hz", proto.encode_command(proto.CMD_IDENTIFY), True),
    ("rate below range", proto.encode_command(proto.CMD_SET_RATE, 0.5), True),
    ("rate above range", proto.encode_command(proto.CMD_SET_RATE, 5000.0), True),
    ("set rate with 3 bytes", proto.encode_packet(proto.CMD_SET_RATE, b"\x10\x27\x00"), True),
    ("identify with a payload", proto.encode_packet(proto.CMD_IDENTIFY, b"\x00"), True),
    ("start with a payload", proto.encode_packet(proto.CMD_START, b"\x01\x02"), True),
    ("unknown command 0x05", proto.encode_packet(0x05), True),
    ("unknown command 0x7f with payload", proto.encode_packet(0x7F, b"abc"), True),
    ("DATA sent to the board", proto.encode_frame(1, 2, [3, 4]), True),
    ("INFO sent to the board", proto.encode_info("1.0.0", 2, 10, 200.0, False), True),
    ("identify with a bad CRC", _bad_crc(proto.encode_command(proto.CMD_IDENTIFY)), False),
    (
        "garbage then identify",
        b"\x00\xa5\x13\x37\x5a" + proto.encode_command(proto.CMD_IDENTIFY),
        True,
    ),
    ("start", proto.encode_command(proto.CMD_START), True),
    ("identify while streaming", proto.encode_command(proto.CMD_IDENTIFY), True),
    ("start while streaming", proto.encode_command(proto.CMD_START), True),
    ("set rate while streaming", proto.encode_command(proto.CMD_SET_RATE, 100.0), True),
    ("stop", proto.encode_command(proto.CMD_STOP), True),
    ("identify after stop", proto.encode_command(proto.CMD_IDENTIFY), True),
    ("start again", proto.encode_command(proto.CMD_START), True),
    ("stop again", proto.encode_command(proto.CMD_STOP), True),
]


def _run_script(b: Board) -> tuple[list[tuple[str, int, bytes]], list[proto.AdcFrame]]:
    replies, frames = [], []
    with serial.Serial(b.port, 115200, timeout=0) as ser:
        ser.reset_input_buffer()
        dec = proto.FrameDecoder()
        for what, packet, due in SCRIPT:
            ser.write(packet)
            if due:
                m = _reply(ser, dec, what=f"{what} from the {b.kind}", frames=frames)
                replies.append((what, m.type, m.payload))
            frames += _pump(ser, dec, 0.15)  # a little stream between commands, and no late reply
            while dec.messages:
                m = dec.messages.popleft()
                replies.append((what + " (extra)", m.type, m.payload))
    return replies, frames


def test_differential_same_script_same_replies(firmware_built):
    results = {}
    for kind in BOARDS:
        b = Board(kind, (), (300, 700))
        try:
            results[kind] = _run_script(b)
        finally:
            b.stop()
    (twin_replies, twin_frames), (fw_replies, fw_frames) = results["twin"], results["firmware"]
    for t, f in zip(twin_replies, fw_replies, strict=False):
        assert t == f, f"{t[0]}: twin {t[1]:#x} {t[2].hex()} vs firmware {f[1]:#x} {f[2].hex()}"
    assert len(twin_replies) == len(fw_replies) == sum(due for _, _, due in SCRIPT)
    # DATA: the same counts from both, every sequence number once (time stamps differ)
    for kind, frames in (("twin", twin_frames), ("firmware", fw_frames)):
        assert frames and all(f.counts == (300, 700) for f in frames), kind
        seqs = [f.seq for f in frames]
        gaps = [(a, b) for a, b in zip(seqs, seqs[1:], strict=False) if b != a + 1]
        assert not gaps, f"the {kind}'s sequence jumps at {gaps}"

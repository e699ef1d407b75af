"""The pyserial driver against the virtual board on a pty: each fault, its documented behaviour."""

from __future__ import annotations

import errno
import os
import threading
import time

import numpy as np
import pytest
import serial

from haptic.config import AdcConfig, ChannelCalibration
from haptic.drivers import adc_protocol as proto
from haptic.drivers.potentiometer import (
    PotentiometerBoard,
    counts_to_deg,
    deg_to_counts,
)
from haptic.errors import AdcError, ConfigError
from haptic.virtual.adc_board import VirtualAdcBoard
from haptic.virtual.faults import parse_fault

CAL_L = ChannelCalibration(counts_a=600.0, deg_a=0.0, counts_b=3400.0, deg_b=90.0)
CAL_R = ChannelCalibration(
    counts_a=3500.0, deg_a=0.0, counts_b=700.0, deg_b=80.0
)  # mounted reversed


class FixedPlant:
    """Distal angles that the test sets; the rest of the Plant protocol is not needed here."""

    def __init__(self, left: float = 30.0, right: float = 50.0) -> None:
        self.angles = (left, right)

    def distal_deg(self) -> tuple[float, float]:
        return self.angles


def board(*faults: str, **kwargs) -> VirtualAdcBoard:
    kwargs.setdefault("seed", 7)
    return VirtualAdcBoard(FixedPlant(), (CAL_L, CAL_R), [parse_fault(f) for f in faults], **kwargs)


def driver(vb: VirtualAdcBoard, timeout_s: float = 0.5) -> PotentiometerBoard:
    return PotentiometerBoard(
        vb.port, calibration=(CAL_L, CAL_R), rate_hz=500.0, timeout_s=timeout_s
    )


def test_calibration_is_one_function_both_ways():
    counts = np.array([600.0, 2000.0, 3400.0])
    deg = counts_to_deg(counts, CAL_L)
    np.testing.assert_allclose(deg, [0.0, 45.0, 90.0])
    np.testing.assert_allclose(deg_to_counts(deg, CAL_L), counts)
    np.testing.assert_allclose(counts_to_deg(deg_to_counts(40.0, CAL_R), CAL_R), 40.0)


def test_identify_stream_and_convert():
    with board() as vb, driver(vb) as adc:
        assert adc.info.firmware_version == "1.0.0"
        assert (adc.info.channels, adc.info.resolution_bits) == (2, 12)
        adc.start()
        samples = adc.read(100)
        adc.stop()
    assert len(samples) >= 100
    seqs = [s.seq for s in samples]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    angles = np.stack([s.angle_deg for s in samples])
    np.testing.assert_allclose(angles.mean(axis=0), [30.0, 50.0], atol=0.2)  # noise is ~1 count
    assert samples[0].counts.dtype == np.uint16
    assert all(b.t_s >= a.t_s for a, b in zip(samples, samples[1:], strict=False))
    # The board clock ticks at the rate asked: 2000 us at 500 Hz.
    assert np.all(np.diff([s.t_device_us for s in samples]) == 2000)
    assert adc.stats.frames == len(samples) and adc.stats.dropped == 0


def test_counters_unwrap_across_the_board_wrap():
    with board(seq_start=65530, clock_start_us=(1 << 32) - 20_000) as vb, driver(vb) as adc:
        adc.start()
        samples = adc.read(40)
    seqs = np.array([s.seq for s in samples])
    t_us = np.array([s.t_device_us for s in samples])
    assert seqs[0] == 65530 and seqs[-1] > 65536
    assert np.all(np.diff(seqs) == 1)
    assert t_us[-1] > 1 << 32 and np.all(np.diff(t_us) > 0)


def test_garbage_and_crc_faults_are_counted_and_survived():
    with board("adc.garbage=0.3", "adc.crc=0.2") as vb, driver(vb) as adc:
        adc.start()
        samples = adc.read(200)
        adc.stop()
    s = adc.stats
    assert s.crc_errors > 0 and s.garbage_bytes > 0 and s.resyncs > 0
    # A frame that fails its CRC is a gap in the sequence: the driver counts it as dropped.
    assert s.dropped >= s.crc_errors * 0.8
    np.testing.assert_allclose(
        np.stack([x.angle_deg for x in samples]).mean(axis=0), [30, 50], atol=0.3
    )


def test_gap_fault_counts_dropped_frames_exactly():
    with board("adc.gap=0.25") as vb, driver(vb) as adc:
        adc.start()
        samples = adc.read(200)
        adc.stop()
    seqs = [x.seq for x in samples]
    missing = (seqs[-1] - seqs[0] + 1) - len(seqs)
    assert missing > 0
    assert adc.stats.dropped == missing
    assert adc.stats.crc_errors == 0


def test_stuck_channel_is_flagged():
    with board("adc.stuck=1") as vb, driver(vb) as adc:
        adc.start()
        samples = adc.read(50)
        assert adc.stuck_channels(samples) == [1]
    assert all(x.counts[1] >= 4090 for x in samples)


def test_healthy_channels_are_not_stuck():
    with board() as vb, driver(vb) as adc:
        adc.start()
        assert adc.stuck_channels(adc.read(50)) == []


def test_stall_times_out_naming_the_port_and_keeps_what_was_read():
    with board("adc.stall@0.2") as vb, driver(vb, timeout_s=0.3) as adc:
        adc.start()
        with pytest.raises(AdcError, match=f"ADC board on {vb.port} stopped streaming") as exc:
            adc.read(10_000)
        assert exc.value.port == vb.port
        kept = adc.read_available()
    # nothing read before the stall is lost: every frame the board sent is kept (how many it
    # sent in its 0.2 s depends on how busy the machine is, so count, do not estimate)
    assert len(kept) == vb.frames_sent > 0


def test_disconnect_raises_naming_the_port():
    with board("adc.disconnect@0.2") as vb:
        adc = driver(vb)
        adc.open()
        adc.start()
        with pytest.raises(AdcError, match="disconnected"):
            adc.read(10_000, timeout_s=2.0)
        assert len(adc.read_available()) > 20
        adc.close()  # closing a port that is gone does not raise


def test_mute_board_gives_the_identify_timeout():
    with board("adc.mute") as vb:
        adc = driver(vb, timeout_s=0.3)
        with pytest.raises(AdcError) as exc:
            adc.open()
    assert str(exc.value) == (
        f"no reply from the ADC board on {vb.port} within 0.3 s: "
        "check the USB cable and that the firmware is flashed"
    )


def test_rate_out_of_range_is_refused():
    with board(max_rate_hz=1000.0) as vb, driver(vb) as adc:
        with pytest.raises(AdcError, match="refused to set the rate to 2000 Hz: rate out of range"):
            adc.start(2000.0)
        adc.start(250.0)
        samples = adc.read(20)
    assert np.all(np.diff([s.t_device_us for s in samples]) == 4000)


def test_read_available_does_not_block():
    # with a 60 s stream timeout a read that waited would take a minute: told apart from a
    # non-blocking one by a bound far from both, not by a latency figure
    with board() as vb, driver(vb, timeout_s=60.0) as adc:
        t0 = time.monotonic()
        assert adc.read_available() == []  # not streaming yet
        assert time.monotonic() - t0 < 30
        adc.start()
        got = []
        while len(got) < 20 and time.monotonic() - t0 < 30:
            got += adc.read_available()
            time.sleep(0.01)
        assert len(got) >= 20


def test_open_stops_a_board_left_streaming():
    with board() as vb:
        first = driver(vb)
        first.open()
        first.start()
        first._ser.close()  # a crashed session: the board keeps streaming
        first._ser = None
        with driver(vb) as second:
            assert second.info.channels == 2


def test_no_such_port():
    with pytest.raises(AdcError, match="no such port /dev/does-not-exist") as exc:
        PotentiometerBoard("/dev/does-not-exist").open()
    assert "adc.port" in exc.value.hint


def test_permission_denied_names_the_dialout_group(monkeypatch):
    def denied(*args, **kwargs):
        raise serial.SerialException(
            errno.EACCES, "could not open port /dev/ttyACM0: [Errno 13] Permission denied"
        )

    monkeypatch.setattr(serial, "Serial", denied)
    with pytest.raises(AdcError, match="permission denied") as exc:
        PotentiometerBoard("/dev/ttyACM0").open()
    assert "dialout" in exc.value.hint


def test_from_config():
    with pytest.raises(ConfigError, match="adc.port"):
        PotentiometerBoard.from_config(AdcConfig())
    b = PotentiometerBoard.from_config(AdcConfig(port="/dev/ttyACM3", rate_hz=100.0, left=CAL_L))
    assert (b.port, b.rate_hz, b.calibration[0]) == ("/dev/ttyACM3", 100.0, CAL_L)


def test_raw_bytes_from_a_foreign_writer_are_skipped():
    """Line noise on a real cable: bytes that are not frames, interleaved with the stream."""
    master, slave = os.openpty()
    import tty

    tty.setraw(slave)
    path = os.ttyname(slave)
    stop = threading.Event()

    def fake_board():
        seq = 0
        while not stop.is_set():
            os.write(master, b"\x00\xff\xa5" + proto.encode_frame(seq, seq * 1000, [1000, 2000]))
            seq += 1
            time.sleep(0.001)

    adc = PotentiometerBoard(path, timeout_s=0.5)
    adc._ser = serial.Serial(path, timeout=0)  # skip identify: this fake answers no commands
    adc._full_scale = 4095
    t = threading.Thread(target=fake_board, daemon=True)
    t.start()
    try:
        samples = adc.read(30)
    finally:
        stop.set()
        t.join()
        adc.close()
        os.close(master)
        os.close(slave)
    assert [s.counts.tolist() for s in samples[:3]] == [[1000, 2000]] * 3
    assert adc.stats.garbage_bytes >= 3 * (len(samples) - 1)
    assert adc.stats.dropped == 0


def test_frames_with_another_channel_count_than_info_are_counted_and_skipped():
    """A frame whose CRC holds but whose channel count is not the one the INFO reply
    declared is noise or a confused board, never a sample."""
    from haptic.drivers.potentiometer import BoardInfo

    master, slave = os.openpty()
    import tty

    tty.setraw(slave)
    path = os.ttyname(slave)
    widths = [2, 3, 2, 1, 2, 6] * 20  # 60 frames of the declared two channels
    data = b"".join(
        proto.encode_frame(seq, (seq + 1) * 1000, [1000 + seq] * n) for seq, n in enumerate(widths)
    )
    adc = PotentiometerBoard(path, timeout_s=0.5)
    adc._ser = serial.Serial(path, timeout=0)  # skip identify: this fake answers no commands
    adc._full_scale = 4095
    adc.info = BoardInfo("test", 2, 12, 500.0)
    try:
        os.write(master, data)
        samples = adc.read(60, timeout_s=5.0)
    finally:
        adc.close()
        os.close(master)
        os.close(slave)
    assert [int(s.counts[0]) - 1000 for s in samples] == [
        seq for seq, n in enumerate(widths) if n == 2
    ]
    assert adc.stats.wrong_channels == widths.count(1) + widths.count(3) + widths.count(6)

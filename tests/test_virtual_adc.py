"""The virtual ADC board at the byte level: plain pyserial and the protocol codec, no driver."""

from __future__ import annotations

import time

import numpy as np
import pytest
import serial

from haptic.config import AdcConfig, ChannelCalibration, RigConfig
from haptic.drivers import adc_protocol as proto
from haptic.drivers.potentiometer import deg_to_counts
from haptic.errors import UsageError
from haptic.virtual.adc_board import KNOWN_FAULTS, VirtualAdcBoard
from haptic.virtual.faults import parse_fault


class FixedPlant:
    def __init__(self, left: float, right: float) -> None:
        self.angles = (left, right)

    def distal_deg(self) -> tuple[float, float]:
        return self.angles


#: a bound that only catches a hang: the board thread shares a possibly very busy machine
HANG_S = 60.0


class Link:
    """pyserial on the board's pty, with the codec."""

    def __init__(self, port: str) -> None:
        self.ser = serial.Serial(port, 115200, timeout=0)
        self.dec = proto.FrameDecoder()
        self.frames: list[proto.AdcFrame] = []

    def send(self, cmd: int, rate_hz: float | None = None) -> None:
        self.ser.write(proto.encode_command(cmd, rate_hz))

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ser.timeout = max(end - time.monotonic(), 0)
            data = self.ser.read(4096)
            self.frames += self.dec.feed(data)

    def reply(self, timeout_s: float = HANG_S) -> proto.Message:
        end = time.monotonic() + timeout_s
        while not self.dec.messages and time.monotonic() < end:
            self.pump(0.01)
        assert self.dec.messages, "no reply"
        return self.dec.messages.popleft()

    def pump_until(self, n_frames: int, timeout_s: float = HANG_S) -> None:
        """Until ``n_frames`` frames are in: a count, whatever the machine's load."""
        end = time.monotonic() + timeout_s
        while len(self.frames) < n_frames and time.monotonic() < end:
            self.pump(0.01)
        assert len(self.frames) >= n_frames, (
            f"{len(self.frames)} of {n_frames} frames within {timeout_s:g} s"
        )

    def ack_of(self, cmd: int) -> None:
        """Until the board acknowledges ``cmd``; every frame it sent before is in by then."""
        while (m := self.reply()).type != proto.MSG_ACK or m.payload != bytes([cmd]):
            pass

    def close(self) -> None:
        self.ser.close()


@pytest.fixture
def link_to():
    made = []

    def make(vb: VirtualAdcBoard) -> Link:
        vb.start()
        link = Link(vb.port)
        made.append((vb, link))
        return link

    yield make
    for vb, link in made:
        link.close()
        vb.stop()


def test_identify_reply(link_to):
    link = link_to(
        VirtualAdcBoard(
            FixedPlant(0, 0), firmware_version="2.3.4", resolution_bits=10, rate_hz=123.0
        )
    )
    link.send(proto.CMD_IDENTIFY)
    msg = link.reply()
    assert msg.type == proto.MSG_INFO
    assert proto.parse_info(msg.payload) == proto.InfoPayload(1, "2.3.4", 2, 10, 123.0, False)


def test_counts_follow_the_plant_through_the_inverse_calibration(link_to):
    cal = (ChannelCalibration(500, 0, 3500, 90), ChannelCalibration(3000, 0, 1000, 60))
    plant = FixedPlant(45.0, 15.0)
    vb = VirtualAdcBoard(plant, cal, noise_counts=1.0, seed=1)
    link = link_to(vb)
    link.send(proto.CMD_SET_RATE, 1000.0)
    assert link.reply().type == proto.MSG_ACK
    link.send(proto.CMD_START)
    assert link.reply().payload == bytes([proto.CMD_START])
    link.pump_until(80)
    counts = np.array([f.counts for f in link.frames], dtype=float)
    expected = [deg_to_counts(45.0, cal[0]), deg_to_counts(15.0, cal[1])]
    np.testing.assert_allclose(counts.mean(axis=0), expected, atol=0.6)
    assert 0.3 < counts.std(axis=0).min() < 2.5  # a little noise, not none
    plant.angles = (-400.0, -400.0)  # far outside the range: clipped to the resolution
    after = vb.next_seq  # frames numbered from here on were made after the change
    link.frames.clear()
    link.pump_until(len(link.frames) + 1)
    while sum(f.seq >= after for f in link.frames) < 20:
        link.pump_until(len(link.frames) + 1)
    assert {f.counts for f in link.frames if f.seq >= after} == {(0, 4095)}  # right runs reversed


def test_rate_limits_and_unknown_types_get_a_nak(link_to):
    link = link_to(VirtualAdcBoard(FixedPlant(0, 0), min_rate_hz=10.0, max_rate_hz=1000.0))
    link.send(proto.CMD_SET_RATE, 5.0)
    assert proto.NAK.unpack(link.reply().payload) == (
        proto.CMD_SET_RATE,
        proto.ERR_RATE_OUT_OF_RANGE,
    )
    link.ser.write(proto.encode_packet(proto.MSG_DATA, b"\x00" * 6))
    assert proto.NAK.unpack(link.reply().payload) == (proto.MSG_DATA, proto.ERR_UNKNOWN_COMMAND)
    link.ser.write(proto.encode_packet(proto.CMD_SET_RATE, b"\x01"))
    assert proto.NAK.unpack(link.reply().payload) == (proto.CMD_SET_RATE, proto.ERR_BAD_LENGTH)


def test_a_command_with_a_bad_crc_is_ignored(link_to):
    link = link_to(VirtualAdcBoard(FixedPlant(0, 0)))
    bad = bytearray(proto.encode_command(proto.CMD_IDENTIFY))
    bad[-1] ^= 0xFF
    link.ser.write(bytes(bad))
    link.pump(0.1)
    assert not link.dec.messages


def test_stop_stops_the_stream(link_to):
    link = link_to(VirtualAdcBoard(FixedPlant(0, 0)))
    link.send(proto.CMD_START)
    link.pump_until(6)
    link.send(proto.CMD_STOP)
    link.ack_of(proto.CMD_STOP)  # frames sent before the STOP was handled are in
    n = len(link.frames)
    link.pump(0.1)
    assert len(link.frames) == n


def test_frame_rate_matches_the_rate_asked(link_to):
    link = link_to(VirtualAdcBoard(FixedPlant(0, 0)))
    link.send(proto.CMD_SET_RATE, 400.0)
    t_start = time.monotonic()
    link.send(proto.CMD_START)
    link.pump_until(150)
    elapsed_s = time.monotonic() - t_start
    # Timer-driven like the firmware: the clock says 2500 us per frame, and none are skipped.
    t = np.array([f.t_device_us for f in link.frames])
    seq = np.array([f.seq for f in link.frames])
    assert np.all(np.diff(t) == 2500) and np.all(np.diff(seq) == 1)
    # never ahead of the rate: no frame is stamped later than the host's own clock allows
    assert (t[-1] - t[0]) * 1e-6 <= elapsed_s


def test_unknown_fault_lists_the_known_ones():
    with pytest.raises(UsageError, match="unknown fault adc.explode") as exc:
        VirtualAdcBoard(FixedPlant(0, 0), faults=[parse_fault("adc.explode")])
    for name in KNOWN_FAULTS:
        assert f"adc.{name}" in exc.value.hint


def test_faults_of_other_devices_are_ignored():
    vb = VirtualAdcBoard(
        FixedPlant(0, 0), faults=[parse_fault("servos.stall"), parse_fault("adc.gap=0.1")]
    )
    assert [str(f) for f in vb.faults] == ["adc.gap=0.1"]
    vb.stop()


def test_from_config_and_endpoint():
    cfg = RigConfig(adc=AdcConfig(baudrate=230400, left=ChannelCalibration(100, 0, 200, 10)))
    vb = VirtualAdcBoard.from_config(FixedPlant(0, 0), cfg)
    try:
        assert vb.endpoint() == {"port": vb.port, "baudrate": 230400}
        assert vb.calibration[0] == ChannelCalibration(100, 0, 200, 10)
    finally:
        vb.stop()


def test_disconnect_closes_the_port(link_to):
    vb = VirtualAdcBoard(FixedPlant(0, 0), faults=[parse_fault("adc.disconnect@0.05")])
    link = link_to(vb)
    link.send(proto.CMD_START)
    with pytest.raises(serial.SerialException):
        link.pump(1.0)
    assert vb.disconnected

"""The potentiometer ADC board over pyserial: the two distal joints theta_2l, theta_2r.

The board streams DATA frames (see :mod:`haptic.drivers.adc_protocol`); this driver
identifies it, starts and stops the stream, unwraps the board's 16-bit frame counter and
32-bit microsecond clock, counts frames lost to sequence gaps, and converts counts to
degrees with a two-point calibration per channel.
"""

from __future__ import annotations

import errno
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import serial

from ..config import ChannelCalibration
from ..errors import AdcError, ConfigError, DeviceInUseError
from . import adc_protocol as proto
from . import exclusive

if TYPE_CHECKING:
    from ..config import AdcConfig

N_JOINTS = 2  #: channel 0 = theta_2l, channel 1 = theta_2r
RAIL_MARGIN_COUNTS = 4  #: a reading this close to 0 or full scale is "at the rail"
STUCK_FRACTION = 0.9  #: share of samples at a rail that marks a channel as stuck
_CMD_RETRIES = 2  #: sends of one command within its timeout (a command lost to noise is resent)
#: the most bytes one :meth:`PotentiometerBoard.read_available` takes off the port: the
#: recorder drains once per 10 ms control step, and a board at 200 Hz sends ~3 kB/s, so
#: 16 KiB is seconds of backlog while bounding the decoding a flooding board can cost a step
DRAIN_MAX_BYTES = 16 * 1024


def two_point(x, x_a: float, y_a: float, x_b: float, y_b: float):
    """The line through (x_a, y_a) and (x_b, y_b) at ``x``; swap the pairs for the inverse."""
    return y_a + (np.asarray(x, dtype=np.float64) - x_a) * ((y_b - y_a) / (x_b - x_a))


def counts_to_deg(counts, cal: ChannelCalibration):
    return two_point(counts, cal.counts_a, cal.deg_a, cal.counts_b, cal.deg_b)


def deg_to_counts(angle_deg, cal: ChannelCalibration):
    """Inverse of :func:`counts_to_deg` (unrounded, unclipped), for the virtual board."""
    return two_point(angle_deg, cal.deg_a, cal.counts_a, cal.deg_b, cal.counts_b)


@dataclass(frozen=True)
class BoardInfo:
    firmware_version: str
    channels: int
    resolution_bits: int
    rate_hz: float


@dataclass(frozen=True)
class PotSample:
    t_s: float  #: host time.monotonic() at receipt
    t_device_us: int  #: unwrapped board clock
    seq: int  #: unwrapped frame counter
    counts: np.ndarray  #: (2,) uint16
    angle_deg: np.ndarray  #: (2,) float64, theta_2l, theta_2r


@dataclass
class AdcStats:
    frames: int = 0  #: data frames decoded since open
    dropped: int = 0  #: frames missing from sequence gaps
    crc_errors: int = 0
    resyncs: int = 0
    garbage_bytes: int = 0
    messages_dropped: int = 0  #: replies dropped from the full queue (a board flooding ACKs)
    #: frames ignored because the board clock had not advanced since the last one taken (a
    #: repeated or replayed packet: its CRC holds, but it is not a new sample)
    out_of_order: int = 0
    #: frames ignored because a count exceeded the board's full scale (2^bits - 1)
    out_of_range: int = 0
    #: frames ignored because they carry another number of channels than the board's INFO
    #: reply declared: noise the CRC-16 missed, or a board that changed its mind
    wrong_channels: int = 0


class PotentiometerBoard:
    """The ADC board on one serial port: ``with PotentiometerBoard(port) as adc: adc.start(); adc.read(10)``.

    Not thread-safe: one thread drives it (the recorder's loop). Every failure is an
    :class:`~haptic.errors.AdcError` naming the port.
    """

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = 115200,
        calibration: tuple[ChannelCalibration, ChannelCalibration] = (
            ChannelCalibration(),
            ChannelCalibration(),
        ),
        rate_hz: float = 200.0,
        timeout_s: float = 1.0,
    ) -> None:
        self.port = port
        self.baudrate = baudrate
        self.calibration = tuple(calibration)
        self.rate_hz = rate_hz
        self.timeout_s = timeout_s
        self.info: BoardInfo | None = None
        self.stats = AdcStats()
        self.streaming = False
        self._ser: serial.Serial | None = None
        self._hold: exclusive.Hold | None = None
        self._decoder = proto.FrameDecoder()
        self._pending: list[proto.AdcFrame] = []  #: frames decoded while awaiting a reply
        self._carry: list[PotSample] = []  #: samples of a read() that then failed
        self._last_seq: int | None = None
        self._seq_base = 0
        self._last_t: int | None = None
        self._t_base = 0
        self._full_scale = 4095

    @classmethod
    def from_config(cls, cfg: AdcConfig) -> PotentiometerBoard:
        if cfg.port is None:
            raise ConfigError(
                "adc.port is not set: the rig description names no ADC board",
                hint='add port = "/dev/ttyACM0" under [adc] in haptic.toml, or use --virtual',
            )
        return cls(
            cfg.port,
            baudrate=cfg.baudrate,
            calibration=(cfg.left, cfg.right),
            rate_hz=cfg.rate_hz,
            timeout_s=cfg.timeout_s,
        )

    @property
    def where(self) -> str:
        """The port or pyserial URL, for messages (``haptic.drivers.interfaces.Device``)."""
        return self.port

    # -- life cycle -----------------------------------------------------------------

    def open(self) -> BoardInfo:
        """Open the port and identify the board; a board left streaming is stopped first."""
        if self._ser is not None and self.info is not None:
            return self.info
        try:
            # a path or any pyserial URL: spy:// hexdumps the traffic, socket:// and rfc2217://
            # reach a board on another host, loop:// talks to itself
            # exclusive: locked for this session before anything is configured or sent
            self._ser = serial.serial_for_url(
                self.port, self.baudrate, timeout=0, write_timeout=self.timeout_s, exclusive=True
            )
            self._hold = exclusive.hold(self.port)
        except serial.SerialException as exc:
            raise self._open_error(exc) from None
        except (OSError, ValueError) as exc:
            raise AdcError(
                f"cannot open the ADC board port {self.port}: {exc}", port=self.port
            ) from None
        try:
            self._ser.reset_input_buffer()
            # A previous session may have died with the board streaming: quiet it first so
            # the INFO reply is not buried in frames. Its ACK, if any, is drained below.
            self._write(proto.encode_command(proto.CMD_STOP))
            msg = self._command(proto.CMD_IDENTIFY, proto.MSG_INFO, "identify")
            try:
                info = proto.parse_info(msg.payload)
            except ValueError as exc:
                raise AdcError(
                    f"the ADC board on {self.port} sent a malformed INFO reply: {exc}",
                    port=self.port,
                    hint="update the board firmware (firmware_notes/adc_firmware)",
                ) from None
            if info.protocol_version != proto.PROTOCOL_VERSION:
                raise AdcError(
                    f"the ADC board on {self.port} speaks protocol {info.protocol_version}, "
                    f"this driver {proto.PROTOCOL_VERSION}",
                    port=self.port,
                    hint="flash firmware_notes/adc_firmware/adc_firmware.ino",
                )
            if info.channels < N_JOINTS:
                raise AdcError(
                    f"the ADC board on {self.port} has {info.channels} channel(s), "
                    f"the gripper needs {N_JOINTS}",
                    port=self.port,
                    hint="check the firmware's NUM_CHANNELS",
                )
            if not 1 <= info.resolution_bits <= 16:  # counts travel as u16
                raise AdcError(
                    f"the ADC board on {self.port} reports a {info.resolution_bits}-bit ADC, "
                    "expected 1 to 16 bits",
                    port=self.port,
                    hint="update the board firmware (firmware_notes/adc_firmware)",
                )
            self._full_scale = (1 << info.resolution_bits) - 1
            self.info = BoardInfo(
                info.firmware_version, info.channels, info.resolution_bits, info.rate_hz
            )
            self.streaming = False
            self._pending.clear()
            return self.info
        except BaseException:
            self._close_port()
            raise

    def start(self, rate_hz: float | None = None) -> None:
        """Set the rate and start streaming; the counters restart their unwrapping."""
        if rate_hz is not None:
            self.rate_hz = rate_hz
        self._require_open()
        self._command(
            proto.CMD_SET_RATE,
            proto.MSG_ACK,
            f"set the rate to {self.rate_hz:g} Hz",
            rate_hz=self.rate_hz,
        )
        self._last_seq = self._last_t = None
        self._seq_base = self._t_base = 0
        self._pending.clear()
        self._command(proto.CMD_START, proto.MSG_ACK, "start streaming")
        self.streaming = True
        if self.info is not None:
            self.info = BoardInfo(
                self.info.firmware_version,
                self.info.channels,
                self.info.resolution_bits,
                float(self.rate_hz),
            )

    def stop(self) -> None:
        self._require_open()
        self._command(proto.CMD_STOP, proto.MSG_ACK, "stop streaming")
        self.streaming = False
        self._pending.clear()

    def close(self) -> None:
        """Stop the stream if possible and close the port; never raises."""
        if self._ser is not None and self.streaming:
            try:
                self._write(proto.encode_command(proto.CMD_STOP))
            except AdcError:
                pass
        self.streaming = False
        self._close_port()

    def __enter__(self) -> PotentiometerBoard:
        if self._ser is None:
            self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- samples --------------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        """False before open(), after close(), and after the board disconnected."""
        return self._ser is not None

    def read_available(self) -> list[PotSample]:
        """Whatever arrived since the last call, without waiting; at most
        :data:`DRAIN_MAX_BYTES` are taken (the rest waits for the next call), so one call's
        cost is bounded whatever the board sends.

        After :meth:`read` raised, this first returns the samples that read had gathered;
        once the port is gone (a disconnect) that is all it returns.
        """
        if self._carry:
            out, self._carry = self._carry, []
            return out + (
                self._samples(self._read_bytes(0, DRAIN_MAX_BYTES)) if self._ser is not None else []
            )
        self._require_open()
        return self._samples(self._read_bytes(0, DRAIN_MAX_BYTES))

    def read(self, n: int = 1, timeout_s: float | None = None) -> list[PotSample]:
        """At least ``n`` samples (all that arrived); AdcError if none comes for ``timeout_s``."""
        self._require_open()
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        out, self._carry = self._carry, []
        deadline = time.monotonic() + timeout_s
        while len(out) < n:
            left = deadline - time.monotonic()
            if left <= 0:
                # Samples read before the stream stopped are not lost: the next read gets them.
                self._carry = out
                raise AdcError(
                    f"the ADC board on {self.port} stopped streaming: no valid frame for {float(timeout_s)!r} s "
                    f"({self._stats_text()})",
                    port=self.port,
                    hint="check the USB cable and the board's power; reset the board if it hung",
                )
            try:
                got = self._samples(self._read_bytes(left))
            except AdcError:
                self._carry = out
                raise
            if got:
                out.extend(got)
                deadline = time.monotonic() + timeout_s
        return out

    def stuck_channels(self, samples: list[PotSample]) -> list[int]:
        """Channels whose readings sit at either rail: a wire off or a broken wiper."""
        if not samples:
            return []
        counts = np.stack([s.counts for s in samples]).astype(np.int64)
        at_rail = (counts <= RAIL_MARGIN_COUNTS) | (counts >= self._full_scale - RAIL_MARGIN_COUNTS)
        return [int(ch) for ch in np.flatnonzero(at_rail.mean(axis=0) >= STUCK_FRACTION)]

    # -- internals ------------------------------------------------------------------

    def _samples(self, data: bytes) -> list[PotSample]:
        frames, self._pending = self._pending, []
        if data:
            frames.extend(self._decoder.feed(data))
            self._sync_stats()
        if not frames:
            return []
        t_s = time.monotonic()
        out = []
        cal_l, cal_r = self.calibration
        channels = self.info.channels if self.info is not None else N_JOINTS
        for f in frames:
            if len(f.counts) != channels:
                self.stats.wrong_channels += 1
                continue
            if self._stale(f):
                self.stats.out_of_order += 1
                continue
            if max(f.counts[:N_JOINTS]) > self._full_scale:
                # no ADC of the board's resolution reads that: noise the CRC-16 missed
                self.stats.out_of_range += 1
                continue
            seq = self._unwrap_seq(f.seq)
            if seq is None:
                continue
            counts = np.array(f.counts[:N_JOINTS], dtype=np.uint16)
            angle = np.array([counts_to_deg(counts[0], cal_l), counts_to_deg(counts[1], cal_r)])
            out.append(PotSample(t_s, self._unwrap_t(f.t_device_us), seq, counts, angle))
        self.stats.frames += len(out)
        return out

    def _stale(self, f: proto.AdcFrame) -> bool:
        """The board clock did not move forward since the last frame taken. It only goes
        forward (wrapping after 71.6 min, which the modular difference allows), so this is a
        frame already seen or an older one; taken, it would add a wrap to both counters."""
        if self._last_t is None:
            return False
        dt_us = (f.t_device_us - self._last_t) % proto.CLOCK_MODULO
        return dt_us == 0 or dt_us >= proto.CLOCK_MODULO // 2

    def _unwrap_seq(self, seq: int) -> int | None:
        """The unwrapped counter; None for a repeated frame. Gaps count as dropped."""
        if self._last_seq is None:
            self._last_seq = seq
            return self._seq_base + seq
        step = (seq - self._last_seq) % proto.SEQ_MODULO
        if step == 0:
            return None
        if seq < self._last_seq:
            self._seq_base += proto.SEQ_MODULO
        self.stats.dropped += step - 1
        self._last_seq = seq
        return self._seq_base + seq

    def _unwrap_t(self, t_us: int) -> int:
        if self._last_t is not None and t_us < self._last_t:
            self._t_base += proto.CLOCK_MODULO
        self._last_t = t_us
        return self._t_base + t_us

    def _sync_stats(self) -> None:
        d = self._decoder
        self.stats.crc_errors = d.crc_errors
        self.stats.resyncs = d.resyncs
        self.stats.garbage_bytes = d.garbage_bytes
        self.stats.messages_dropped = d.messages_dropped

    def _stats_text(self) -> str:
        s = self.stats
        return (
            f"{s.frames} frames, {s.dropped} dropped, {s.crc_errors} CRC errors, "
            f"{s.garbage_bytes} garbage bytes"
        )

    def _read_bytes(self, timeout_s: float, max_bytes: int = 65536) -> bytes:
        """What is waiting (at most ``max_bytes``), or what arrives within ``timeout_s``
        (select, no busy wait)."""
        ser = self._ser
        assert ser is not None
        try:
            ser.timeout = 0
            data = ser.read(max_bytes)
            if data or timeout_s <= 0:
                return data
            ser.timeout = timeout_s
            data = ser.read(1)  # returns at the first byte; then take the rest of the burst
            if data:
                ser.timeout = 0
                data += ser.read(max_bytes - 1)
            return data
        except serial.SerialException as exc:
            self._close_port()
            raise AdcError(
                f"the ADC board on {self.port} disconnected: {exc}",
                port=self.port,
                hint="check the USB cable; the board re-enumerates, so reopen the port",
            ) from None

    def _write(self, data: bytes) -> None:
        assert self._ser is not None
        try:
            self._ser.write(data)
        except serial.SerialTimeoutException:
            raise AdcError(
                f"writing to the ADC board on {self.port} timed out",
                port=self.port,
                hint="check the USB cable and that the firmware is flashed",
            ) from None
        except serial.SerialException as exc:
            self._close_port()
            raise AdcError(
                f"the ADC board on {self.port} disconnected: {exc}",
                port=self.port,
                hint="check the USB cable",
            ) from None

    def _command(
        self, cmd: int, reply: int, what: str, rate_hz: float | None = None
    ) -> proto.Message:
        """Send ``cmd`` and wait for its reply; data frames arriving meanwhile are kept."""
        packet = proto.encode_command(cmd, rate_hz)
        msgs = self._decoder.messages
        start = time.monotonic()
        deadline = start + self.timeout_s
        # Popped from the end: the first send now, a resend part-way through the timeout.
        resend_at = [
            start + self.timeout_s * k / _CMD_RETRIES for k in reversed(range(_CMD_RETRIES))
        ]
        while True:
            now = time.monotonic()
            if resend_at and now >= resend_at[-1]:
                resend_at.pop()
                self._write(packet)
            while msgs:
                m = msgs.popleft()
                if m.type == proto.MSG_NAK and len(m.payload) >= proto.NAK.size:
                    refused, code = proto.NAK.unpack_from(m.payload)
                    if refused == cmd:
                        raise AdcError(
                            f"the ADC board on {self.port} refused to {what}: "
                            f"{proto.ERROR_NAMES.get(code, f'error {code}')}",
                            port=self.port,
                            hint="check adc.rate_hz in haptic.toml against the firmware's limits"
                            if code == proto.ERR_RATE_OUT_OF_RANGE
                            else "update the board firmware",
                        )
                elif m.type == reply and (reply != proto.MSG_ACK or m.payload[:1] == bytes((cmd,))):
                    return m
            left = deadline - now
            if left <= 0:
                asked = "" if cmd == proto.CMD_IDENTIFY else f" (asked to {what})"
                raise AdcError(
                    f"no reply from the ADC board on {self.port} within {float(self.timeout_s)!r} s"
                    f"{asked}: check the USB cable and that the firmware is flashed",
                    port=self.port,
                )
            wait = min(left, (resend_at[-1] - now) if resend_at else left)
            data = self._read_bytes(max(wait, 0.001))
            if data:
                # Frames that follow START's ACK in the same burst are the stream's first.
                self._pending.extend(self._decoder.feed(data))
                self._sync_stats()

    def _require_open(self) -> None:
        if self._ser is None:
            raise AdcError(
                f"the ADC board on {self.port} is not open",
                port=self.port,
                hint="call open() first (a programming error)",
            )

    def _close_port(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except (OSError, serial.SerialException):
                pass
        hold, self._hold = self._hold, None
        if hold is not None:
            hold.release()
        self._decoder.reset()
        self._decoder.messages.clear()
        self._pending.clear()

    def _open_error(self, exc: serial.SerialException) -> AdcError | DeviceInUseError:
        code = getattr(exc, "errno", None)
        if exclusive.is_lock_refusal(exc):
            return DeviceInUseError(
                "the ADC board on " + exclusive.in_use_message(self.port),
                port=self.port,
                hint="one session per rig: wait for it to end, or stop it",
            )
        if code == errno.ENOTTY or "Inappropriate ioctl" in str(exc):
            return AdcError(
                f"{self.port} is not a serial port (no tty settings)",
                port=self.port,
                hint="set adc.port to the board's port: ls /dev/ttyACM* /dev/ttyUSB*",
            )
        if code in (errno.EACCES, errno.EPERM):
            return AdcError(
                f"permission denied opening the ADC board port {self.port}",
                port=self.port,
                hint="add yourself to the dialout group: sudo usermod -aG dialout $USER, then log in again",
            )
        if code in (errno.ENOENT, errno.ENODEV, errno.ENXIO):
            return AdcError(
                f"no such port {self.port} for the ADC board",
                port=self.port,
                hint="plug the board in and check adc.port in haptic.toml (ls /dev/ttyACM* /dev/ttyUSB*)",
            )
        if code == errno.EBUSY:
            return AdcError(
                f"the ADC board port {self.port} is busy",
                port=self.port,
                hint="another program (Arduino serial monitor?) holds it; close it",
            )
        return AdcError(f"cannot open the ADC board port {self.port}: {exc}", port=self.port)

"""The virtual potentiometer ADC board: the real wire protocol on a pty, driven by a plant.

It behaves like ``firmware_notes/adc_firmware/adc_firmware.ino``: it answers IDENTIFY,
SET_RATE, START and STOP, and while streaming sends one DATA frame per timer tick with the
plant's distal angles turned into counts through the inverse of the rig's calibration, a
little ADC noise, and clipping to the resolution. It runs on its own thread; the client
(pyserial) waits in select(), so sharing a process with it is fine.

Faults (``adc.NAME[=VALUE][@AFTER_S]``; AFTER_S counts from the first START):
see :data:`KNOWN_FAULTS`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable, Sequence

import numpy as np

from ..config import AdcConfig, ChannelCalibration, RigConfig
from ..drivers import adc_protocol as proto
from .faults import FaultSpec, faults_for
from .plant import Plant
from .pty import PtyEndpoint

DEVICE = "adc"
KNOWN_FAULTS = {
    "garbage": "=P random bytes before a frame with probability P",
    "crc": "=P a frame corrupted on the wire (fails its CRC) with probability P",
    "gap": "=P a frame lost (its sequence number skipped) with probability P",
    "stall": "[@T] stop sending and answering T s after streaming starts (no @: at START)",
    "disconnect": "[@T] close the port T s after streaming starts (no @: at START), like a pulled cable",
    "stuck": "=CH channel CH reads at the rail, like a wire off",
    "mute": " never answer (firmware not flashed, wrong baud rate)",
    "ack_flood": "[@T] from T s after streaming starts (no @: at START) send ACKs as fast as the port "
    "takes them and no frames, like firmware stuck in its reply loop",
}
#: ACKs written per loop pass of the ack_flood fault (6 bytes each)
ACK_FLOOD_BURST = 512
#: after the thread was descheduled this long, older ticks are lost (a seq gap) rather than
#: sent in one burst; generous, so that a loaded test machine does not look like a lossy board
MAX_CATCH_UP_S = 1.0
_IDLE_POLL_S = 0.05


def _pot_counts(angle_deg: float, cal) -> float:
    """What the potentiometer's wiper gives at ``angle_deg``: linear between the two
    calibration points. Written out here, not the driver's ``deg_to_counts``, so that a
    bug in the driver's conversion shows in the tests instead of cancelling out."""
    slope = (cal.counts_b - cal.counts_a) / (cal.deg_b - cal.deg_a)
    return float(cal.counts_a + (angle_deg - cal.deg_a) * slope)


class VirtualAdcBoard:
    name = DEVICE  #: key of this device in the virtual rig's endpoints JSON

    def __init__(
        self,
        plant: Plant,
        calibration: Sequence[ChannelCalibration] = (ChannelCalibration(), ChannelCalibration()),
        faults: Iterable[FaultSpec] = (),
        *,
        baudrate: int = 115200,
        resolution_bits: int = 12,
        firmware_version: str = "1.0.0",
        rate_hz: float = 200.0,
        min_rate_hz: float = 1.0,
        max_rate_hz: float = 5000.0,
        noise_counts: float = 1.0,
        seq_start: int = 0,
        clock_start_us: int = 0,
        seed: int | None = None,
    ) -> None:
        self.plant = plant
        self.calibration = tuple(calibration)
        self.faults = faults_for(DEVICE, list(faults), KNOWN_FAULTS)
        self.baudrate = baudrate
        self.resolution_bits = resolution_bits
        self.full_scale = (1 << resolution_bits) - 1
        self.channels = len(self.calibration)
        self.firmware_version = firmware_version
        self.rate_hz = rate_hz
        self.min_rate_hz = min_rate_hz
        self.max_rate_hz = max_rate_hz
        self.noise_counts = noise_counts
        self.frames_sent = 0
        self.acks_flooded = 0
        self.disconnected = False
        self._seq = seq_start
        self._clock_start_us = clock_start_us
        self._rng = np.random.default_rng(seed)
        self._endpoint = PtyEndpoint()
        self._decoder = proto.FrameDecoder(any_type=True)
        self._streaming = False
        self._started_at: float | None = None  #: monotonic time of the first START
        self._t0 = time.monotonic()
        self._next_tick = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._fault = {f.name: f for f in self.faults}
        stuck = self._fault.get("stuck")
        self._stuck_channel = (
            None if stuck is None else int(stuck.value if stuck.value is not None else 0)
        )

    @classmethod
    def from_config(
        cls, plant: Plant, cfg: RigConfig | AdcConfig, faults: Iterable[FaultSpec] = (), **kwargs
    ) -> VirtualAdcBoard:
        adc = cfg.adc if isinstance(cfg, RigConfig) else cfg
        return cls(plant, (adc.left, adc.right), faults, baudrate=adc.baudrate, **kwargs)

    @property
    def port(self) -> str:
        return self._endpoint.path

    def endpoint(self) -> dict:
        """What ``haptic rig virtual`` prints for this device."""
        return {"port": self.port, "baudrate": self.baudrate}

    def start(self) -> dict:
        """Start serving; returns :meth:`endpoint` (the virtual rig's VirtualDevice protocol)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="virtual-adc", daemon=True)
            self._thread.start()
        return self.endpoint()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._endpoint.close()

    close = stop

    def __enter__(self) -> VirtualAdcBoard:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- the board's main loop ----------------------------------------------------------

    def _run(self) -> None:
        ep = self._endpoint
        while not self._stop.is_set():
            now = time.monotonic()
            if self._due("disconnect", now):
                self.disconnected = True
                self._streaming = False
                ep.close()
                return
            if self._streaming:
                wait = min(max(self._next_tick - now, 0.0), _IDLE_POLL_S)
            else:
                wait = _IDLE_POLL_S
            data = ep.read(wait)
            if self._due("stall", now) or "mute" in self._fault:
                continue  # a hung board: bytes go nowhere, nothing comes back
            if data:
                for _ in self._decoder.feed(data):  # DATA is the board's to send, not to receive
                    ep.write(proto.encode_nak(proto.MSG_DATA, proto.ERR_UNKNOWN_COMMAND))
                while self._decoder.messages:
                    self._handle(self._decoder.messages.popleft())
            if self._due("ack_flood", now):
                self.acks_flooded += ACK_FLOOD_BURST
                ep.write(proto.encode_ack(proto.CMD_START) * ACK_FLOOD_BURST)
                continue
            if self._streaming:
                self._send_due_frames(time.monotonic())

    @property
    def next_seq(self) -> int:
        """The sequence number of the next frame the board makes (tests tell frames apart by it)."""
        return self._seq % proto.SEQ_MODULO

    def _due(self, name: str, now: float) -> bool:
        f = self._fault.get(name)
        if f is None or self._started_at is None:
            return False
        return now - self._started_at >= (f.after_s or 0.0)

    def _handle(self, msg: proto.Message) -> None:
        ep = self._endpoint
        if msg.type in (proto.CMD_IDENTIFY, proto.CMD_START, proto.CMD_STOP) and msg.payload:
            ep.write(
                proto.encode_nak(msg.type, proto.ERR_BAD_LENGTH)
            )  # as the firmware: LEN must be 0
            return
        if msg.type == proto.CMD_IDENTIFY:
            ep.write(
                proto.encode_info(
                    self.firmware_version,
                    self.channels,
                    self.resolution_bits,
                    self.rate_hz,
                    self._streaming,
                )
            )
        elif msg.type == proto.CMD_SET_RATE:
            if len(msg.payload) != proto.SET_RATE.size:
                ep.write(proto.encode_nak(msg.type, proto.ERR_BAD_LENGTH))
                return
            (mhz,) = proto.SET_RATE.unpack(msg.payload)
            rate = mhz / 1000.0
            if not self.min_rate_hz <= rate <= self.max_rate_hz:
                ep.write(proto.encode_nak(msg.type, proto.ERR_RATE_OUT_OF_RANGE))
                return
            self.rate_hz = rate
            self._next_tick = time.monotonic()
            ep.write(proto.encode_ack(msg.type))
        elif msg.type == proto.CMD_START:
            ep.write(proto.encode_ack(msg.type))
            # one reading of the clock for both: the first frame is stamped exactly
            # clock_start_us, not a microsecond after it on a machine that was busy between
            # two calls
            now = time.monotonic()
            if self._started_at is None:
                self._started_at = now
                # the clock reads clock_start_us at the first START, not at construction: what
                # a test sets (a counter about to wrap) must not depend on how long the host
                # took to open and identify the board
                self._t0 = now
            if not self._streaming:
                self._streaming = True
                self._next_tick = now
        elif msg.type == proto.CMD_STOP:
            self._streaming = False
            ep.write(proto.encode_ack(msg.type))
        else:  # an unknown command, or a board -> host type sent to the board
            ep.write(proto.encode_nak(msg.type, proto.ERR_UNKNOWN_COMMAND))

    def _send_due_frames(self, now: float) -> None:
        period = 1.0 / self.rate_hz
        late = int((now - self._next_tick) / period) + 1 if now >= self._next_tick else 0
        most = max(1, int(MAX_CATCH_UP_S / period))
        if late > most:
            # The timer kept ticking while this thread was descheduled: those samples are
            # lost, as on a board whose send buffer overflowed; the client sees a seq gap.
            skipped = late - most
            self._seq += skipped
            self._next_tick += skipped * period
            late = most
        out = bytearray()
        for _ in range(late):
            out += self._frame(self._next_tick)
            self._next_tick += period
        if out:
            self._endpoint.write(bytes(out))

    def _frame(self, tick: float) -> bytes:
        seq = self._seq
        self._seq += 1
        rng = self._rng
        p = self._fault
        if "gap" in p and rng.random() < (p["gap"].value or 0.0):
            return b""
        t_us = self._clock_start_us + round((tick - self._t0) * 1e6)
        packet = proto.encode_frame(seq, t_us, self._counts())
        self.frames_sent += 1
        if "crc" in p and rng.random() < (p["crc"].value or 0.0):
            # Flip one bit after the header: payload or CRC, never TYPE/LEN, so exactly this
            # frame is lost and the decoder finds the next one.
            b = bytearray(packet)
            i = int(rng.integers(proto.HEADER_SIZE, len(b)))
            b[i] ^= 1 << int(rng.integers(0, 8))
            packet = bytes(b)
        if "garbage" in p and rng.random() < (p["garbage"].value or 0.0):
            packet = (
                rng.integers(0, 256, int(rng.integers(1, 33)), dtype=np.uint8).tobytes() + packet
            )
        return packet

    def _counts(self) -> list[int]:
        angles = self.plant.distal_deg()
        out = []
        for ch, (angle, cal) in enumerate(zip(angles, self.calibration, strict=False)):
            if ch == self._stuck_channel:
                out.append(self.full_scale - int(self._rng.integers(0, 2)))
                continue
            c = _pot_counts(angle, cal) + self._rng.normal(0.0, self.noise_counts)
            out.append(int(min(max(round(c), 0), self.full_scale)))
        return out


def virtual_adc(plant: Plant, faults: list[FaultSpec], config: RigConfig) -> VirtualAdcBoard:
    """The factory that :data:`haptic.virtual.rig.DEVICE_FACTORIES` registers as "adc"."""
    return VirtualAdcBoard.from_config(plant, config, faults)

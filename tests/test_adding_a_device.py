"""The worked example of docs/adding_a_device.md, run for real: a force sensor that the rig
never had, with a driver, a virtual twin on a pty, and a stream kind, added to an EP without
touching the recorder. The EP drains it, counts it, and a stall of it aborts the grasp with
its own cause while the servos stop as always."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import pytest
import serial

from haptic.acquisition.profile import EpProfile
from haptic.acquisition.recorder import GraspAborted, RigDevices, run_ep
from haptic.acquisition.streams import StreamAdapter, StreamKind
from haptic.drivers import dxl_registers as reg
from haptic.drivers import interfaces
from haptic.errors import DeviceError
from haptic.virtual.pty import PtyEndpoint
from haptic.virtual.rig import VirtualRig

# -- 1. the driver (it would live in haptic/drivers/force.py) ------------------------------------


class ForceError(DeviceError):
    """The force sensor failed."""


@dataclass
class ForceSample:
    t_s: float  #: host time of arrival
    t_device_us: int
    seq: int
    force_n: float


@dataclass
class ForceStats:
    frames: int = 0
    dropped: int = 0  #: from gaps in seq
    garbage_lines: int = 0


@dataclass
class ForceSensor:
    """A load cell amplifier printing ``seq,t_us,force_mN`` lines (ASCII, newline ended)."""

    port: str
    baudrate: int = 115200
    stats: ForceStats = field(default_factory=ForceStats)
    _ser: object = None
    _buf: bytes = b""
    _last_seq: int | None = None

    @property
    def where(self) -> str:
        return self.port

    def open(self) -> None:
        try:
            self._ser = serial.serial_for_url(self.port, self.baudrate, timeout=0)
        except (serial.SerialException, OSError) as exc:
            raise ForceError(
                f"cannot open the force sensor on {self.port}: {exc}", port=self.port
            ) from None

    def close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            ser.close()

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def read_available(self) -> list[ForceSample]:
        if self._ser is None:
            raise ForceError(f"the force sensor on {self.port} is not open", port=self.port)
        self._buf += self._ser.read(4096)  # bounded drain: one read of at most 4 KiB per call
        *lines, self._buf = self._buf.split(b"\n")
        now = time.monotonic()
        out = []
        for line in lines:
            try:
                seq, t_us, mn = (int(x) for x in line.split(b","))
            except ValueError:
                self.stats.garbage_lines += 1
                continue
            if self._last_seq is not None and seq > self._last_seq + 1:
                self.stats.dropped += seq - self._last_seq - 1
            self._last_seq = seq
            self.stats.frames += 1
            out.append(ForceSample(now, t_us, seq, mn / 1000.0))
        return out

    def read(self, n: int = 1, timeout_s: float | None = None) -> list[ForceSample]:
        end = time.monotonic() + (timeout_s or 1.0)
        got: list[ForceSample] = []
        while len(got) < n:
            if time.monotonic() > end:
                raise ForceError(
                    f"no force sample from {self.port} within {timeout_s} s", port=self.port
                )
            got += self.read_available()
            time.sleep(0.005)
        return got


# -- 2. its virtual twin: the same wire protocol on a pty (haptic/virtual/force.py) ---------------


class VirtualForceSensor:
    def __init__(self, rate_hz: float = 100.0, stall_after_s: float | None = None) -> None:
        self.pty = PtyEndpoint()
        self.port = self.pty.path
        self.rate_hz, self.stall_after_s = rate_hz, stall_after_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.pty.close()

    def _run(self) -> None:
        t0 = time.monotonic()
        seq = 0
        while not self._stop.wait(1.0 / self.rate_hz):
            t = time.monotonic() - t0
            if self.stall_after_s is not None and t > self.stall_after_s:
                continue  # the amplifier hangs: nothing more on the line
            self.pty.write(f"{seq},{int(t * 1e6)},{1500 + seq % 7}\n".encode())
            seq += 1


# -- 3. its stream kind: what the adapter needs to know -------------------------------------------

FORCE = StreamKind(
    name="force",
    label="force",
    errors=(ForceError,),
    what="force stream",
    stalled=lambda where, s: f"no force sample from {where} for {s:.2f} s in the EP",
    stall_hint="check the load cell amplifier's cable and power",
    start_failed="the force sensor did not start",
    device_time_s=lambda x: x.t_device_us * 1e-6,
)


# -- 4. use it: nothing in haptic/acquisition changes --------------------------------------------


def test_the_force_sensor_satisfies_the_stream_interface():
    with VirtualForceSensor() as twin:
        dev = ForceSensor(twin.port)
        assert isinstance(dev, interfaces.StreamSource)
        with dev:
            assert [s.force_n for s in dev.read(3, timeout_s=5.0)][0] == 1.5


@pytest.fixture(scope="module")
def rig():
    with VirtualRig(object_name="sponge", seed=5) as r:
        yield r


def _ep(rig, force_timeout_s: float, stall_after_s: float | None):
    cfg = rig.config()
    profile = EpProfile.from_config(cfg.ep).scaled_to(1.5)
    with VirtualForceSensor(stall_after_s=stall_after_s) as twin:
        with RigDevices.open(cfg) as dev:
            sensor = ForceSensor(twin.port)
            sensor.open()
            force = StreamAdapter(FORCE, sensor, timeout_s=force_timeout_s)
            dev.extra.append(force)
            try:
                result = run_ep(dev, cfg, profile)
            except GraspAborted as exc:
                result = exc
            torque = [dev.servos.read_register(i, reg.TORQUE_ENABLE) for i in cfg.servos.ids]
    return result, force, torque


def test_an_extra_sensor_is_drained_and_counted_by_the_ep(rig):
    result, force, torque = _ep(rig, force_timeout_s=1.0, stall_after_s=None)
    assert not isinstance(result, GraspAborted), result
    (_, servos, pots, _), stats = result
    assert torque == [0, 0]
    assert stats["force_samples"] == force.count == len(force.samples) > 10
    seqs = [s.seq for s in force.samples]
    assert seqs == sorted(seqs) and stats["force_dropped"] == 0
    assert len(pots.t_s) > 10 and len(servos.t_s) > 10  # the rig's own streams are untouched


def test_a_stall_of_the_extra_sensor_aborts_with_its_cause(rig):
    result, force, torque = _ep(rig, force_timeout_s=0.3, stall_after_s=0.2)
    assert isinstance(result, GraspAborted) and result.cause == "force"
    assert "force stream failed during the EP: no force sample from /dev/" in str(result)
    assert result.hint == "check the load cell amplifier's cable and power"
    assert torque == [0, 0]

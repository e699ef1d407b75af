"""One grasp: the exploratory procedure run on the rig's drivers, every stream recorded.

The control loop runs on a deadline schedule (``t0 + k / control_hz`` on
``time.monotonic()``; a late step is not made up, the next deadline after "now" is taken,
and the PWM always comes from the real elapsed time, so lateness never distorts the
profile). Per step: one sync write of Goal PWM, one sync read of both servos, and a
non-blocking drain of the ADC board and the Tekscan bridge, each bounded in bytes and time
by its driver, so a device that floods cannot hold the loop; the EP's torque goes off at
most :data:`EP_END_MARGIN_S` after its planned end. The servos' own state is polled every
``HW_POLL_S``: a hardware error, a tripped Bus Watchdog, a Torque Enable of 0 or a restarted
servo (its Bus Watchdog back at 0) means the servos were not driving as commanded, and the
squeeze is not the profile. A servo fault, a stream that stops, or a stream that does not cover
the squeeze window aborts the grasp with :class:`GraspAborted`; the torque goes off on
every way out (``ServoBus.ep_session``).

Host time stamps of samples that arrive together (one USB read, one TCP read) are spread
back from the arrival time along the device clock, so each sample gets its own strictly
increasing host time; the arrival time of the newest sample of each batch is exact.
"""

from __future__ import annotations

import datetime as _dt
import logging
import time
import uuid as _uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import __version__, devices
from ..config import RigConfig, to_dict
from ..drivers.interfaces import JointAngleSensor, TactileSource
from ..drivers.interfaces import ServoBus as ServoBusDevice
from ..errors import (
    AcquisitionError,
    ServoError,
    ServoHardwareError,
    ServoTorqueLostError,
    ServoWatchdogError,
)
from ..grasp import Grasp, PotentiometerStream, PwmCommandStream, ServoStream, TactileStream
from ..priority import raised_priority
from ..signal import resample_streams, steps_covered
from .aborts import GraspAborted
from .anytime_watch import AnytimeWatch
from .profile import EpProfile
from .streams import ADC, DEFAULT_STREAM_TIMEOUT_S, TEKSCAN, StreamAdapter

log = logging.getLogger(__name__)

#: how often each servo's own state is polled during the EP (one READ per servo of Torque
#: Enable, Hardware Error Status and Bus Watchdog: ``ServoBus.check_hardware_errors``)
HW_POLL_S = 0.1
#: before an EP the limp fingers must have opened: within this of their zero, or still
OPEN_WITHIN_DEG = 3.0
OPEN_WAIT_S = 3.0
#: the EP's hard end: torque goes off at most this long after the planned end. Every part
#: of a control step is bounded: Goal PWM is one sync write, a sync read and the
#: Hardware Error / Bus Watchdog poll give up after the bus's retries, and each stream's
#: drain takes a bounded number of bytes in a bounded time (the drivers' DRAIN_MAX_*), so a
#: device that floods or sends garbage cannot hold a step; no step starts past this margin.
#: Should the host hang anyway, the servos' Bus Watchdog stops them 100 ms later.
EP_END_MARGIN_S = 1.0


@dataclass
class Live:
    """What the live display shows; replaced (not mutated) by the loop, read by the display."""

    t_rel_s: float = 0.0
    duration_s: float = 0.0
    phase: str = "approach"
    pwm_frac: float = 0.0
    position_deg: tuple[float, float] = (0.0, 0.0)
    distal_deg: tuple[float, float] = (0.0, 0.0)
    load_frac: tuple[float, float] = (0.0, 0.0)
    tactile_sum: float = 0.0
    tactile_peak: int = 0
    control_hz: float = 0.0
    servo_hz: float = 0.0
    adc_hz: float = 0.0
    tekscan_hz: float = 0.0
    late_steps: int = 0
    #: every stream's rate by its label ("ADC", "Tekscan", and any extra stream)
    stream_hz: dict[str, float] = field(default_factory=dict)
    #: with a model (collect --model): the fused posterior's top object so far, its
    #: probability at each scoring so far, and the threshold that stops the EP (or None)
    top_object: str = ""
    top_history: tuple[float, ...] = ()
    stop_when_sure: float | None = None


@dataclass
class RigDevices:
    """The open drivers of one rig. ``tekscan`` is None for a kinesthetic-only rig.

    Each is whatever ``haptic.devices.make`` built from its URL: a real driver, its virtual
    twin, or a plugin's device; the recorder knows them only by their interfaces.
    """

    servos: ServoBusDevice
    adc: JointAngleSensor
    tekscan: TactileSource | None
    #: further streaming sensors, each an adapter (a force sensor, a second pad): drained,
    #: stall-checked and counted by the EP loop like the two above (docs/adding_a_device.md)
    extra: list[StreamAdapter] = field(default_factory=list)

    def streams(self, cfg: RigConfig, buffers: _Buffers | None = None) -> list[StreamAdapter]:
        """One adapter per streaming device, in drain order; the two built-in ones feed
        ``buffers`` (the grasp's streams)."""
        out = [
            StreamAdapter(
                ADC,
                self.adc,
                timeout_s=cfg.adc.timeout_s or DEFAULT_STREAM_TIMEOUT_S,
                rate_hz=cfg.adc.rate_hz,
                sink=buffers.add_pots if buffers else None,
            )
        ]
        if self.tekscan is not None:
            out.append(
                StreamAdapter(
                    TEKSCAN,
                    self.tekscan,
                    timeout_s=cfg.tekscan.timeout_s or DEFAULT_STREAM_TIMEOUT_S,
                    sink=buffers.add_frames if buffers else None,
                )
            )
        for st in self.extra:
            st.count, st.samples = 0, []
        return out + list(self.extra)

    @classmethod
    def open(cls, cfg: RigConfig) -> RigDevices:
        servos = devices.make("servos", cfg)
        adc = tek = None
        try:
            servos.open()
            adc = devices.make("adc", cfg)
            adc.open()
            if cfg.tekscan.enabled and cfg.tekscan.host:
                tek = cls._tekscan(cfg)
                tek.open()
        except BaseException:
            cls(servos, adc, tek).close()
            raise
        return cls(servos, adc, tek)

    @staticmethod
    def _tekscan(cfg: RigConfig) -> TactileSource:
        # no silent reconnects inside an EP: a dropped link aborts the grasp
        return devices.make("tekscan", cfg, reconnect=False)

    def reopen_tekscan(self, cfg: RigConfig) -> None:
        """After a Tekscan fault: a fresh connection for the next grasp."""
        if self.tekscan is not None:
            self.tekscan.close()
        tek = self._tekscan(cfg)
        tek.open()
        self.tekscan = tek

    def reopen_adc(self, cfg: RigConfig) -> None:
        if self.adc is not None:
            self.adc.close()
        adc = devices.make("adc", cfg)
        adc.open()
        self.adc = adc

    def close(self) -> None:
        """Close everything, servos last-but-surely (their close turns torque off again)."""
        for dev in (*(st.device for st in self.extra), self.tekscan, self.adc, self.servos):
            if dev is None:
                continue
            try:
                dev.close()
            except Exception:  # noqa: BLE001 - closing must reach every device
                pass

    def __enter__(self) -> RigDevices:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _spread(arrival_s: float, device_s: np.ndarray, previous: list[float]) -> list[float]:
    """Host times of a batch that arrived together: the newest at ``arrival_s``, the others
    earlier by their device-clock distance to it, and each strictly after the one before
    (``previous``: the stream's host times so far), as ``validate`` requires."""
    floor = previous[-1] if previous else -np.inf
    out = []
    for h in arrival_s - (device_s[-1] - device_s):
        floor = max(float(h), float(np.nextafter(floor, np.inf)))
        out.append(floor)
    return out


@dataclass
class _Buffers:
    cmd_t: list[float] = field(default_factory=list)
    cmd_p: list[float] = field(default_factory=list)
    srv_t: list[float] = field(default_factory=list)
    srv_pos: list[np.ndarray] = field(default_factory=list)
    srv_pwm: list[np.ndarray] = field(default_factory=list)
    srv_load: list[np.ndarray] = field(default_factory=list)
    pot_t: list[float] = field(default_factory=list)
    pot_dev: list[int] = field(default_factory=list)
    pot_seq: list[int] = field(default_factory=list)
    pot_counts: list[np.ndarray] = field(default_factory=list)
    pot_deg: list[np.ndarray] = field(default_factory=list)
    tac_t: list[float] = field(default_factory=list)
    tac_dev: list[float] = field(default_factory=list)
    tac_seq: list[int] = field(default_factory=list)
    tac_frames: list[np.ndarray] = field(default_factory=list)

    def add_pots(self, samples) -> None:
        if not samples:
            return
        dev = np.array([s.t_device_us for s in samples], dtype=np.float64) * 1e-6
        for s, h in zip(samples, _spread(samples[-1].t_s, dev, self.pot_t), strict=True):
            self.pot_t.append(h)
            self.pot_dev.append(int(s.t_device_us))
            self.pot_seq.append(int(s.seq))
            self.pot_counts.append(np.asarray(s.counts))
            self.pot_deg.append(np.asarray(s.angle_deg))

    def add_frames(self, frames) -> None:
        if not frames:
            return
        dev = np.array([f.t_s for f in frames], dtype=np.float64)
        for f, h in zip(frames, _spread(frames[-1].t_host_s, dev, self.tac_t), strict=True):
            self.tac_t.append(h)
            self.tac_dev.append(float(f.t_s))
            self.tac_seq.append(int(f.index))
            self.tac_frames.append(np.asarray(f.raw, dtype=np.uint8))

    def streams(self, tactile_shape: tuple[int, int]):
        n = len(self.srv_t)
        commands = PwmCommandStream(
            t_s=np.array(self.cmd_t, dtype=np.float64),
            pwm_frac=np.repeat(np.array(self.cmd_p, dtype=np.float32)[:, None], 2, axis=1),
        )
        servos = ServoStream(
            t_s=np.array(self.srv_t, dtype=np.float64),
            seq=np.arange(n, dtype=np.int64),
            position_deg=np.array(self.srv_pos, dtype=np.float32).reshape(n, 2),
            pwm_frac=np.array(self.srv_pwm, dtype=np.float32).reshape(n, 2),
            load_frac=np.array(self.srv_load, dtype=np.float32).reshape(n, 2),
        )
        m = len(self.pot_t)
        pots = PotentiometerStream(
            t_s=np.array(self.pot_t, dtype=np.float64),
            t_device_us=np.array(self.pot_dev, dtype=np.int64),
            seq=np.array(self.pot_seq, dtype=np.int64),
            counts=np.array(self.pot_counts, dtype=np.uint16).reshape(m, 2),
            angle_deg=np.array(self.pot_deg, dtype=np.float32).reshape(m, 2),
        )
        k = len(self.tac_t)
        tac = TactileStream(
            t_s=np.array(self.tac_t, dtype=np.float64),
            t_device_s=np.array(self.tac_dev, dtype=np.float64),
            seq=np.array(self.tac_seq, dtype=np.int64),
            frames=(np.stack(self.tac_frames) if k else np.zeros((0, *tactile_shape), np.uint8)),
        )
        return commands, servos, pots, tac

    def snapshot(self, tactile_shape: tuple[int, int], tactile: bool = True) -> tuple:
        """The servo, potentiometer and tactile streams so far, for a reader on another
        thread while the loop appends: each field is taken to the length all the fields of
        its stream have (a sample's fields are appended one after the other)."""
        cut = _Buffers()
        for names in (
            ("srv_t", "srv_pos", "srv_pwm", "srv_load"),
            ("pot_t", "pot_dev", "pot_seq", "pot_counts", "pot_deg"),
            ("tac_t", "tac_dev", "tac_seq", "tac_frames"),
        ):
            n = min(len(getattr(self, name)) for name in names)
            for name in names:
                setattr(cut, name, getattr(self, name)[:n])
        _, servos, pots, tac = cut.streams(tactile_shape)
        return servos, pots, (tac if tactile else None)


class _Rate:
    """Samples per second over the last ~second, for the live display."""

    def __init__(self) -> None:
        self.marks: list[tuple[float, int]] = []

    def update(self, now: float, total: int) -> float:
        self.marks.append((now, total))
        while len(self.marks) > 2 and now - self.marks[0][0] > 1.0:
            self.marks.pop(0)
        (t0, n0) = self.marks[0]
        return (total - n0) / (now - t0) if now > t0 else 0.0


def _jitter_ms(t: list[float], period_s: float) -> dict[str, float]:
    if len(t) < 3:
        return {}
    dt = np.diff(np.asarray(t))
    dev = np.abs(dt - period_s) * 1e3
    return {
        "interval_p50_ms": float(np.median(dt) * 1e3),
        "jitter_p50_ms": float(np.percentile(dev, 50)),
        "jitter_p99_ms": float(np.percentile(dev, 99)),
        "interval_max_ms": float(dt.max() * 1e3),
    }


def wait_open(bus, timeout_s: float = OPEN_WAIT_S) -> float:
    """Torque is off: wait until the fingers rest open (near zero, or no longer moving);
    the seconds waited. Grasps back to back would otherwise start half closed."""
    t_start = time.monotonic()
    still_since = None
    prev = None
    while True:
        pos = np.asarray(bus.read_sample().position_deg, dtype=np.float64)
        now = time.monotonic()
        if np.all(pos < OPEN_WITHIN_DEG):
            return now - t_start
        if prev is not None and np.all(np.abs(pos - prev) < 0.2):
            still_since = still_since or now
            if now - still_since > 0.3:
                return now - t_start
        else:
            still_since = None
        prev = pos
        if now - t_start > timeout_s:
            return now - t_start
        time.sleep(0.02)


def run_ep(
    devices: RigDevices,
    cfg: RigConfig,
    profile: EpProfile,
    *,
    on_live: Callable[[Live], None] | None = None,
    watch: AnytimeWatch | None = None,
) -> tuple[tuple, dict]:
    """Run the EP once; the raw streams and the loop's statistics. Raises GraspAborted.

    With ``watch``, the posterior of the squeeze so far is computed beside the loop, and
    the EP ends (torque off) once the watch asks for it: ``stats["stopped_early_s"]``."""
    period = 1.0 / profile.control_hz
    bus = devices.servos
    b = _Buffers()
    streams = devices.streams(cfg, b)
    late = 0
    hw_every = max(1, int(round(HW_POLL_S * profile.control_hz)))
    rates = {k: _Rate() for k in ("control", "servo", *(st.name for st in streams))}
    stats: dict[str, Any] = {}
    retries_before = int(getattr(bus.stats, "retries", 0))  # counters run since open
    try:
        wait_open(bus)
    except ServoError as exc:
        raise GraspAborted(
            f"servo bus failed before the EP: {exc.message}", cause="servos.bus", hint=exc.hint
        ) from None
    started: list[StreamAdapter] = []
    try:
        for st in streams:
            st.start()
            started.append(st)
    except BaseException:
        for st in started:  # a stream left running would flood the next grasp's start
            st.stop()
        raise
    try:
        # the loop must keep time on a busy machine too: first in line where allowed
        with raised_priority() as scheduling, bus.ep_session():
            stats["scheduling"] = scheduling or "normal"  # fifo, nice or normal
            t0 = time.monotonic()
            hard_end = t0 + profile.duration_s + EP_END_MARGIN_S
            for st in streams:
                st.last_s = t0
            if watch is not None:
                shape, has_tac = (cfg.tekscan.rows, cfg.tekscan.cols), devices.tekscan is not None
                ws, we = profile.squeeze_window_s
                watch.begin((t0 + ws, t0 + we), lambda: b.snapshot(shape, has_tac))
            k = 0
            live_every = max(1, int(round(profile.control_hz / 20)))
            while True:
                deadline = t0 + k * period
                wait = deadline - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                now = time.monotonic()
                t_rel = now - t0
                if t_rel > profile.duration_s:
                    break
                pwm = profile.pwm_at(t_rel)
                bus.write_pwm((pwm, pwm))
                b.cmd_t.append(now)
                b.cmd_p.append(pwm)
                s = bus.read_sample()
                b.srv_t.append(s.t_s)
                b.srv_pos.append(s.position_deg)
                b.srv_pwm.append(s.pwm_frac)
                b.srv_load.append(s.load_frac)
                if k % hw_every == 0:
                    bus.check_hardware_errors()
                if time.monotonic() > hard_end:
                    stats["hard_end_hit"] = True
                    break
                for st in streams:
                    st.drain(now)  # bounded by the driver; a stall raises GraspAborted
                if watch is not None and watch.stop_requested.is_set():
                    stats["stopped_early_s"] = now
                    break
                if on_live is not None and k % live_every == 0:
                    hz = {st.name: rates[st.name].update(now, st.count) for st in streams}
                    on_live(
                        Live(
                            t_rel_s=t_rel,
                            duration_s=profile.duration_s,
                            phase=profile.phase_at(t_rel),
                            pwm_frac=pwm,
                            position_deg=tuple(map(float, s.position_deg)),
                            distal_deg=tuple(map(float, b.pot_deg[-1]))
                            if b.pot_deg
                            else (0.0, 0.0),
                            load_frac=tuple(map(float, s.load_frac)),
                            tactile_sum=float(b.tac_frames[-1].sum()) if b.tac_frames else 0.0,
                            tactile_peak=int(b.tac_frames[-1].max()) if b.tac_frames else 0,
                            control_hz=rates["control"].update(now, len(b.cmd_t)),
                            servo_hz=rates["servo"].update(now, len(b.srv_t)),
                            adc_hz=hz.get("adc", 0.0),
                            tekscan_hz=hz.get("tekscan", 0.0),
                            stream_hz={st.kind.label: hz[st.name] for st in streams},
                            late_steps=late,
                            **_live_posterior(watch),
                        )
                    )
                k += 1
                after = time.monotonic()
                if after > t0 + k * period + period:
                    # overran by more than a whole period: take the next deadline after now
                    late += 1
                    log.debug(
                        "control step %d late by %.1f ms", k, (after - (t0 + k * period)) * 1e3
                    )
                    k = int((after - t0) / period) + 1
            # one more poll: a trip in the last interval, or while the host was frozen past the
            # planned end, is the servos' doing, and must be named so, not by the short streams
            bus.check_hardware_errors()
            # the streams run on for a moment after the release, so they cover its end
            stats["ep_end_s"] = time.monotonic()
        stats["ep_overrun_s"] = time.monotonic() - (t0 + profile.duration_s)  # torque is off now
    except ServoHardwareError as exc:
        raise GraspAborted(
            f"servo fault during the EP: {exc.message}", cause="servos.hardware", hint=exc.hint
        ) from None
    except ServoWatchdogError as exc:
        raise GraspAborted(
            f"the servos stopped during the EP: {exc.message}",
            cause="servos.watchdog",
            hint=exc.hint,
        ) from None
    except ServoTorqueLostError as exc:
        raise GraspAborted(
            f"the servos stopped driving during the EP: {exc.message}",
            cause="servos.torque_lost",
            hint=exc.hint,
        ) from None
    except ServoError as exc:
        raise GraspAborted(
            f"servo bus failed during the EP: {exc.message}", cause="servos.bus", hint=exc.hint
        ) from None
    finally:
        if watch is not None:
            watch.close()
        for st in streams:
            st.stop()  # the last samples, then stop; never raises
    if late:
        log.info("%d late control step(s) in the EP", late)
    stats.update(
        t0_s=t0,
        control_steps=len(b.cmd_t),
        late_steps=late,
        servo_samples=len(b.srv_t),
        potentiometer_samples=len(b.pot_t),
        tactile_frames=len(b.tac_t),
        adc_dropped=0,
        tekscan_dropped=0,
        servo_retries=int(getattr(bus.stats, "retries", 0)) - retries_before,
    )
    for st in streams:
        stats[f"{st.name}_dropped"] = st.dropped()
        if st.name not in ("adc", "tekscan"):  # an extra stream: its samples counted here
            stats[f"{st.name}_samples"] = st.count
    stats["control"] = _jitter_ms(b.cmd_t, period)
    stats["servo"] = _jitter_ms(b.srv_t, period)
    return b.streams((cfg.tekscan.rows, cfg.tekscan.cols)), stats


def _live_posterior(watch: AnytimeWatch | None) -> dict[str, Any]:
    if watch is None or watch.latest is None:
        return {"stop_when_sure": watch.threshold} if watch is not None else {}
    return {
        "top_object": watch.latest.top[0],
        "top_history": watch.top_history,
        "stop_when_sure": watch.threshold,
    }


def record_grasp(
    devices: RigDevices,
    cfg: RigConfig,
    profile: EpProfile,
    *,
    label: str,
    source: str,
    operator: str = "",
    session_id: str = "",
    on_live: Callable[[Live], None] | None = None,
    notes: dict | None = None,
    watch: AnytimeWatch | None = None,
) -> Grasp:
    """Run the EP, resample over the squeeze window, and return the labelled grasp (with
    ``watch``, a grasp stopped once sure holds the steps recorded, then NaN)."""
    started = _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")
    (commands, servos, pots, tac), stats = run_ep(
        devices, cfg, profile, on_live=on_live, watch=watch
    )
    t0 = stats["t0_s"]
    ws, we = profile.squeeze_window_s
    tactile = tac if devices.tekscan is not None else None
    stop = steps = None
    if "stopped_early_s" in stats:
        stats["ended_when_sure_s"] = stats["stopped_early_s"] - t0
        steps = steps_covered(
            servos=servos,
            potentiometers=pots,
            tactile=tactile,
            window=(t0 + ws, t0 + we),
            kinesthetic_steps=cfg.ep.kinesthetic_steps,
            tactile_steps=cfg.ep.tactile_steps,
        )
        stop = watch.early_stop(steps, (stats.pop("stopped_early_s") - t0 - ws) / (we - ws))
        steps = (steps[0], max(steps[1], 1))
        if steps == (cfg.ep.kinesthetic_steps, cfg.ep.tactile_steps if tactile else 1):
            stop = steps = None  # sure only in the release: every step of the squeeze is there
    try:
        res = resample_streams(
            servos=servos,
            potentiometers=pots,
            tactile=tactile,
            commands=commands,
            kinesthetic_steps=cfg.ep.kinesthetic_steps,
            tactile_steps=cfg.ep.tactile_steps,
            window=(t0 + ws, t0 + we),
            steps=steps,
        )
    except AcquisitionError as exc:
        raise GraspAborted(
            f"the grasp cannot be resampled: {exc.message}", cause="resample", hint=exc.hint
        ) from None
    res.params["window_from_ep_start_s"] = [ws, we]
    ep = profile.to_dict()
    ep.update({"achieved": {k: v for k, v in stats.items() if k not in ("t0_s", "ep_end_s")}})
    return Grasp(
        label=label,
        uuid=str(_uuid.uuid4()),
        source=source,
        started_utc=started,
        session_id=session_id,
        operator=operator,
        kinesthetic=res.kinesthetic,
        tactile=res.tactile,
        commands=commands,
        servos=servos,
        potentiometers=pots,
        tactile_raw=tactile,
        rig=to_dict(cfg),
        ep=ep,
        resample=res.params,
        software_version=__version__,
        notes=dict(notes or {}),
        early_stop=stop,
    )

"""Two-point calibration of the distal potentiometers and the servo zero.

1. **Open.** Torque off, the fingers rest open on their springs: each potentiometer's
   counts become the first point (``deg_a``, by default 0 deg) and each servo's raw Present
   Position becomes its zero (``servos.left_zero_deg`` / ``right_zero_deg``).
2. **Closed on a gauge.** The operator puts the gauge (a block that holds the distal
   phalanx at a known angle) between the fingers; they close on it at a low PWM, and the
   counts there become the second point (``deg_b`` = the gauge's angle).

The result is a new :class:`~haptic.config.RigConfig`; the command writes it with
:func:`haptic.config.dump_toml`.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from ..config import ChannelCalibration, RigConfig
from ..errors import AcquisitionError

#: PWM used to close the fingers on the gauge, and for how long before reading
CLOSE_PWM = 0.25
CLOSE_S = 2.0
READ_SAMPLES = 50


@dataclass
class CalibrationResult:
    open_counts: tuple[float, float]
    gauge_counts: tuple[float, float]
    servo_zero_deg: tuple[float, float]
    open_deg: float
    gauge_deg: float

    def apply(self, cfg: RigConfig) -> RigConfig:
        left = ChannelCalibration(
            counts_a=self.open_counts[0],
            deg_a=self.open_deg,
            counts_b=self.gauge_counts[0],
            deg_b=self.gauge_deg,
        )
        right = ChannelCalibration(
            counts_a=self.open_counts[1],
            deg_a=self.open_deg,
            counts_b=self.gauge_counts[1],
            deg_b=self.gauge_deg,
        )
        adc = dataclasses.replace(cfg.adc, left=left, right=right)
        servos = dataclasses.replace(
            cfg.servos, left_zero_deg=self.servo_zero_deg[0], right_zero_deg=self.servo_zero_deg[1]
        )
        return dataclasses.replace(cfg, adc=adc, servos=servos)


def _mean_counts(board, rate_hz: float) -> np.ndarray:
    board.start(rate_hz)
    try:
        samples = board.read(READ_SAMPLES, timeout_s=max(1.0, 3 * READ_SAMPLES / rate_hz))
    finally:
        board.stop()
    counts = np.stack([s.counts for s in samples]).astype(np.float64)
    return np.median(counts, axis=0)


def _mean_counts_holding(board, rate_hz: float, bus, pwm: float) -> np.ndarray:
    """:func:`_mean_counts` while the fingers keep pressing on the gauge: the servo loop
    goes on meanwhile, since 100 ms without an instruction trips the servos' Bus Watchdog
    (armed by ``ep_session``) and they would let go mid-measurement."""
    from ..errors import AdcError

    board.start(rate_hz)
    samples = []
    try:
        timeout_s = max(1.0, 3 * READ_SAMPLES / rate_hz)
        last = time.monotonic()
        while len(samples) < READ_SAMPLES:
            bus.write_pwm((pwm, pwm))
            bus.read_sample()
            got = board.read_available()
            now = time.monotonic()
            if got:
                samples.extend(got)
                last = now
            elif now - last > timeout_s:
                raise AdcError(
                    f"the ADC board on {board.port} stopped streaming: no valid frame for "
                    f"{timeout_s:g} s",
                    port=board.port,
                    hint="check the USB cable and the board's power",
                )
            time.sleep(0.01)
    finally:
        board.stop()
    counts = np.stack([s.counts for s in samples]).astype(np.float64)
    return np.median(counts, axis=0)


def calibrate(
    cfg: RigConfig, *, gauge_deg: float, open_deg: float = 0.0, confirm=lambda step: None
) -> CalibrationResult:
    """Run both steps on the rig of ``cfg``; ``confirm(step)`` waits for the operator
    ("open", then "gauge")."""
    from .. import devices

    raw = dataclasses.replace(
        cfg, servos=dataclasses.replace(cfg.servos, left_zero_deg=0.0, right_zero_deg=0.0)
    )
    bus = devices.make("servos", raw)
    board = devices.make("adc", cfg)
    try:
        bus.open()
        board.open()
        bus.torque_off()
        confirm("open")
        time.sleep(0.5)  # limp fingers settle on their springs
        positions = np.stack([bus.read_sample().position_deg for _ in range(10)])
        zero = np.median(positions, axis=0)
        open_counts = _mean_counts(board, cfg.adc.rate_hz)
        confirm("gauge")
        with bus.ep_session():
            t_end = time.monotonic() + CLOSE_S
            while time.monotonic() < t_end:
                bus.write_pwm((CLOSE_PWM, CLOSE_PWM))
                bus.read_sample()
                time.sleep(0.02)
            gauge_counts = _mean_counts_holding(board, cfg.adc.rate_hz, bus, CLOSE_PWM)
    finally:
        board.close()
        bus.close()
    if np.any(np.abs(gauge_counts - open_counts) < 8):
        bad = [
            side
            for side, d in zip(("left", "right"), gauge_counts - open_counts, strict=True)
            if abs(d) < 8
        ]
        raise AcquisitionError(
            f"the {' and '.join(bad)} potentiometer read the same open and on the gauge "
            f"(open {open_counts.tolist()}, gauge {gauge_counts.tolist()} counts)",
            hint="is the gauge between the fingers and the potentiometer wired?",
        )
    return CalibrationResult(
        open_counts=tuple(map(float, open_counts)),
        gauge_counts=tuple(map(float, gauge_counts)),
        servo_zero_deg=tuple(float(round(z, 3)) for z in zero),
        open_deg=float(open_deg),
        gauge_deg=float(gauge_deg),
    )

"""A simple plant: two free fingers, each a first-order motor; nothing to grasp.

Good enough for the servo bus on its own: a PWM command makes the finger speed up to a
no-load speed proportional to the PWM (time constant ``tau_s``), and it stops at the ends
of its travel, where the load rises to the applied PWM. The distal joints do not move and
the tactile image is zeros with a little sensor noise. The gripper-and-object physics of a
later issue replaces this behind the same :class:`~haptic.virtual.plant.Plant` protocol.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from ..grasp import TACTILE_FRAME_SHAPE
from .plant import ServoPlantState

#: XL430-W250 no-load speed at 11.1 V, about 57 rpm
NO_LOAD_SPEED_DPS = 57.0 * 6.0


class SimpleMotorPlant:
    def __init__(
        self,
        seed: int | None = None,
        *,
        tau_s: float = 0.05,
        travel_deg: tuple[float, float] = (0.0, 150.0),
        start_deg: tuple[float, float] = (0.0, 0.0),
        distal_deg: tuple[float, float] = (5.0, 5.0),
        tactile_shape: tuple[int, int] = TACTILE_FRAME_SHAPE,
        clock=time.monotonic,
    ) -> None:
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self._clock = clock
        self.tau_s = tau_s
        self.travel_deg = travel_deg
        self._pos = [float(start_deg[0]), float(start_deg[1])]
        self._vel = [0.0, 0.0]
        self._pwm = [0.0, 0.0]
        self._torque = [False, False]
        self._distal = (float(distal_deg[0]), float(distal_deg[1]))
        self._shape = tactile_shape
        self._t = clock()

    def _advance(self) -> None:
        now = self._clock()
        dt = now - self._t
        if dt <= 0:
            return
        self._t = now
        # integrate in short steps so a long gap between calls stays accurate
        steps = max(1, min(1000, int(dt / 0.002) + 1))
        h = dt / steps
        lo, hi = self.travel_deg
        for f in (0, 1):
            drive = self._pwm[f] if self._torque[f] else 0.0
            target = drive * NO_LOAD_SPEED_DPS
            for _ in range(steps):
                self._vel[f] += (target - self._vel[f]) * min(1.0, h / self.tau_s)
                self._pos[f] += self._vel[f] * h
                if self._pos[f] <= lo or self._pos[f] >= hi:
                    self._pos[f] = min(max(self._pos[f], lo), hi)
                    self._vel[f] = 0.0

    def command(self, finger: int, pwm_frac: float, torque_on: bool) -> None:
        with self._lock:
            self._advance()
            self._pwm[finger] = float(np.clip(pwm_frac, -1.0, 1.0))
            self._torque[finger] = bool(torque_on)

    def servo_state(self, finger: int) -> ServoPlantState:
        with self._lock:
            self._advance()
            pwm = self._pwm[finger] if self._torque[finger] else 0.0
            lo, hi = self.travel_deg
            pos = self._pos[finger]
            at_stop = (pos <= lo and pwm < 0) or (pos >= hi and pwm > 0)
            # free motion: load is the part of the drive not yet turned into speed
            load = pwm if at_stop else pwm - self._vel[finger] / NO_LOAD_SPEED_DPS
            return ServoPlantState(
                position_deg=pos,
                velocity_dps=self._vel[finger],
                pwm_frac=pwm,
                load_frac=float(np.clip(load, -1.0, 1.0)),
            )

    def distal_deg(self) -> tuple[float, float]:
        return self._distal

    def tactile(self) -> np.ndarray:
        with self._lock:
            noise = self._rng.integers(0, 3, size=self._shape, dtype=np.uint8)
        return noise

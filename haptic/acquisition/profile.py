"""The PWM profile of the squeeze-and-release exploratory procedure.

Four phases, both fingers driven alike::

    approach   pwm_min for approach_s: the fingers close onto the object and stop there
    up         pwm_min -> pwm_max linearly over ramp_s (the squeeze)
    hold       pwm_max for hold_s
    down       pwm_max -> pwm_min linearly over ramp_s (the release)

then torque goes off. The resampling window is ``up`` + ``hold`` (see
:mod:`haptic.acquisition.resample`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..config import EpConfig
from ..errors import UsageError

PHASES = ("approach", "up", "hold", "down", "done")


@dataclass(frozen=True)
class EpProfile:
    pwm_min: float
    pwm_max: float
    approach_s: float
    ramp_s: float
    hold_s: float
    control_hz: float

    @classmethod
    def from_config(cls, ep: EpConfig) -> EpProfile:
        return cls(
            pwm_min=ep.pwm_min,
            pwm_max=ep.pwm_max,
            approach_s=ep.approach_s,
            ramp_s=ep.ramp_s,
            hold_s=ep.hold_s,
            control_hz=ep.control_hz,
        )

    @property
    def duration_s(self) -> float:
        return self.approach_s + 2.0 * self.ramp_s + self.hold_s

    @property
    def squeeze_window_s(self) -> tuple[float, float]:
        """Start and end of the resampling window, seconds from the start of the EP."""
        return self.approach_s, self.approach_s + self.ramp_s + self.hold_s

    @property
    def steps(self) -> int:
        """Control steps, both ends included (the last sends pwm_min again)."""
        return int(math.floor(self.duration_s * self.control_hz + 1e-9)) + 1

    def scaled_to(self, total_s: float) -> EpProfile:
        """The same shape lasting ``total_s`` seconds (``--ep-seconds``)."""
        if not total_s > 0:
            raise UsageError(f"--ep-seconds must be positive, not {total_s}")
        k = total_s / self.duration_s
        return replace(
            self, approach_s=self.approach_s * k, ramp_s=self.ramp_s * k, hold_s=self.hold_s * k
        )

    def phase_at(self, t_rel_s: float) -> str:
        a, r, h = self.approach_s, self.ramp_s, self.hold_s
        if t_rel_s < a:
            return "approach"
        if t_rel_s < a + r:
            return "up"
        if t_rel_s < a + r + h:
            return "hold"
        if t_rel_s <= a + 2 * r + h + 1e-9:
            return "down"
        return "done"

    def pwm_at(self, t_rel_s: float) -> float:
        """PWM fraction (0..1 of 885) at ``t_rel_s`` seconds from the start of the EP."""
        a, r, h = self.approach_s, self.ramp_s, self.hold_s
        lo, hi = self.pwm_min, self.pwm_max
        t = t_rel_s
        if t < a:
            return lo
        if t < a + r:
            return lo + (hi - lo) * (t - a) / r
        if t < a + r + h:
            return hi
        if t < a + 2 * r + h:
            return hi - (hi - lo) * (t - a - r - h) / r
        return lo

    def schedule(self) -> tuple[np.ndarray, np.ndarray]:
        """The planned control steps: times from the start (s) and PWM fractions."""
        t = np.arange(self.steps, dtype=np.float64) / self.control_hz
        return t, np.array([self.pwm_at(x) for x in t], dtype=np.float64)

    def to_dict(self) -> dict[str, float]:
        return {
            "pwm_min": self.pwm_min,
            "pwm_max": self.pwm_max,
            "approach_s": self.approach_s,
            "ramp_s": self.ramp_s,
            "hold_s": self.hold_s,
            "control_hz": self.control_hz,
            "duration_s": self.duration_s,
        }

"""The interface between the virtual rig's physics and its byte-level device emulators.

One plant object stands behind all three virtual devices of a rig (servo bus, ADC board,
Tekscan bridge), so what the servos do shows up in the potentiometers and the tactile
image. Emulators call it from their own threads; implementations must be thread-safe and
advance their own state to ``time.monotonic()`` on every call (quasi-static models simply
integrate over the time since the last call).

Fingers are indexed 0 = left, 1 = right (servo ids come from the rig config).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

LEFT, RIGHT = 0, 1


@dataclass(frozen=True)
class ServoPlantState:
    """What one actuated joint's servo would measure."""

    position_deg: float  #: output shaft angle, servo frame (what Present Position reports)
    velocity_dps: float  #: deg/s
    pwm_frac: float  #: PWM actually applied, -1..1 (Present PWM / 885)
    load_frac: float  #: -1..1 (Present Load / 1000)
    input_voltage_v: float = 11.1
    temperature_c: float = 31.0
    overload: bool = False  #: the servo's overload protection would trip (Hardware Error bit 5)


@runtime_checkable
class Plant(Protocol):
    def command(self, finger: int, pwm_frac: float, torque_on: bool) -> None:
        """The servo of ``finger`` now drives with ``pwm_frac`` (-1..1), or is limp."""

    def servo_state(self, finger: int) -> ServoPlantState:
        """The actuated joint of ``finger`` as its servo measures it now."""

    def distal_deg(self) -> tuple[float, float]:
        """Distal joint angles (theta_2l, theta_2r) in degrees, as the potentiometers see them."""

    def tactile(self) -> np.ndarray:
        """The Tekscan image now: (rows, cols) uint8 raw values, noise and quantisation included."""

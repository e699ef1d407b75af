"""The XL430's own controllers: velocity, position and extended position modes as PWM.

The plant takes a PWM; in every mode but PWM the servo's firmware computes that PWM itself
from the goal, the profile and the gains (e-manual, "Operating Mode", "Profile Velocity",
"Position P Gain"). This module is that firmware: a profile generator (the e-manual's
velocity-based trapezoid, or its time-based one with Drive Mode bit 2) feeding a position
loop and a velocity loop, stepped by the servo bus at its own tick.

How closely, and why it differs: the position loop's bandwidth is the factory P gain's
(``KPP = P / 128`` PWM units per pulse, 22 /s at P = 640 on the XL430's 57 rpm no-load
speed), converted to a velocity demand so that a tick late by tens of milliseconds on a
loaded machine cannot make it ring; the D and I gains and the feedforward gains are held in
the table but not used. The D gain damps the loop as a velocity feedback (``D / 2000``
times the velocity error, 2 at the factory 4000), capped where a late tick would overdo it. The velocity loop uses the P and I gains as the e-manual scales them
(``KVP = P / 128``, ``KVI = I / 65536`` per ms) around a feedforward from the rated speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: the XL430-W250's no-load speed at 11.1 V (57 rpm), in pulses per second
NO_LOAD_PULSES_PER_S = 57.0 * 6.0 / 0.088
#: units of the table, per the e-manual
DPS_PER_VELOCITY_UNIT = 0.229 * 6.0
PULSES_PER_S_PER_VELOCITY_UNIT = DPS_PER_VELOCITY_UNIT / 0.088
#: Profile Acceleration: 214.577 rev/min^2 per unit, in pulses/s^2
PULSES_PER_S2_PER_ACCEL_UNIT = 214.577 * 4096.0 / 3600.0
PWM_FULL_SCALE = 885.0
#: the XL430's mechanical time constant as its firmware's damping assumes it
MOTOR_TAU_S = 0.05
#: a demand is never asked to close more than this share of the error in one tick
MAX_TICK_GAIN = 0.5


@dataclass
class Profile:
    """Limits of one move: pulses/s and pulses/s^2; None where the profile is off (step)."""

    velocity: float | None
    acceleration: float | None

    @property
    def kind(self) -> int:
        """Moving Status bits 4-5: 3 trapezoidal, 2 triangular, 1 rectangular, 0 step."""
        if self.velocity is None and self.acceleration is None:
            return 0
        if self.acceleration is None:
            return 1
        return 3 if self.velocity is not None else 2


def velocity_profile(profile_velocity: int, profile_acceleration: int, limit: int) -> Profile:
    """The velocity-based profile (Drive Mode bit 2 clear); 0 means unlimited, and an
    unlimited velocity is the Velocity Limit's."""
    v = profile_velocity or None
    if v is not None:
        v = min(v, limit or v)
    return Profile(
        None if v is None else v * PULSES_PER_S_PER_VELOCITY_UNIT,
        None if not profile_acceleration else profile_acceleration * PULSES_PER_S2_PER_ACCEL_UNIT,
    )


def time_profile(total_ms: int, accel_ms: int, distance: float) -> Profile:
    """The time-based profile (Drive Mode bit 2 set): the move takes ``total_ms``, of which
    ``accel_ms`` (at most half of it) accelerating and as long decelerating."""
    if total_ms <= 0:
        return Profile(None, None)
    t = total_ms / 1000.0
    ta = min(accel_ms, total_ms // 2) / 1000.0
    v = abs(distance) / max(t - ta, 1e-3)
    return Profile(max(v, 1.0), (v / ta) if ta > 0 else None)


class Trajectory:
    """The desired position and velocity the servo follows (Position/Velocity Trajectory)."""

    def __init__(self, position: float = 0.0) -> None:
        self.position = float(position)
        self.velocity = 0.0
        self.busy = False

    def reset(self, position: float) -> None:
        self.position = float(position)
        self.velocity = 0.0
        self.busy = False

    def step_to(self, goal: float, profile: Profile, dt: float) -> None:
        """Advance by ``dt`` towards ``goal`` under ``profile``."""
        dist = goal - self.position
        vmax, amax = profile.velocity, profile.acceleration
        if vmax is None and amax is None:
            self.position, self.velocity, self.busy = float(goal), 0.0, False
            return
        vmax = vmax if vmax is not None else NO_LOAD_PULSES_PER_S
        want = math.copysign(vmax, dist)
        if amax is not None:
            # brake so as to stop at the goal: v^2 = 2 a d
            want = math.copysign(min(vmax, math.sqrt(2.0 * amax * abs(dist))), dist)
            dv = want - self.velocity
            self.velocity += max(-amax * dt, min(amax * dt, dv))
        else:
            self.velocity = want
        step = self.velocity * dt
        if abs(step) >= abs(dist) or dist == 0:
            self.position, self.velocity, self.busy = float(goal), 0.0, False
        else:
            self.position += step
            self.busy = True

    def ramp_velocity(self, goal: float, acceleration: float | None, dt: float) -> None:
        """Velocity mode: the velocity trajectory ramps to ``goal`` (pulses/s)."""
        if acceleration is None:
            self.velocity = goal
        else:
            dv = goal - self.velocity
            self.velocity += max(-acceleration * dt, min(acceleration * dt, dv))
        self.busy = self.velocity != goal


def position_pwm(
    traj: Trajectory,
    present: float,
    velocity: float,
    gains: tuple[int, int],
    dt: float,
    pwm_limit: int,
) -> float:
    """PWM (-1..1) that follows ``traj`` from ``present`` (pulses) moving at ``velocity``
    (pulses/s), with the position (P, D) gains: P sets the bandwidth, D the damping."""
    p_gain, d_gain = gains
    bandwidth = (p_gain / 128.0) / PWM_FULL_SCALE * NO_LOAD_PULSES_PER_S
    damping = d_gain / 2000.0
    if dt > 0:
        bandwidth = min(bandwidth, MAX_TICK_GAIN / dt)
        # a late tick must not turn the damping into a kick: keep (1 + c) dt within tau
        damping = max(0.0, min(damping, MOTOR_TAU_S / dt - 1.0))
    demand = traj.velocity + bandwidth * (traj.position - present)
    return _clip((demand + damping * (demand - velocity)) / NO_LOAD_PULSES_PER_S, pwm_limit)


class VelocityLoop:
    """Velocity mode's PI loop, in the e-manual's scaling, around a rated-speed feedforward."""

    def __init__(self) -> None:
        self.integral = 0.0  #: PWM units

    def reset(self) -> None:
        self.integral = 0.0

    def pwm(
        self, demand: float, measured: float, p_gain: int, i_gain: int, dt: float, pwm_limit: int
    ) -> float:
        err_units = (demand - measured) / PULSES_PER_S_PER_VELOCITY_UNIT
        self.integral += (i_gain / 65536.0) * err_units * dt * 1000.0
        self.integral = max(-pwm_limit, min(pwm_limit, self.integral))
        units = (p_gain / 128.0) * err_units + self.integral
        return _clip(demand / NO_LOAD_PULSES_PER_S + units / PWM_FULL_SCALE, pwm_limit)


def _clip(frac: float, pwm_limit: int) -> float:
    lim = pwm_limit / PWM_FULL_SCALE
    return max(-lim, min(lim, frac))

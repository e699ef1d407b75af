"""Did the servos drive what the EP commanded? Present PWM against commanded PWM over the
squeeze, from a grasp's raw streams alone (so a file of any recorder version is judged).

In PWM mode (Operating Mode 16) an XL430 drives Goal PWM as it is, clipped to its PWM Limit,
and Present PWM reads that back. A servo whose torque went off, whose Bus Watchdog stopped
it, or that restarted mid-EP reads 0 while the command is tens of percent: the fingers did
not squeeze as the profile says, and the grasp is not what its label claims.

Each servo sample is held against the command in force when it was read and the one
before (the recorder writes Goal PWM and reads back in the same step, and a servo may
still show the previous goal), so the steepest ramp a config allows never counts as a
disagreement.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import PWM_FULL_SCALE
from ..grasp import Grasp

#: Present PWM this far (fraction of 885) outside the command counts as not following
#: (27 of 885; a torque-off while commanded 40 % is 0.40 off). From the e-manual's PWM mode
#: (Present PWM is the goal driven), not from a real recording: ../shared holds no raw
#: servo streams of the real rig; the virtual rig's read back exactly.
PWM_FOLLOW_TOL = 0.03
#: a servo not following for more than this much of the squeeze makes the grasp an error
#: (twice the Bus Watchdog's 100 ms: more than one missed poll of the recorder)
PWM_FOLLOW_MAX_S = 0.2
FINGERS = ("left", "right")


@dataclass(frozen=True)
class PwmDisagreement:
    finger: str  #: "left" or "right"
    off_s: float  #: seconds of the squeeze the servo did not follow the command
    window_s: float  #: the squeeze's length
    commanded_frac: float  #: the median command while it did not follow
    present_frac: float  #: the median Present PWM then


def _window(g: Grasp, cmd_t: np.ndarray, cmd_p: np.ndarray) -> tuple[float, float] | None:
    r = g.resample or {}
    try:
        return float(r["window_start_s"]), float(r["window_end_s"])
    except (KeyError, TypeError, ValueError):
        pass
    from ..errors import AcquisitionError
    from ..grasp import PwmCommandStream
    from ..signal import squeeze_window

    try:
        return squeeze_window(PwmCommandStream(t_s=cmd_t, pwm_frac=cmd_p))
    except AcquisitionError:
        return None  # a flat command: ep.no_squeeze says so


def _pwm_limit_frac(g: Grasp) -> float:
    try:
        return float((g.rig or {})["servos"]["pwm_limit"]) / PWM_FULL_SCALE
    except (KeyError, TypeError, ValueError):
        return 1.0


def pwm_disagreements(g: Grasp) -> list[PwmDisagreement]:
    """Each servo that did not drive the commanded PWM for more than ``PWM_FOLLOW_MAX_S`` of
    the squeeze; [] when it did, or when the grasp has no raw command or servo stream."""
    if g.commands is None or g.servos is None:
        return []
    cmd_t = np.asarray(g.commands.t_s, dtype=np.float64)
    cmd_p = np.asarray(g.commands.pwm_frac, dtype=np.float64)
    t = np.asarray(g.servos.t_s, dtype=np.float64)
    present = np.asarray(g.servos.pwm_frac, dtype=np.float64)
    if (
        cmd_t.size < 2
        or t.size < 2
        or cmd_p.shape != (cmd_t.size, 2)
        or present.shape != (t.size, 2)
        or not (np.all(np.isfinite(cmd_t)) and np.all(np.isfinite(cmd_p)))
        or not (np.all(np.isfinite(t)) and np.all(np.isfinite(present)))
    ):
        return []  # raw.* findings say what is wrong with such streams
    window = _window(g, cmd_t, cmd_p)
    if window is None:
        return []
    ws, we = window
    inside = (t >= ws) & (t <= we)
    k = np.searchsorted(cmd_t, t, side="right") - 1  # the command in force at each sample
    inside &= k >= 0
    if inside.sum() < 2:
        return []
    t, present, k = t[inside], present[inside], k[inside]
    lim = _pwm_limit_frac(g)
    now = np.clip(cmd_p[k], -lim, lim)
    before = np.clip(cmd_p[np.maximum(k - 1, 0)], -lim, lim)
    lo, hi = np.minimum(now, before), np.maximum(now, before)
    off = (present < lo - PWM_FOLLOW_TOL) | (present > hi + PWM_FOLLOW_TOL)
    dt = float(np.median(np.diff(t)))
    out = []
    for j, finger in enumerate(FINGERS):
        off_s = float(off[:, j].sum()) * dt
        if off_s > PWM_FOLLOW_MAX_S:
            out.append(
                PwmDisagreement(
                    finger=finger,
                    off_s=off_s,
                    window_s=we - ws,
                    commanded_frac=float(np.median(now[off[:, j], j])),
                    present_frac=float(np.median(present[off[:, j], j])),
                )
            )
    return out

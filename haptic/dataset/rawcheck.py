"""The value checks of a grasp's raw streams, shared by ``validate`` and every reader.

``validate`` reports every finding; ``pack``, ``train``, ``evaluate`` and ``predict`` refuse
(or with ``--skip-invalid`` leave out) a grasp with an error among them, in the same words:
a raw stream with NaN or time stamps that go back is as wrong in a pack as it is to validate.
"""

from __future__ import annotations

import math

import numpy as np

from ..grasp import KINESTHETIC_STEPS, TACTILE_STEPS, Grasp
from . import limits as L
from . import schema as S
from .guarded import Problem

#: the PWM command must span at least this (fraction of full scale) for a squeeze
SQUEEZE_MIN_PWM = 0.05
#: and the actuated joints must close by at least this much (deg)
SQUEEZE_MIN_DEG = 1.0
#: a sampling interval longer than this many median intervals is a gap
GAP_FACTOR = 5.0


def raw_findings(g: Grasp) -> list[tuple[str, Problem]]:
    """(severity, problem) of every check of the raw streams: errors and warnings."""
    out: list[tuple[str, Problem]] = []

    def add(severity: str, code: str, message: str, hint: str = "") -> None:
        out.append((severity, Problem(code, message, hint)))

    for group, fields in S.RAW_STREAMS.items():
        s = getattr(g, S.RAW_GRASP_FIELD[group])
        if s is None:
            continue
        t = np.asarray(s.t_s, dtype=np.float64)
        if t.size < 2:
            add("error", "raw.empty", f"raw {group} stream has {t.size} sample(s)")
            continue
        for fname, _ in fields:
            a = np.asarray(getattr(s, fname))
            if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
                add("error", "raw.nonfinite", f"raw {group}.{fname} holds NaN or Inf")
        dt = np.diff(t)
        if np.any(dt <= 0):
            add(
                "error",
                "raw.time_not_increasing",
                f"raw {group} time stamps are not strictly increasing "
                f"({int(np.sum(dt <= 0))} step(s))",
                "the host clock must be time.monotonic()",
            )
        else:
            med = float(np.median(dt))
            gaps = dt > GAP_FACTOR * med
            if np.any(gaps):
                add(
                    "warn",
                    "raw.gap",
                    f"raw {group} has {int(gaps.sum())} gap(s) in its sampling, "
                    f"the longest {dt.max() * 1e3:.0f} ms (median interval {med * 1e3:.1f} ms)",
                    "USB/TCP stalls or a busy host; check the cable and the load",
                )
        seq = getattr(s, "seq", None)
        if seq is not None and len(seq) >= 2:
            ds = np.diff(np.asarray(seq, dtype=np.int64))
            if np.any(ds <= 0):
                add(
                    "error",
                    "raw.seq_not_increasing",
                    f"raw {group} sequence numbers repeat or go back",
                )
            elif np.any(ds > 1):
                add(
                    "warn",
                    "raw.dropped",
                    f"raw {group} lost {int((ds - 1).sum())} sample(s) (sequence jumps)",
                    "the device or the link dropped frames",
                )
    if g.servos is not None:
        pos = np.asarray(g.servos.position_deg, dtype=np.float64)
        if pos.ndim == 2 and pos.shape[0] >= 2:
            moved = pos.max(axis=0) - pos.min(axis=0)
            if np.all(moved < SQUEEZE_MIN_DEG):
                add(
                    "warn",
                    "ep.no_squeeze",
                    f"the actuated joints moved only {moved.max():.2f} deg during the EP",
                    "the fingers did not close on the object: check pwm_max and the servos",
                )
    if g.commands is not None:
        p = np.asarray(g.commands.pwm_frac, dtype=np.float64)
        if p.size and float(p.max() - p.min()) < SQUEEZE_MIN_PWM:
            add(
                "warn",
                "ep.no_squeeze",
                f"the PWM command spans only {100 * float(p.max() - p.min()):.1f} % of full "
                f"scale, less than the {100 * SQUEEZE_MIN_PWM:.0f} % a squeeze needs",
                "the EP sent no squeeze; check ep.pwm_min and ep.pwm_max",
            )
    ep = g.ep or {}
    if isinstance(ep.get("pwm_max"), (int, float)) and isinstance(ep.get("pwm_min"), (int, float)):
        if ep["pwm_max"] <= ep["pwm_min"]:
            add(
                "warn",
                "ep.no_squeeze",
                f"EP pwm_max {ep['pwm_max']} is not above pwm_min {ep['pwm_min']}",
            )
    return out


def raw_problems(g: Grasp) -> list[Problem]:
    """The errors among :func:`raw_findings`: what every reader refuses."""
    return [p for severity, p in raw_findings(g) if severity == "error"]


def resample_params_problem(params: dict) -> Problem | None:
    """The step counts of a grasp's resample parameters, before anything is allocated from
    them: whole numbers from 2 to ``limits.MAX_RESAMPLE_STEPS``."""
    for key, default in (
        ("kinesthetic_steps", KINESTHETIC_STEPS),
        ("tactile_steps", TACTILE_STEPS),
    ):
        v = params.get(key, default)
        ok = (
            isinstance(v, (int, float))
            and not isinstance(v, bool)
            and math.isfinite(v)
            and v == int(v)
            and 2 <= v <= L.MAX_RESAMPLE_STEPS
        )
        if not ok:
            return Problem(
                "resample.params",
                f"resample_json {key} is {str(v)[:40]!r}, not a whole number from 2 to "
                f"{L.MAX_RESAMPLE_STEPS}",
                "the resample parameters were edited; record or import the grasp again",
            )
    return None

"""Resampling one grasp's raw streams to the paper's 41 kinesthetic and 21 tactile steps.

Below both of its users: acquisition resamples a grasp it has just recorded, dataset
re-derives a stored grasp to validate it; neither reaches into the other for it.

The window is the **squeeze phase** of the exploratory procedure: from the start of the PWM
ramp (after the approach at ``pwm_min`` has brought the fingers onto the object) to the end
of the hold at ``pwm_max``. The release ramp is left out. Why: every one of the 1800
published kinesthetic grasps is non-decreasing (no step falls by more than 3.3 deg, and 99 %
fall by less than 1.7 deg) and about 35-40 % of the closing happens in the second half of
the 41 samples; a window over squeeze *and* release would put the turn of the PWM in the
middle and the fingers would open again in the second half. See docs/acquisition.md.

All streams go onto one host ``time.monotonic()`` base. Streams with a device clock (the
ADC board, the Tekscan bridge) are placed on it through a straight-line fit of host receive
time against device time, which removes the USB/TCP delivery jitter but keeps drift
corrected; the servos have no clock, their host time stamps are used as they are.
Kinesthetic channels are interpolated linearly; tactile frames sensel by sensel, linearly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import AcquisitionError
from .grasp import (
    KINESTHETIC_STEPS,
    TACTILE_STEPS,
    Grasp,
    PotentiometerStream,
    PwmCommandStream,
    ServoStream,
    TactileStream,
)

METHOD = "linear"
WINDOW_NAME = "squeeze"  #: ramp up + hold, release excluded
#: a stream may start or end this far inside the window (in its own median sample intervals)
#: before the grasp counts as not covered
_EDGE_INTERVALS = 3.0
#: and at least this many seconds of slack, for slow streams
_EDGE_MIN_S = 0.05
#: a device-clock fit whose residuals exceed this is not trusted (host stamps used instead)
_FIT_MAX_RESIDUAL_S = 0.05


@dataclass
class Resampled:
    kinesthetic: (
        np.ndarray | None
    )  #: (steps, 4) float32 deg: theta_2l, theta_2r, theta_al, theta_ar
    tactile: np.ndarray | None  #: (steps, rows, cols) float32 raw units
    params: dict[str, Any]  #: JSON-able; stored in Grasp.resample


def squeeze_window(commands: PwmCommandStream, *, rel_tol: float = 1e-3) -> tuple[float, float]:
    """The squeeze phase found in the command stream: last step at the minimum before the
    peak, to the last step at the peak (so a hold at ``pwm_max`` is included)."""
    t = np.asarray(commands.t_s, dtype=np.float64)
    p = np.asarray(commands.pwm_frac, dtype=np.float64)
    if t.size < 2:
        raise AcquisitionError("the PWM command stream has fewer than 2 steps; no EP window")
    level = p.mean(axis=1) if p.ndim == 2 else p
    lo, hi = float(level.min()), float(level.max())
    if hi - lo <= 0:
        raise AcquisitionError("the PWM command stream is flat; no squeeze phase to resample")
    tol = rel_tol * (hi - lo) + 1e-9
    first_peak = int(np.flatnonzero(level >= hi - tol)[0])
    # the end of the first plateau at the peak (a hold), not a later return to it
    run_end = first_peak
    while run_end + 1 < level.size and level[run_end + 1] >= hi - tol:
        run_end += 1
    last_peak = run_end
    before = np.flatnonzero(level[: first_peak + 1] <= lo + tol)
    start = int(before[-1]) if before.size else 0
    return float(t[start]), float(t[last_peak])


def _median_dt(t: np.ndarray) -> float:
    return float(np.median(np.diff(t))) if t.size >= 2 else 0.0


def _device_time_on_host(t_host: np.ndarray, t_dev: np.ndarray) -> tuple[np.ndarray, str]:
    """Device time stamps mapped onto the host clock by a least-squares line, or the host
    stamps themselves when the device clock is absent, too short or not monotone."""
    t_host = np.asarray(t_host, dtype=np.float64)
    t_dev = np.asarray(t_dev, dtype=np.float64)
    if t_dev.shape != t_host.shape or t_host.size < 10 or np.any(np.diff(t_dev) <= 0):
        return t_host, "host"
    x = t_dev - t_dev[0]
    slope, intercept = np.polyfit(x, t_host, 1)
    if not (0.9 < slope < 1.1):  # device clock in unexpected units or broken
        return t_host, "host"
    fitted = intercept + slope * x
    resid = t_host - fitted
    if float(np.max(np.abs(resid))) > _FIT_MAX_RESIDUAL_S:
        return t_host, "host"
    # receive time = sample time + a latency >= 0: shift the line onto the lower envelope
    return fitted + float(resid.min()), "device_fit"


def _check_cover(name: str, t: np.ndarray, window: tuple[float, float]) -> None:
    if t.size < 2:
        raise AcquisitionError(
            f"the {name} stream has {t.size} sample(s); cannot resample the grasp"
        )
    slack = max(_EDGE_MIN_S, _EDGE_INTERVALS * _median_dt(t))
    if t[0] > window[0] + slack or t[-1] < window[1] - slack:
        raise AcquisitionError(
            f"the {name} stream covers {t[0] - window[0]:+.3f}..{t[-1] - window[0]:+.3f} s of the "
            f"EP window 0..{window[1] - window[0]:.3f} s; the grasp is incomplete",
            hint="the stream stopped or started late during the EP",
        )
    if np.any(np.diff(t) < 0):
        raise AcquisitionError(f"the {name} stream's time stamps go backwards")


def _interp_columns(t: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    values = np.asarray(values, dtype=np.float64)
    return np.stack([np.interp(grid, t, values[:, k]) for k in range(values.shape[1])], axis=1)


def _interp_frames(t: np.ndarray, frames: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Per-sensel linear interpolation: each grid time blends its two neighbouring frames."""
    n = t.size
    idx = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, n - 2)
    t0, t1 = t[idx], t[idx + 1]
    span = np.where(t1 > t0, t1 - t0, 1.0)
    w = np.clip((grid - t0) / span, 0.0, 1.0)[:, None, None]
    # only the frames the grid needs are converted (a stream of 10^5 uint8 frames would
    # take 4x its size as float32)
    f0 = frames[idx].astype(np.float32)
    f1 = frames[idx + 1].astype(np.float32)
    return ((1.0 - w) * f0 + w * f1).astype(np.float32)


def resample_streams(
    *,
    servos: ServoStream | None,
    potentiometers: PotentiometerStream | None,
    tactile: TactileStream | None,
    commands: PwmCommandStream | None,
    kinesthetic_steps: int = KINESTHETIC_STEPS,
    tactile_steps: int = TACTILE_STEPS,
    window: tuple[float, float] | None = None,
    steps: tuple[int, int] | None = None,
) -> Resampled:
    """Resample raw streams over the EP window (the squeeze phase found in ``commands``
    unless ``window`` gives host monotonic start and end seconds).

    Kinesthetic needs both the servos and the potentiometers, else it is ``None``; tactile
    is ``None`` without tactile frames. A stream that does not cover the window raises
    :class:`AcquisitionError`.

    ``steps=(k, j)`` resamples a squeeze that was stopped early: the grid is still the
    planned window's, only its first ``k`` kinesthetic and ``j`` tactile points are
    computed (they must be covered), and the rest are NaN, never extrapolated.
    """
    if window is None:
        if commands is None:
            raise AcquisitionError(
                "no EP window: the grasp has no PWM command stream",
                hint="pass window=(start_s, end_s)",
            )
        window = squeeze_window(commands)
        window_source = "commands"
    else:
        window_source = "given"
    ws, we = float(window[0]), float(window[1])
    if not we > ws:
        raise AcquisitionError(f"EP window {ws}..{we} s is empty")
    params: dict[str, Any] = {
        "window": WINDOW_NAME,
        "window_source": window_source,
        "window_start_s": ws,
        "window_end_s": we,
        "window_duration_s": we - ws,
        "time_base": "host_monotonic",
        "method": METHOD,
        "kinesthetic_steps": int(kinesthetic_steps),
        "tactile_steps": int(tactile_steps),
    }
    if steps is not None:
        params.update(
            kinesthetic_steps_recorded=int(steps[0]), tactile_steps_recorded=int(steps[1])
        )
    kin = None
    if servos is not None and potentiometers is not None:
        full = np.linspace(ws, we, int(kinesthetic_steps))
        grid = full if steps is None else full[: _recorded(steps[0], full.size, "kinesthetic")]
        t_srv = np.asarray(servos.t_s, dtype=np.float64)
        t_pot, pot_clock = _device_time_on_host(
            potentiometers.t_s, np.asarray(potentiometers.t_device_us) * 1e-6
        )
        _check_cover("servo", t_srv, (ws, float(grid[-1])))
        _check_cover("potentiometer", t_pot, (ws, float(grid[-1])))
        distal = _interp_columns(t_pot, potentiometers.angle_deg, grid)
        actuated = _interp_columns(t_srv, servos.position_deg, grid)
        kin = _padded(np.concatenate([distal, actuated], axis=1), full.size)
        params.update(
            potentiometer_clock=pot_clock,
            servo_clock="host",
            servo_samples=int(t_srv.size),
            potentiometer_samples=int(t_pot.size),
        )
    tac = None
    if tactile is not None and len(tactile.t_s) > 0:
        full = np.linspace(ws, we, int(tactile_steps))
        grid = full if steps is None else full[: _recorded(steps[1], full.size, "tactile")]
        t_tac, tac_clock = _device_time_on_host(tactile.t_s, tactile.t_device_s)
        _check_cover("tactile", t_tac, (ws, float(grid[-1])))
        tac = _padded(_interp_frames(t_tac, np.asarray(tactile.frames), grid), full.size)
        params.update(tactile_clock=tac_clock, tactile_frames=int(t_tac.size))
    return Resampled(kinesthetic=kin, tactile=tac, params=params)


def _recorded(k: int, total: int, what: str) -> int:
    if not 1 <= int(k) <= total:
        raise AcquisitionError(f"{k} recorded {what} steps is not within 1..{total}")
    return int(k)


def _padded(values: np.ndarray, total: int) -> np.ndarray:
    """``values`` (the recorded steps) followed by NaN rows up to ``total`` steps."""
    out = np.full((total, *values.shape[1:]), np.nan, dtype=np.float32)
    out[: values.shape[0]] = values
    return out


def steps_covered(
    *,
    servos: ServoStream | None,
    potentiometers: PotentiometerStream | None,
    tactile: TactileStream | None,
    window: tuple[float, float],
    kinesthetic_steps: int = KINESTHETIC_STEPS,
    tactile_steps: int = TACTILE_STEPS,
) -> tuple[int, int]:
    """How many points of the planned window's kinesthetic and tactile grids the streams
    so far reach (each on the time base :func:`resample_streams` puts it on): the steps of
    a squeeze in progress, or stopped, that are exact. 0 for a modality not recorded."""
    ws, we = float(window[0]), float(window[1])

    def reach(ends: list[float], n: int) -> int:
        if not ends:
            return 0
        return int(np.count_nonzero(np.linspace(ws, we, int(n)) <= min(ends)))

    kin_ends = []
    if servos is not None and potentiometers is not None:
        t_pot, _ = _device_time_on_host(
            potentiometers.t_s, np.asarray(potentiometers.t_device_us) * 1e-6
        )
        if len(servos.t_s) >= 2 and t_pot.size >= 2:
            kin_ends = [float(servos.t_s[-1]), float(t_pot[-1])]
    tac_ends = []
    if tactile is not None and len(tactile.t_s) >= 2:
        t_tac, _ = _device_time_on_host(tactile.t_s, tactile.t_device_s)
        tac_ends = [float(t_tac[-1])]
    return reach(kin_ends, kinesthetic_steps), reach(tac_ends, tactile_steps)


def resample_grasp(grasp: Grasp) -> Resampled:
    """Re-derive the resampled arrays from a grasp's raw streams with its stored parameters."""
    p = grasp.resample or {}
    window = None
    if "window_start_s" in p and "window_end_s" in p:
        window = (float(p["window_start_s"]), float(p["window_end_s"]))
    out = resample_streams(
        servos=grasp.servos,
        potentiometers=grasp.potentiometers,
        tactile=grasp.tactile_raw,
        commands=grasp.commands,
        kinesthetic_steps=int(p.get("kinesthetic_steps", KINESTHETIC_STEPS)),
        tactile_steps=int(p.get("tactile_steps", TACTILE_STEPS)),
        window=window,
        steps=_stored_steps(p),
    )
    if window is not None and p.get("window_source") == "commands":
        out.params["window_source"] = "commands"
    return out


def _stored_steps(params: dict[str, Any]) -> tuple[int, int] | None:
    """The recorded steps of a stopped grasp's resampling parameters (None: a full one)."""
    if "kinesthetic_steps_recorded" not in params:
        return None
    try:
        return int(params["kinesthetic_steps_recorded"]), int(params["tactile_steps_recorded"])
    except (KeyError, TypeError, ValueError, OverflowError):
        raise AcquisitionError(
            "the resampling parameters name recorded steps that are not two integers"
        ) from None

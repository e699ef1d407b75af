"""Acquisition benchmark: one full EP on the virtual rig through the real drivers.

Prints ONE JSON object: for the control loop (one sync write + one sync read per step),
the potentiometer stream and the Tekscan stream, the achieved rate against the configured
one and the jitter of the sample intervals (|interval - configured period|, p50 and p99).
Baseline in the same run: the same deadline scheduler with no device I/O at all, which is
what this machine's timer and scheduler alone allow.

    python benchmarks/acquisition.py                 # the default EP (46 s)
    python benchmarks/acquisition.py --ep-seconds 10 # shorter
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

from haptic.acquisition.profile import EpProfile
from haptic.acquisition.recorder import RigDevices, run_ep
from haptic.config import RigConfig
from haptic.virtual.rig import VirtualRig

GOAL_RATE_HZ = 100.0
GOAL_P99_JITTER_MS = 2.0


def jitter(t: np.ndarray, period_s: float) -> dict:
    dt = np.diff(np.asarray(t, dtype=np.float64))
    dev = np.abs(dt - period_s) * 1e3
    return {
        "interval_p50_ms": round(float(np.median(dt)) * 1e3, 3),
        "jitter_p50_ms": round(float(np.percentile(dev, 50)), 3),
        "jitter_p99_ms": round(float(np.percentile(dev, 99)), 3),
        "interval_max_ms": round(float(dt.max()) * 1e3, 3),
    }


def baseline(period_s: float, seconds: float) -> dict:
    """The deadline scheduler of the recorder, doing nothing per step."""
    t0 = time.monotonic()
    ticks = []
    k = 0
    while True:
        wait = t0 + k * period_s - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        now = time.monotonic()
        if now - t0 > seconds:
            break
        ticks.append(now)
        k += 1
    t = np.array(ticks)
    return {"achieved_hz": round((len(t) - 1) / (t[-1] - t[0]), 2), **jitter(t, period_s)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ep-seconds", type=float, default=None, help="scale the EP to this length")
    ap.add_argument("--object", default="sponge")
    ap.add_argument("--baseline-seconds", type=float, default=5.0)
    args = ap.parse_args()
    cfg = RigConfig()
    profile = EpProfile.from_config(cfg.ep)
    if args.ep_seconds:
        profile = profile.scaled_to(args.ep_seconds)
    period = 1.0 / profile.control_hz
    base = baseline(period, args.baseline_seconds)
    with VirtualRig(object_name=args.object, seed=0) as rig:
        rcfg = rig.config(cfg)
        with RigDevices.open(rcfg) as dev:
            (commands, servos, pots, tac), stats = run_ep(dev, rcfg, profile)
    dur = profile.duration_s
    ctl = commands.t_s
    pot_dev_s = pots.t_device_us.astype(np.float64) * 1e-6
    adc_period = 1.0 / rcfg.adc.rate_hz
    out = {
        "benchmark": "acquisition",
        "machine": {
            "cpus": os.cpu_count(),
            "load_avg": [round(x, 2) for x in os.getloadavg()],
            "python": platform.python_version(),
            "platform": platform.platform(),
        },
        "ep_seconds": round(dur, 3),
        "object": args.object,
        "baseline_scheduler_no_io": {"configured_hz": profile.control_hz, **base},
        "control": {
            "configured_hz": profile.control_hz,
            "achieved_hz": round((ctl.size - 1) / (ctl[-1] - ctl[0]), 2),
            "late_steps": stats["late_steps"],
            **jitter(ctl, period),
        },
        "servo_samples": {
            "configured_hz": profile.control_hz,
            "achieved_hz": round((servos.t_s.size - 1) / (servos.t_s[-1] - servos.t_s[0]), 2),
            **jitter(servos.t_s, period),
        },
        "adc": {
            "configured_hz": rcfg.adc.rate_hz,
            "achieved_hz": round((pot_dev_s.size - 1) / (pot_dev_s[-1] - pot_dev_s[0]), 2),
            "dropped": stats["adc_dropped"],
            "device_clock": jitter(pot_dev_s, adc_period),
            "host_time_stamps": jitter(pots.t_s, adc_period),
        },
        "tekscan": (
            {
                "achieved_hz": round((tac.t_s.size - 1) / (tac.t_s[-1] - tac.t_s[0]), 2),
                "frames": int(tac.t_s.size),
                "dropped": stats["tekscan_dropped"],
                "device_clock": jitter(tac.t_device_s, float(np.median(np.diff(tac.t_device_s)))),
            }
            if tac.t_s.size > 2
            else None
        ),
    }
    ok_rate = (
        out["control"]["achieved_hz"] >= 0.99 * profile.control_hz
        and out["adc"]["achieved_hz"] >= 0.99 * rcfg.adc.rate_hz
    )
    out["goal"] = {
        "rate_hz_at_least": GOAL_RATE_HZ,
        "p99_jitter_ms_below": GOAL_P99_JITTER_MS,
        "rates_held": bool(ok_rate),
        "control_p99_jitter_met": out["control"]["jitter_p99_ms"] < GOAL_P99_JITTER_MS,
        "servo_p99_jitter_met": out["servo_samples"]["jitter_p99_ms"] < GOAL_P99_JITTER_MS,
        "adc_device_p99_jitter_met": out["adc"]["device_clock"]["jitter_p99_ms"]
        < GOAL_P99_JITTER_MS,
    }
    sys.stdout.write(json.dumps(out) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

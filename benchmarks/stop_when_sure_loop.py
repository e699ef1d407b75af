"""Does watching the posterior cost the servo loop anything? One EP on the virtual rig with
the bundled model's prefix scorer watching (``--stop-when-sure 1``: it scores the whole
squeeze, never stops), against the same EP without it, in the same run, alternating. The
scorer runs in the watch's thread (``thread``) or in a child process as collect runs it
(``process``, :class:`~haptic.acquisition.anytime_watch.ProcessScorer`).

Prints ONE JSON object: per arm, the late control steps, the servo ticks missed (counted on
the ADC board's device clock over the EP: device seconds x control rate - servo samples),
the control interval's p99 jitter, and for the watch the scorings made and their mean time.

    python benchmarks/stop_when_sure_loop.py --ep-seconds 6 --repeats 2
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import time

import numpy as np

from haptic.acquisition.anytime_watch import AnytimeWatch, ProcessScorer
from haptic.acquisition.profile import EpProfile
from haptic.acquisition.recorder import GraspAborted, RigDevices, record_grasp
from haptic.classify.anytime import PrefixScorer
from haptic.virtual.rig import VirtualRig


class _Timed:
    def __init__(self, inner) -> None:
        self.inner, self.classes, self.times = inner, inner.classes, []

    def posterior(self, kinesthetic, tactile):
        t = time.perf_counter()
        try:
            return self.inner.posterior(kinesthetic, tactile)
        finally:
            self.times.append(time.perf_counter() - t)


def _missed(g, control_hz: float) -> float:
    pots, servos = g.potentiometers, g.servos
    inside = (pots.t_s >= servos.t_s[0]) & (pots.t_s <= servos.t_s[-1])
    span_s = float(np.ptp(pots.t_device_us[inside])) * 1e-6
    return span_s * control_hz - len(servos.t_s)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ep-seconds", type=float, default=6.0)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    scorer = _Timed(PrefixScorer.from_bundle("lhf"))
    child = ProcessScorer(functools.partial(PrefixScorer.from_bundle, "lhf"))
    scorers = {"without": None, "thread": scorer, "process": child}
    arms: dict[str, list[dict]] = {k: [] for k in scorers}
    with VirtualRig(object_name="sponge_smooth", seed=7) as rig:
        cfg = rig.config()
        profile = EpProfile.from_config(cfg.ep).scaled_to(args.ep_seconds)
        with RigDevices.open(cfg) as dev:
            for _ in range(args.repeats):
                for arm in arms:
                    sc = scorers[arm]
                    watch = AnytimeWatch(sc, threshold=1.0) if sc is not None else None
                    try:
                        g = record_grasp(
                            dev, cfg, profile, label="b", source="virtual", watch=watch
                        )
                    except GraspAborted as exc:  # counted: a busy machine may starve the rig
                        arms[arm].append({"aborted": exc.cause})
                        continue
                    a = g.ep["achieved"]
                    arms[arm].append(
                        {
                            "late_steps": a["late_steps"],
                            "missed_ticks": round(_missed(g, profile.control_hz), 1),
                            "control_jitter_p99_ms": round(a["control"]["jitter_p99_ms"], 2),
                            "scorings": len(watch.readings) if watch else 0,
                        }
                    )
    child.close()
    out = {
        "benchmark": "stop_when_sure_loop",
        "machine": f"{platform.node()} ({os.cpu_count()} cores), CPU only",
        "load_1min": os.getloadavg()[0],
        "ep_seconds": args.ep_seconds,
        "control_hz": profile.control_hz,
        "arms": arms,
        "thread_scoring_mean_ms": round(1e3 * float(np.mean(scorer.times)), 2)
        if scorer.times
        else None,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()

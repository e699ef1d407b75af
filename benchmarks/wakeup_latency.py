"""How late a thread wakes from a short sleep on a busy machine, in the normal scheduling
class and as ``haptic.priority.raise_this_thread`` leaves it (SCHED_FIFO where allowed).

``--burners K`` CPU-bound processes run in this process's session (the case where Linux's
per-session CPU sharing does not shield the sleeper); the thread sleeps 5 ms (the EP's step
is 10 ms) for ``--seconds`` in each class. Prints ONE JSON object with the overshoot
percentiles in ms and the load average.

    python benchmarks/wakeup_latency.py [--burners 2] [--seconds 8]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import time

import numpy as np

from haptic.priority import raised_priority

SLEEP_S = 0.005


def _burn() -> None:
    x = 0
    while True:
        x = (x * 1103515245 + 12345) & 0xFFFFFFFF


def _overshoot_ms(seconds: float) -> dict[str, float]:
    over = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t = time.monotonic()
        time.sleep(SLEEP_S)
        over.append(time.monotonic() - t - SLEEP_S)
    o = np.array(over) * 1e3
    return {
        "sleeps": int(o.size),
        "p50_ms": round(float(np.percentile(o, 50)), 2),
        "p99_ms": round(float(np.percentile(o, 99)), 2),
        "max_ms": round(float(o.max()), 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--burners", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=8.0)
    args = ap.parse_args()
    burners = [mp.Process(target=_burn, daemon=True) for _ in range(args.burners)]
    for b in burners:
        b.start()
    try:
        time.sleep(1.0)
        load = os.getloadavg()[0]
        normal = _overshoot_ms(args.seconds)
        with raised_priority() as got:
            raised = _overshoot_ms(args.seconds)
    finally:
        for b in burners:
            b.terminate()
            b.join()
    print(
        json.dumps(
            {
                "benchmark": "wakeup_latency",
                "burners": args.burners,
                "sleep_ms": SLEEP_S * 1e3,
                "load_1min": round(load, 2),
                "cpus": os.cpu_count(),
                "normal": normal,
                "raised": {"scheduling": got or "normal", **raised},
            }
        )
    )


if __name__ == "__main__":
    main()

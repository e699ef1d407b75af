"""How late the virtual servo bus answers: write + read cycles against ``VirtualRig()``.

The figure behind ``haptic.drivers.dynamixel.VIRTUAL_PACKET_TIMEOUT_MS``: the emulator is a
process sharing the machine's CPUs, so on a loaded machine its replies can take longer than
the dynamixel-sdk's own reply timeout (~34 ms). Each cycle is one GroupSyncWrite of Goal PWM
and one GroupSyncRead of both servos through ``ServoBus``, with a 3 s reply timeout so that
no cycle is cut short, and a 10 ms pause between cycles like the EP's control step. Prints
ONE JSON object with the cycle time percentiles and the load average.

    python benchmarks/virtual_reply_latency.py [--seconds 30] [--plant gripper|simple]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

from haptic.drivers.dynamixel import VIRTUAL_PACKET_TIMEOUT_MS, ServoBus
from haptic.virtual.rig import VirtualRig

#: the SDK's own reply timeout for a sync read of two servos (2 x 16 ms + 2 ms + the bytes)
SDK_TIMEOUT_MS = 34.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--plant", default="gripper", choices=["gripper", "simple"])
    args = ap.parse_args()
    load_before = os.getloadavg()
    cycles_ms = []
    with VirtualRig(plant=args.plant) as rig:
        cfg = rig.config().servos
        with (
            ServoBus(cfg.port, ids=cfg.ids, retries=0, min_packet_timeout_ms=3000) as bus,
            bus.ep_session(),
        ):
            end = time.monotonic() + args.seconds
            while time.monotonic() < end:
                t0 = time.perf_counter()
                bus.write_pwm((0.1, 0.1))
                bus.read_sample()
                cycles_ms.append((time.perf_counter() - t0) * 1e3)
                time.sleep(0.01)
    c = np.array(cycles_ms)
    print(
        json.dumps(
            {
                "benchmark": "virtual_reply_latency",
                "plant": args.plant,
                "cycles": int(c.size),
                "p50_ms": round(float(np.percentile(c, 50)), 2),
                "p99_ms": round(float(np.percentile(c, 99)), 2),
                "p99_9_ms": round(float(np.percentile(c, 99.9)), 2),
                "max_ms": round(float(c.max()), 1),
                "over_sdk_timeout": int((c > SDK_TIMEOUT_MS).sum()),
                "sdk_timeout_ms": SDK_TIMEOUT_MS,
                "virtual_floor_ms": VIRTUAL_PACKET_TIMEOUT_MS,
                "load_avg_before": [round(x, 2) for x in load_before],
                "load_avg_after": [round(x, 2) for x in os.getloadavg()],
                "cpus": os.cpu_count(),
                "python": platform.python_version(),
            }
        )
    )


if __name__ == "__main__":
    main()

"""What the EP's 0.1 s poll of the servos' own state costs on the virtual bus.

Per poll (``ServoBus.check_hardware_errors`` inside an EP): bus transactions, counted by
the driver (``stats.transactions``), and the time of a poll (median, p99), over ``--polls``
polls, each after one control step (a Goal PWM sync write and a sample sync read). Prints
ONE JSON object.

    python benchmarks/servo_poll.py [--polls 200]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from haptic.drivers.dynamixel import ServoBus
from haptic.virtual.rig import VirtualRig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--polls", type=int, default=200)
    args = ap.parse_args()
    with VirtualRig(plant="simple") as rig:
        cfg = rig.config().servos
        with ServoBus(cfg.port, ids=cfg.ids) as bus, bus.ep_session():
            took, per_poll = [], []
            for _ in range(args.polls):
                bus.write_pwm((0.1, 0.1))
                bus.read_sample()
                n0, t0 = bus.stats.transactions, time.perf_counter()
                bus.check_hardware_errors()
                took.append(time.perf_counter() - t0)
                per_poll.append(bus.stats.transactions - n0)
            retries = bus.stats.retries
    ms = np.array(took) * 1e3
    print(
        json.dumps(
            {
                "benchmark": "servo_poll",
                "polls": args.polls,
                "transactions_per_poll": float(np.mean(per_poll)),
                "retries": retries,
                "poll_p50_ms": round(float(np.percentile(ms, 50)), 2),
                "poll_p99_ms": round(float(np.percentile(ms, 99)), 2),
                "load_1min": round(os.getloadavg()[0], 2),
            }
        )
    )


if __name__ == "__main__":
    main()

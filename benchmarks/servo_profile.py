"""How closely the twin's position mode follows the e-manual's profile.

For a few Goal Position moves on a bench plant (no end stops), in-process: the time the
e-manual's trapezoid takes (velocity-based profile: ``t = d / v + v / a``; no profile: the
no-load speed), the time the twin's Present Position takes to come within 20 pulses, and
to settle (Moving 0 with In-Position). The servo is stepped every ``--tick-ms`` as the bus
emulator steps it. Prints ONE JSON object.

    python benchmarks/servo_profile.py [--tick-ms 10]
"""

from __future__ import annotations

import argparse
import json
import time

from haptic.drivers import dxl_registers as reg
from haptic.virtual import xl430_motion as motion
from haptic.virtual import xl430_table as tbl
from haptic.virtual.simple_plant import SimpleMotorPlant
from haptic.virtual.xl430 import Xl430

MOVES = [  # (profile velocity, profile acceleration, distance in pulses)
    (0, 0, 2048),
    (100, 20, 2048),
    (200, 50, 4000),
    (50, 0, 1024),
]


def _expected_s(pv: int, pa: int, d: float) -> float:
    prof = motion.velocity_profile(pv, pa, 265)
    v = prof.velocity or motion.NO_LOAD_PULSES_PER_S
    if prof.acceleration is None:
        return d / v
    a = prof.acceleration
    if v * v / a > d:  # triangular: never reaches v
        return 2 * (d / a) ** 0.5
    return d / v + v / a


def run(tick_s: float) -> list[dict]:
    out = []
    for pv, pa, d in MOVES:
        sv = Xl430(1, 0, SimpleMotorPlant(seed=0, travel_deg=(-1e9, 1e9)))
        sv.write(tbl.PROFILE_VELOCITY.address, pv.to_bytes(4, "little"))
        sv.write(tbl.PROFILE_ACCELERATION.address, pa.to_bytes(4, "little"))
        sv.write(reg.TORQUE_ENABLE.address, b"\x01")
        start = sv.get(reg.PRESENT_POSITION)
        goal = start + d
        t0 = time.monotonic()
        sv.write(reg.GOAL_POSITION.address, goal.to_bytes(4, "little", signed=True))
        reached = settled = None
        while time.monotonic() - t0 < 10.0:
            sv.step()
            sv.read(0, 1)
            now = time.monotonic() - t0
            if reached is None and abs(sv.get(reg.PRESENT_POSITION) - goal) <= 20:
                reached = now
            if reached is not None and sv.mem[tbl.MOVING.address] == 0:
                if sv.mem[tbl.MOVING_STATUS.address] & 0x01:
                    settled = now
                    break
            time.sleep(tick_s)
        out.append(
            {
                "profile_velocity": pv,
                "profile_acceleration": pa,
                "pulses": d,
                "e_manual_s": round(_expected_s(pv, pa, d), 3),
                "within_20_s": None if reached is None else round(reached, 3),
                "settled_s": None if settled is None else round(settled, 3),
                "final_error_pulses": sv.get(reg.PRESENT_POSITION) - goal,
            }
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tick-ms", type=float, default=10.0)
    args = ap.parse_args()
    moves = run(args.tick_ms / 1000.0)
    print(json.dumps({"benchmark": "servo_profile", "tick_ms": args.tick_ms, "moves": moves}))


if __name__ == "__main__":
    main()

"""Servo loop rate: sync-write + sync-read cycles per second for two servos on the virtual bus.

Measures, in the same run and on the same bus, the EP's control step done two ways:

* ``bare_sdk``: dynamixel-sdk calls only (GroupSyncWrite of Goal PWM, GroupSyncRead of
  Present PWM..Position, getData and signed decoding of the four values per servo);
* ``servobus``: ``ServoBus.write_pwm`` + ``ServoBus.read_sample`` (the same two packets,
  plus clipping, retries bookkeeping and the conversion to a ServoSample).

The two kinds alternate cycle by cycle (ABBA order), each cycle timed on its own, so the
load of a shared machine hits both alike. A rate is cycles / the summed time of that kind's
cycles; ``ratio`` = servobus rate / bare_sdk rate. Goal: ratio >= 0.9. Prints ONE JSON object.

    python benchmarks/servo_loop.py [--cycles 4000] [--plant simple|gripper]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from importlib.metadata import version

from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler

from haptic.drivers import dxl_registers as reg
from haptic.drivers.dynamixel import ServoBus
from haptic.virtual.rig import VirtualRig


def _signed(v: int, bits: int) -> int:
    return v - (1 << bits) if v >= 1 << (bits - 1) else v


class BareLoop:
    """The control step written against the SDK alone, as a user's own script would do it."""

    def __init__(self, port: PortHandler, ids: tuple[int, int]) -> None:
        ph = PacketHandler(2.0)
        self.ids = ids
        self.gsw = GroupSyncWrite(port, ph, reg.GOAL_PWM.address, 2)
        self.gsr = GroupSyncRead(port, ph, reg.SAMPLE_START, reg.SAMPLE_LENGTH)
        for i in ids:
            self.gsw.addParam(i, [0, 0])
            self.gsr.addParam(i)
        self.failures = 0

    def cycle(self, v: int) -> None:
        gsw, gsr = self.gsw, self.gsr
        for i in self.ids:
            gsw.changeParam(i, [v & 0xFF, v >> 8])
        if gsw.txPacket() != COMM_SUCCESS or gsr.txRxPacket() != COMM_SUCCESS:
            # a reply later than the SDK's timeout (a starved emulator on a loaded machine):
            # counted, like ServoBus's retries, rather than ending the run
            self.failures += 1
            return
        for i in self.ids:
            _signed(gsr.getData(i, 124, 2), 16)
            _signed(gsr.getData(i, 126, 2), 16)
            _signed(gsr.getData(i, 128, 4), 32)
            _signed(gsr.getData(i, 132, 4), 32)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=4000, help="cycles of each kind")
    ap.add_argument(
        "--plant",
        default="simple",
        choices=["simple", "gripper"],
        help="physics behind the emulator (simple: the bus alone)",
    )
    args = ap.parse_args()
    bare_dt: list[float] = []
    ours_dt: list[float] = []
    clock = time.perf_counter
    with VirtualRig(plant=args.plant) as rig:
        cfg = rig.config().servos
        with ServoBus.from_config(cfg) as bus, bus.ep_session():
            # the same servos, the same settings (PWM mode, Return Delay 0), a second handle
            port = PortHandler(cfg.port)
            port.openPort()
            port.setBaudRate(cfg.baudrate)
            bare = BareLoop(port, cfg.ids)
            for _ in range(100):  # warm-up
                bare.cycle(80)
                bus.write_pwm((80 / 885, 80 / 885))
                bus.read_sample()
            for k in range(args.cycles):
                v = 80 + (k & 63)
                f = v / 885
                order = (0, 1) if k % 4 in (0, 3) else (1, 0)  # ABBA
                for kind in order:
                    t0 = clock()
                    if kind == 0:
                        bare.cycle(v)
                        bare_dt.append(clock() - t0)
                    else:
                        bus.write_pwm((f, f))
                        bus.read_sample()
                        ours_dt.append(clock() - t0)
            port.closePort()
            stats = bus.stats
    bare_rate = len(bare_dt) / sum(bare_dt)
    ours_rate = len(ours_dt) / sum(ours_dt)
    out = {
        "benchmark": "servo_loop",
        "what": "sync-write Goal PWM + sync-read Present PWM..Position, 2 servos, virtual bus",
        "bare_sdk_cycles_per_s": round(bare_rate, 1),
        "servobus_cycles_per_s": round(ours_rate, 1),
        "ratio": round(ours_rate / bare_rate, 3),
        "goal_ratio": 0.9,
        "meets_goal": ours_rate / bare_rate >= 0.9,
        # robust to the long tail of a shared machine's scheduling hiccups
        "ratio_of_median_cycles": round(statistics.median(bare_dt) / statistics.median(ours_dt), 3),
        "median_cycle_us": {
            "bare_sdk": round(statistics.median(bare_dt) * 1e6, 1),
            "servobus": round(statistics.median(ours_dt) * 1e6, 1),
        },
        "cycles": args.cycles,
        "plant": args.plant,
        "servobus_retries": stats.retries,
        "bare_sdk_failed_cycles": bare.failures,
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "python": sys.version.split()[0],
            "dynamixel_sdk": version("dynamixel-sdk"),
        },
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())

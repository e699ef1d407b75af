"""Servo loop rate: sync-write + sync-read cycles per second for two servos on the virtual bus.

Measures, in the same run and on the same bus, the EP's control step done two ways:

* ``bare_sdk``: dynamixel-sdk calls only (GroupSyncWrite of Goal PWM, GroupSyncRead of
  Present PWM..Position, getData and signed decoding of the four values per servo);
* ``servobus``: ``ServoBus.write_pwm`` + ``ServoBus.read_sample`` (the same two packets,
  plus clipping, retries bookkeeping and the conversion to a ServoSample).

Blocks of the two alternate, so drifts in machine load hit both alike; ``ratio`` is the
median over rounds of servobus / bare_sdk of adjacent blocks. Goal: ratio >= 0.9. Prints
ONE JSON object.

    python benchmarks/servo_loop.py [--cycles 100] [--rounds 40] [--plant simple|gripper]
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


def bare_block(port: PortHandler, ph, ids: tuple[int, int], cycles: int) -> float:
    gsw = GroupSyncWrite(port, ph, reg.GOAL_PWM.address, 2)
    gsr = GroupSyncRead(port, ph, reg.SAMPLE_START, reg.SAMPLE_LENGTH)
    for i in ids:
        gsw.addParam(i, [0, 0])
        gsr.addParam(i)
    t0 = time.perf_counter()
    for k in range(cycles):
        v = (80 + (k & 63)) & 0xFFFF
        for i in ids:
            gsw.changeParam(i, [v & 0xFF, v >> 8])
        if gsw.txPacket() != COMM_SUCCESS or gsr.txRxPacket() != COMM_SUCCESS:
            raise RuntimeError("bare SDK cycle failed")
        for i in ids:
            _signed(gsr.getData(i, 124, 2), 16)
            _signed(gsr.getData(i, 126, 2), 16)
            _signed(gsr.getData(i, 128, 4), 32)
            _signed(gsr.getData(i, 132, 4), 32)
    return cycles / (time.perf_counter() - t0)


def servobus_block(bus: ServoBus, cycles: int) -> float:
    t0 = time.perf_counter()
    for k in range(cycles):
        f = (80 + (k & 63)) / 885
        bus.write_pwm((f, f))
        bus.read_sample()
    return cycles / (time.perf_counter() - t0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=100, help="cycles per block")
    ap.add_argument("--rounds", type=int, default=40, help="blocks of each kind, alternating")
    ap.add_argument("--plant", default="simple", choices=["simple", "gripper"],
                    help="physics behind the emulator (simple: the bus alone)")
    args = ap.parse_args()
    bare, ours = [], []
    with VirtualRig(plant=args.plant) as rig:
        cfg = rig.config().servos
        with ServoBus.from_config(cfg) as bus, bus.ep_session():
            # the same servos, the same settings (PWM mode, Return Delay 0), a second handle
            port = PortHandler(cfg.port)
            port.openPort()
            port.setBaudRate(cfg.baudrate)
            ph = PacketHandler(2.0)
            servobus_block(bus, 50)  # warm-up
            bare_block(port, ph, cfg.ids, 50)
            for r in range(args.rounds):
                # ABBA order: neither kind always runs first after the other
                if r % 2:
                    ours.append(servobus_block(bus, args.cycles))
                    bare.append(bare_block(port, ph, cfg.ids, args.cycles))
                else:
                    bare.append(bare_block(port, ph, cfg.ids, args.cycles))
                    ours.append(servobus_block(bus, args.cycles))
            port.closePort()
            stats = bus.stats
    bare_rate, ours_rate = statistics.median(bare), statistics.median(ours)
    # adjacent blocks share the machine's load of the moment: their ratio is the fair figure
    paired = [o / b for o, b in zip(ours, bare, strict=True)]
    ratio = statistics.median(paired)
    out = {
        "benchmark": "servo_loop",
        "what": "sync-write Goal PWM + sync-read Present PWM..Position, 2 servos, virtual bus",
        "bare_sdk_cycles_per_s": round(bare_rate, 1),
        "servobus_cycles_per_s": round(ours_rate, 1),
        "ratio": round(ratio, 3),
        "ratio_of_medians": round(ours_rate / bare_rate, 3),
        "goal_ratio": 0.9,
        "meets_goal": ratio >= 0.9,
        "paired_ratio_quartiles": [round(q, 3) for q in statistics.quantiles(paired, n=4)],
        "plant": args.plant,
        "cycles_per_block": args.cycles,
        "rounds": args.rounds,
        "servobus_retries": stats.retries,
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                    "python": sys.version.split()[0], "dynamixel_sdk": version("dynamixel-sdk")},
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())

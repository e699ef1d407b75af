"""The virtual rig on a busy machine: pairs of concurrent full-length virtual sessions with
CPU-bound burner processes beside them.

Each pair is two ``haptic collect --virtual --object OBJ --grasps 1 --yes --json`` at the
default EP length (46 s), started together, each with its own virtual rig; ``--burners K``
processes spin on the CPUs for the whole run. Counted from each session's JSON summary and
exit code: sessions stopped (the summary's ``stopped``, or no JSON at all), grasps rejected
(by cause) and written. The 1-minute load average is sampled every 5 s. Prints ONE JSON
object.

    python benchmarks/busy_rig.py [--pairs 20] [--burners 2] [--object sponge]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path


def _burn() -> None:
    x = 0
    while True:
        x = (x * 1103515245 + 12345) & 0xFFFFFFFF


def _session(out: Path, object_name: str, seed: int) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "haptic",
        "collect",
        "--virtual",
        "--object",
        object_name,
        "--seed",
        str(seed),
        "--grasps",
        "1",
        "--yes",
        "--json",
        "--out",
        str(out),
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    try:
        summary = json.loads(p.stdout.strip().splitlines()[-1])
    except (json.JSONDecodeError, IndexError):
        summary = None
    return {"rc": p.returncode, "summary": summary, "stderr_tail": p.stderr.strip()[-300:]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=20)
    ap.add_argument("--burners", type=int, default=2)
    ap.add_argument("--object", default="sponge")
    args = ap.parse_args()

    loads: list[float] = []
    done = threading.Event()

    def sample_load() -> None:
        while not done.wait(5.0):
            loads.append(os.getloadavg()[0])

    burners = [mp.Process(target=_burn, daemon=True) for _ in range(args.burners)]
    for b in burners:
        b.start()
    sampler = threading.Thread(target=sample_load, daemon=True)
    sampler.start()
    t_start = time.monotonic()
    results = []
    try:
        with tempfile.TemporaryDirectory(prefix="busy_rig_") as tmp:
            with ThreadPoolExecutor(max_workers=2) as pool:
                for i in range(args.pairs):
                    pair = [
                        pool.submit(_session, Path(tmp) / f"p{i}_{j}", args.object, 100 * i + j)
                        for j in (0, 1)
                    ]
                    results += [f.result() for f in pair]
    finally:
        done.set()
        for b in burners:
            b.terminate()
            b.join()
    wall_s = time.monotonic() - t_start

    stopped, causes, written, failures = 0, Counter(), 0, []
    for r in results:
        s = r["summary"]
        if s is None or s.get("stopped"):
            stopped += 1
            failures.append((s or {}).get("stopped") or f"rc {r['rc']}: {r['stderr_tail']}")
        if s is not None:
            written += len(s.get("written", []))
            for rej in s.get("rejected", []):
                causes[rej["cause"]] += 1
                failures.append(f"rejected ({rej['cause']}): {rej['message']}")
    print(
        json.dumps(
            {
                "benchmark": "busy_rig",
                "pairs": args.pairs,
                "burners": args.burners,
                "sessions": len(results),
                "sessions_stopped": stopped,
                "grasps_written": written,
                "grasps_rejected": sum(causes.values()),
                "rejected_by_cause": dict(causes),
                "load_1min": {
                    "min": round(min(loads), 2) if loads else None,
                    "mean": round(sum(loads) / len(loads), 2) if loads else None,
                    "max": round(max(loads), 2) if loads else None,
                },
                "cpus": os.cpu_count(),
                "wall_s": round(wall_s, 1),
                "python": platform.python_version(),
                "failures": failures[:20],
            }
        )
    )


if __name__ == "__main__":
    main()

"""Time and peak memory of `haptic tekscan inspect` on hostile exports; prints one JSON object.

Cases: a number of --digits digits then a letter in each place the reader parses a number,
and exports of about --mbytes MB: frames at the sensel limit, and 1 x 1 frames (the most
frames per byte). Each case runs `haptic tekscan inspect` in its own process; the figures
are its wall seconds, CPU seconds and peak RSS.

    python benchmarks/tekscan_hostile.py --digits 40000 --mbytes 10
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HEADER = [
    "DATA_TYPE MOVIE",
    "SENSOR_TYPE 6077",
    "ROWS {rows}",
    "COLS {cols}",
    "ROW_SPACING 0.127 centimeters",
    "SECONDS_PER_FRAME 0.01",
    "UNITS raw",
    "ASCII_DATA @@",
]


def export(rows: int, cols: int, frames: int, *, frame_line: str = "Frame {n}, 0,,,,,Raw Sum=,,0"):
    lines = [h.format(rows=rows, cols=cols) for h in HEADER]
    row = ",".join(["0"] * cols)
    for n in range(1, frames + 1):
        lines.append(frame_line.format(n=n))
        lines += [row] * rows
    lines.append("@@")
    return "\n".join(lines) + "\n"


def run(path: Path) -> dict:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "-m", "haptic.cli", "tekscan", "inspect", str(path)],
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    err = res.stderr.strip().splitlines()
    return {
        "bytes": path.stat().st_size,
        "exit": res.returncode,
        "wall_s": round(wall, 2),
        "cpu_s": round(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime, 2),
        # ru_maxrss of children is the largest so far; the cases run largest-last
        "peak_rss_mb": round(after.ru_maxrss / 1024, 1),
        "stderr_lines": len(err),
        "error": err[-1][:120] if err else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--digits", type=int, default=40_000)
    ap.add_argument("--mbytes", type=float, default=10.0)
    a = ap.parse_args()
    long = "1" * a.digits + "x"
    base = export(3, 3, 2)
    places = {
        "seconds_per_frame": ("SECONDS_PER_FRAME 0.01", f"SECONDS_PER_FRAME {long}"),
        "spacing": ("ROW_SPACING 0.127", f"ROW_SPACING {long}"),
        "elapsed": ("Frame 1, 0,", f"Frame 1, {long},"),
        "raw_sum": ("Raw Sum=,,0\n0,0,0", f"Raw Sum=,,{long}\n0,0,0"),
        "frame_number": ("Frame 2,", f"Frame {long},"),
        "cell": ("\n0,0,0", f"\n{long},0,0"),
    }
    target = int(a.mbytes * 1e6)
    out: dict = {"digits": a.digits, "mbytes": a.mbytes, "cases": {}}
    with tempfile.TemporaryDirectory() as tmp:
        cases = {}
        for name, (old, new) in places.items():
            cases[f"long_number_{name}"] = base.replace(old, new, 1)
        cases["header_rows_2000_cols_2000"] = export(2, 2, 1).replace(
            "ROWS 2\nCOLS 2", "ROWS 2000\nCOLS 2000"
        )
        big_frame = len(export(256, 1024, 1))
        cases["frames_256x1024"] = export(256, 1024, max(1, target // big_frame))
        tiny = len(export(1, 1, 1000)) / 1000
        cases["frames_1x1"] = export(1, 1, int(target / tiny))
        for name, text in cases.items():
            p = Path(tmp) / f"{name}.csv"
            p.write_text(text)
            out["cases"][name] = run(p)
            p.unlink()
    out["cpus"] = os.cpu_count()
    out["load_1min"] = os.getloadavg()[0]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

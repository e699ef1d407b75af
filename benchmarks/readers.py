"""Reader throughput: Tekscan ASCII frames parsed, ADC and Tekscan-bridge frames decoded per second.

Each figure comes with a baseline measured in the same run on the same input:

* ``ascii``: :func:`haptic.drivers.tekscan_ascii.iter_frames` over the shared I-Scan
  fixture (``../shared/fixtures/tekscan/iscan_test.csv``, 28 x 28, 309 frames) when present,
  else a generated export; ``ascii_generated_28x50`` always over a generated 28 x 50 raw
  export (the 6077's size). Baseline: a naive pure-Python reader (``float()`` per cell) of
  the same file, which checks nothing.
* ``adc``: ``haptic.drivers.adc_protocol.FrameDecoder().feed`` over a stream of
  ``encode_frame`` packets (2 channels) fed in 4 KiB chunks, as a serial port delivers
  them; baseline: ``struct.unpack_from`` over the same, perfectly aligned packets (no sync
  search, no CRC).
* ``bridge``: ``BridgeDecoder().feed`` + ``parse_frame`` over 28 x 50 FRAME messages in
  64 KiB chunks; baseline: ``np.frombuffer`` slicing of the same aligned messages.

Benchmark and baseline alternate ``--repeats`` times; each rate is the median, and each
ratio the median of the paired ratios (load swings on a shared machine hit both alike).
Prints ONE JSON object.

    python benchmarks/readers.py [--repeats 9] [--frames 2000]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from haptic.drivers import tekscan_bridge as tb
from haptic.drivers.tekscan_ascii import iter_frames

FIXTURE = (
    Path(__file__).resolve().parents[1].parent
    / "shared"
    / "fixtures"
    / "tekscan"
    / "iscan_test.csv"
)


def _paired(fn, baseline, repeats: int) -> tuple[float, float, float, int]:
    """Alternate the two (A, B, A, B...) so load swings hit both; medians and paired ratio."""
    rates, bases, ratios, n = [], [], [], 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        n = fn()
        a = n / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        m = baseline()
        b = m / (time.perf_counter() - t0)
        if m != n:
            raise RuntimeError(f"benchmark and baseline disagree: {n} vs {m} frames")
        rates.append(a)
        bases.append(b)
        ratios.append(a / b)
    return statistics.median(rates), statistics.median(bases), statistics.median(ratios), n


def _generated_export(path: Path, frames: int, rows: int = 28, cols: int = 50) -> None:
    rng = np.random.default_rng(0)
    lines = [
        "DATA_TYPE MOVIE",
        "SENSOR_TYPE 6077",
        f"ROWS {rows}",
        f"COLS {cols}",
        "ROW_SPACING 0.1 centimeters",
        "COL_SPACING 0.1 centimeters",
        "SECONDS_PER_FRAME 0.01",
        "START_FRAME 1",
        f"END_FRAME {frames}",
        "UNITS raw",
        "ASCII_DATA @@",
        "",
    ]
    for n in range(1, frames + 1):
        cells = rng.integers(0, 256, size=(rows, cols))
        lines.append(
            f"Frame {n}, {(n - 1) * 0.01:.2f},, 12/2/2019 6:21:52.34PM,,,Raw Sum=,,{int(cells.sum())}"
        )
        lines += [",".join(map(str, r)) for r in cells]
        lines.append("")
    lines.append("@@")
    path.write_text("\n".join(lines) + "\n")


def _naive_ascii(path: Path) -> int:
    frames = 0
    in_data = False
    with open(path) as fh:
        for line in fh:
            line = line.strip()
            if line.startswith("ASCII_DATA"):
                in_data = True
            elif in_data and line.startswith("Frame"):
                frames += 1
            elif in_data and line and line != "@@":
                [0.0 if c == "B" else float(c) for c in line.split(",")]
    return frames


def bench_ascii(repeats: int, frames: int, path: Path | None) -> dict:
    """The fixture when ``path`` is given, else a generated 28 x 50 raw export (the 6077's size)."""
    tmp = None
    if path is not None:
        source = f"shared fixture {path.name}"
    else:
        tmp = tempfile.TemporaryDirectory()
        path = Path(tmp.name) / "generated.csv"
        _generated_export(path, frames)
        source = f"generated raw export, 28x50, {frames} frames"
    try:
        rate, naive, ratio, n = _paired(
            lambda: sum(1 for _ in iter_frames(path)), lambda: _naive_ascii(path), repeats
        )
    finally:
        if tmp is not None:
            tmp.cleanup()
    return {
        "source": source,
        "frames": n,
        "frames_per_s": round(rate),
        "naive_python_frames_per_s": round(naive),
        "ratio_vs_naive": round(ratio, 2),
    }


def bench_adc(repeats: int, frames: int) -> dict:
    try:
        from haptic.drivers.adc_protocol import DATA_HEAD, HEADER_SIZE, FrameDecoder, encode_frame
    except ImportError as exc:  # engineer B's module missing: report, do not fail the Tekscan part
        return {"skipped": f"haptic.drivers.adc_protocol not importable: {exc}"}
    n = frames * 10
    packets = [encode_frame(i, i * 1000, (512 + i % 100, 3000 - i % 50)) for i in range(n)]
    stream = b"".join(packets)
    chunks = [stream[i : i + 4096] for i in range(0, len(stream), 4096)]

    def decode() -> int:
        d = FrameDecoder()
        return sum(len(d.feed(c)) for c in chunks)

    size = len(packets[0])
    fmt = struct.Struct("<" + DATA_HEAD.format.lstrip("<") + "2H")

    def aligned() -> int:
        count = 0
        for off in range(0, len(stream), size):
            fmt.unpack_from(stream, off + HEADER_SIZE)
            count += 1
        return count

    rate, base, ratio, _ = _paired(decode, aligned, repeats)
    return {
        "frames": n,
        "channels": 2,
        "packet_bytes": size,
        "frames_per_s": round(rate),
        "aligned_unpack_frames_per_s": round(base),
        "ratio_vs_aligned": round(ratio, 2),
    }


def bench_bridge(repeats: int, frames: int) -> dict:
    rng = np.random.default_rng(1)
    msgs = [
        tb.encode_frame(i, i * 10_000, rng.integers(0, 256, (28, 50), dtype=np.uint8))
        for i in range(frames)
    ]
    stream = b"".join(msgs)
    chunks = [stream[i : i + 65536] for i in range(0, len(stream), 65536)]

    def decode() -> int:
        d = tb.BridgeDecoder()
        d.frame_payload = tb.FRAME_HEAD.size + 28 * 50
        count = 0
        for c in chunks:
            for m in d.feed(c):
                tb.parse_frame(m.payload)
                count += 1
        return count

    size = len(msgs[0])

    def aligned() -> int:
        count = 0
        for off in range(0, len(stream), size):
            np.frombuffer(
                stream, dtype=np.uint8, count=28 * 50, offset=off + tb.HEADER_SIZE + 4
            ).reshape(28, 50)
            count += 1
        return count

    rate, base, ratio, _ = _paired(decode, aligned, repeats)
    return {
        "frames": frames,
        "message_bytes": size,
        "frames_per_s": round(rate),
        "aligned_frombuffer_frames_per_s": round(base),
        "ratio_vs_aligned": round(ratio, 2),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--frames", type=int, default=2000)
    args = ap.parse_args()
    out = {
        "benchmark": "readers",
        "machine": {
            "platform": platform.platform(),
            "python": sys.version.split()[0],
            "numpy": np.__version__,
            "cpus": os.cpu_count(),
        },
        "repeats": args.repeats,
        "ascii": bench_ascii(args.repeats, args.frames, FIXTURE if FIXTURE.is_file() else None),
        "ascii_generated_28x50": bench_ascii(args.repeats, args.frames, None),
        "adc": bench_adc(args.repeats, args.frames),
        "bridge": bench_bridge(args.repeats, args.frames),
    }
    sys.stdout.write(json.dumps(out) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

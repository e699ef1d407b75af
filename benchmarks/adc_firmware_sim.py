"""What the simulator shows about the ADC firmware, on simulated time; prints one JSON object.

    python benchmarks/adc_firmware_sim.py [--seconds 3]

Runs firmware_notes/adc_firmware/build/adc_firmware.elf in simavr (make -C
firmware_notes/adc_firmware first) against the unchanged host driver and reads the
harness's byte trace (simavr cycle counts, 16 MHz), so a loaded host does not distort it:
  * achieved vs requested rate at 1, 200 and 1000 Hz: frames sent per second of board time,
    and sequence numbers spent (ticks) per second;
  * the longest START -> first DATA byte time over repeated STARTs at 200 Hz and 1 Hz;
  * a host that stops reading for a while: does the firmware's own output lose its sequence?
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from haptic.drivers import adc_protocol as proto  # noqa: E402
from haptic.drivers.potentiometer import PotentiometerBoard  # noqa: E402
from haptic.virtual import adc_firmware  # noqa: E402

F_CPU = 16e6
START = bytes.fromhex("a55a02006d7b")


def _trace(path: Path) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    rx, tx = [], []
    for line in path.read_text().splitlines():
        cyc, d, b = line.split()
        (rx if d == "R" else tx).append((int(cyc), int(b, 16)))
    return rx, tx


def _start_latencies(rx, tx) -> list[float]:
    """Seconds (board time) from each START's last byte into the UART to the next DATA's first byte."""
    ends, window = [], b""
    for cyc, b in rx:
        window = (window + bytes((b,)))[-6:]
        if window == START:
            ends.append(cyc)
    data_starts = [
        tx[i][0]
        for i in range(len(tx) - 2)
        if tx[i][1] == 0xA5 and tx[i + 1][1] == 0x5A and tx[i + 2][1] == proto.MSG_DATA
    ]
    out = []
    for e in ends:
        nxt = next((c for c in data_starts if c > e), None)
        if nxt is not None:
            out.append((nxt - e) / F_CPU)
    return out


def run(rate_hz: float, seconds: float, starts: int = 1, pause_s: float = 0.0) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        trace = Path(tmp) / "trace"
        board = adc_firmware.FirmwareAdcBoard(None, trace=trace, initial_counts=(300, 700))
        board.start()
        try:
            with PotentiometerBoard(
                board.port, rate_hz=rate_hz, timeout_s=max(2.5, 2.5 / rate_hz)
            ) as adc:
                samples = []
                for _ in range(starts):
                    adc.start(rate_hz)
                    if pause_s:
                        time.sleep(pause_s)  # the host stops reading; the board keeps sending
                    end = time.monotonic() + seconds
                    while time.monotonic() < end:
                        samples += adc.read_available()
                        time.sleep(0.01)
                    adc.stop()
                stats = adc.stats
        finally:
            board.stop()
        rx, tx = _trace(trace)
    dec = proto.FrameDecoder()
    frames = dec.feed(bytes(b for _, b in tx))
    seqs = [f.seq for f in frames]
    t_us = [f.t_device_us for f in frames]
    gaps = sum((b - a) % 65536 - 1 for a, b in zip(seqs, seqs[1:], strict=False))
    span_s = (t_us[-1] - t_us[0]) / 1e6 if len(t_us) > 1 else 0.0
    out = {
        "requested_hz": rate_hz,
        "board_frames_sent": len(frames),
        "board_seq_gaps": gaps,
        "sent_hz": round((len(frames) - 1) / span_s, 3) if span_s and starts == 1 else None,
        "ticks_hz": round((seqs[-1] - seqs[0]) / span_s, 3) if span_s and starts == 1 else None,
        "start_to_first_data_s": [round(x, 6) for x in _start_latencies(rx, tx)],
        "host_frames": len(samples),
        "host_dropped": stats.dropped,
        "host_crc_errors": stats.crc_errors,
        "host_garbage_bytes": stats.garbage_bytes,
        "sim": board.sim_stats,
    }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    adc_firmware.build()
    result = {
        "rates": [
            run(r, args.seconds if r > 1 else max(args.seconds, 5.0)) for r in (1.0, 200.0, 1000.0)
        ],
        "starts_200hz": run(200.0, 0.2, starts=10),
        "starts_1hz": run(1.0, 1.2, starts=4),
        "host_stops_reading": run(200.0, 0.5, pause_s=4.0),
        # long enough at the line's full rate to overflow the pty, as a full USB bridge would
        "host_stops_reading_long": run(1000.0, 0.5, pause_s=12.0),
        "load": os.getloadavg(),
    }
    for key in ("starts_200hz", "starts_1hz"):
        lat = result[key]["start_to_first_data_s"]
        result[key]["max_start_to_first_data_s"] = max(lat) if lat else None
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())

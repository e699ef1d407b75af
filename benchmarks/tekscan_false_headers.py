"""Tekscan bridge decoder: what false FRAME headers before the HELLO cost, counted in bytes
checksummed (CRC-32), not timed.

Prints ONE JSON object: for a stream of MiB of headers that each announce the largest FRAME
(1 MiB + 4) followed by a HELLO, fed in 64 KiB reads, the bytes checksummed and whether the
HELLO was found, for the bare decoder (FRAME lengths taken at their word) and for the
decoder as the client sets it up before the HELLO (no FRAME header taken). The bare
decoder's count is capped at --cap bytes (it would go on for a long time).

    python benchmarks/tekscan_false_headers.py --mib 2
"""

from __future__ import annotations

import argparse
import json
import time
import zlib

from haptic.drivers import tekscan_bridge as tb


def run(mib: int, cap: float, frame_payload: int | None) -> dict:
    head = tb.HEADER.pack(tb.MAGIC, 1, tb.MSG_FRAME, tb.MAX_PAYLOAD[tb.MSG_FRAME], 0, 0)
    stream = head * ((mib << 20) // len(head)) + tb.encode_hello(
        tb.BridgeHello(28, 50, 100.0, "6077", "bench")
    )
    checksummed = 0
    crc32 = zlib.crc32

    def counting(data, *a):
        nonlocal checksummed
        checksummed += len(data)
        return crc32(data, *a)

    dec = tb.BridgeDecoder()
    dec.frame_payload = frame_payload
    found = False
    t0 = time.perf_counter()
    tb.zlib.crc32 = counting
    try:
        for i in range(0, len(stream), 65536):
            found |= any(m.type == tb.MSG_HELLO for m in dec.feed(stream[i : i + 65536]))
            if checksummed > cap:
                break
    finally:
        tb.zlib.crc32 = crc32
    return {
        "stream_bytes": len(stream),
        "bytes_checksummed": checksummed,
        "capped": checksummed > cap,
        "hello_found": found,
        "wall_s": round(time.perf_counter() - t0, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mib", type=int, default=2)
    ap.add_argument("--cap", type=float, default=5e10)
    a = ap.parse_args()
    print(
        json.dumps(
            {
                "bare_decoder": run(a.mib, a.cap, None),
                "client_before_hello": run(a.mib, a.cap, 0),
            }
        )
    )


if __name__ == "__main__":
    main()

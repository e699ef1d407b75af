"""Rates and gaps of a grasp's raw streams, from their own time stamps and counters."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

#: an interval this many times the median one counts as a gap
GAP_FACTOR = 3.0


@dataclass(frozen=True)
class StreamStats:
    name: str
    samples: int
    span_s: float | None
    rate_hz: float | None  #: 1 / the median interval (robust to a few gaps)
    max_gap_s: float | None
    gaps: int  #: intervals over GAP_FACTOR x the median
    seq_missing: int | None  #: counter values skipped (None: the stream has no counter)

    def to_dict(self) -> dict:
        return asdict(self)


def stream_stats(name: str, t_s: np.ndarray, seq: np.ndarray | None = None) -> StreamStats:
    t = np.asarray(t_s, dtype=np.float64)
    missing = None
    if seq is not None and len(seq) > 1:
        d = np.diff(np.asarray(seq, dtype=np.int64))
        missing = int(np.sum(d[d > 1] - 1))
    if t.size < 2:
        return StreamStats(name, int(t.size), None, None, None, 0, missing)
    dt = np.diff(t)
    med = float(np.median(dt))
    gaps = int(np.sum(dt > GAP_FACTOR * med)) if med > 0 else 0
    return StreamStats(
        name,
        int(t.size),
        float(t[-1] - t[0]),
        1.0 / med if med > 0 else None,
        float(dt.max()),
        gaps,
        missing,
    )


def thin(n: int, limit: int) -> slice:
    """Every k-th sample so that at most ``limit`` are drawn (the stats use all of them)."""
    return slice(None, None, max(1, -(-n // limit)))

"""Prefixes of a squeeze: how many resampled steps a share of the window holds, and a grasp's
arrays as they stood then (each row held at its last recorded step).

Pure array arithmetic, shared by training on prefixes (:mod:`.train`) and scoring them
(:mod:`.anytime`) without either importing the other.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ModelError

#: the squeeze fractions the anytime curve reports
FRACTIONS = tuple(round(0.1 * i, 1) for i in range(1, 11))


def prefix_steps(fraction: float, steps: int) -> int:
    """How many of ``steps`` resampled steps lie within ``fraction`` of the window."""
    if not 0.0 <= fraction <= 1.0:
        raise ModelError(f"a squeeze fraction is between 0 and 1, got {fraction}")
    return int(math.floor(fraction * (steps - 1) + 1e-9)) + 1


def steps_fraction(k: int, steps: int) -> float:
    """The share of the window the first ``k`` of ``steps`` steps cover."""
    return (k - 1) / (steps - 1)


def hold_pad(raw: np.ndarray, k: int | np.ndarray) -> np.ndarray:
    """``raw`` (n, steps, ...) with each row's steps from its ``k`` on replaced by its
    step ``k - 1`` (``k`` one number or one per row)."""
    raw = np.asarray(raw)
    steps = raw.shape[1]
    kk = np.broadcast_to(np.asarray(k), (raw.shape[0],))
    idx = np.minimum(np.arange(steps)[None, :], kk[:, None] - 1)  # (n, steps)
    return np.take_along_axis(raw, idx.reshape(*idx.shape, *([1] * (raw.ndim - 2))), 1)

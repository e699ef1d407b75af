"""Resampling lives in :mod:`haptic.signal` (below both acquisition and dataset); these
names stay importable from here for existing code."""

from ..signal import (  # noqa: F401
    METHOD,
    WINDOW_NAME,
    Resampled,
    resample_grasp,
    resample_streams,
    squeeze_window,
)

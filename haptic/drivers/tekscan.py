"""What every Tekscan source shares: the :class:`Frame` type and sensel-health helpers.

Two sources yield frames: ASCII movie exports (:mod:`haptic.drivers.tekscan_ascii`) and
live frames from the bridge on the sensor's Windows PC (:mod:`haptic.drivers.tekscan_bridge`).
Both produce the same :class:`Frame`, so everything downstream (recorder, dataset, checks)
reads one type whatever the source.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ..grasp import TACTILE_FRAME_SHAPE

#: the Tekscan 6077 on the fixed finger (the paper's sensor)
SENSOR_6077_ROWS, SENSOR_6077_COLS = TACTILE_FRAME_SHAPE
#: raw sensel values are 8-bit; 255 is the electronics' ceiling (a saturated sensel)
RAW_SATURATED = 255


@dataclass(frozen=True)
class Frame:
    """One tactile image.

    ``index`` is the source's own frame counter (the export's frame number, the bridge's
    sequence number); ``t_s`` the source's clock in seconds. ``cells`` is (rows, cols)
    float64 in the source's units (raw counts for live frames); ``mask`` is (rows, cols)
    bool, True where the cell is inside the sensor map (``B`` cells of an export are False
    and their ``cells`` value is 0, never to be read as a measurement).
    """

    index: int
    t_s: float
    cells: np.ndarray
    mask: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return self.cells.shape  # type: ignore[return-value]

    @property
    def total(self) -> float:
        """Sum of the cells inside the sensor map, in the source's units."""
        return float(self.cells[self.mask].sum())


def stuck_sensels(frames: Iterable[Frame], value: float) -> np.ndarray:
    """(rows, cols) bool: sensels inside the map that read exactly ``value`` in every frame.

    ``stuck_sensels(frames, RAW_SATURATED)`` finds saturated sensels and
    ``stuck_sensels(frames, 0)`` candidates for dead ones. Judge "dead" only over frames
    where something presses on the sensor, otherwise every healthy sensel reads 0 too
    (see :func:`dead_sensels`).
    """
    stuck: np.ndarray | None = None
    for f in frames:
        here = (f.cells == value) & f.mask
        stuck = here if stuck is None else (stuck & here)
    if stuck is None:
        raise ValueError("stuck_sensels needs at least one frame")
    return stuck


def dead_sensels(frames: Iterable[Frame], *, loaded_fraction: float = 0.05) -> np.ndarray:
    """(rows, cols) bool: sensels that read 0 in every frame where the sensor is loaded.

    A frame counts as loaded when more than ``loaded_fraction`` of its in-map sensels read
    above 0; a sensel that stays at 0 through all such frames while its neighbours see
    pressure is likely dead (a broken trace). With no loaded frame nothing can be judged and
    the result is all False.
    """
    dead: np.ndarray | None = None
    shape: tuple[int, int] | None = None
    for f in frames:
        shape = f.shape
        inside = int(f.mask.sum())
        if inside == 0 or np.count_nonzero((f.cells > 0) & f.mask) <= loaded_fraction * inside:
            continue
        here = (f.cells == 0) & f.mask
        dead = here if dead is None else (dead & here)
    if dead is None:
        if shape is None:
            raise ValueError("dead_sensels needs at least one frame")
        return np.zeros(shape, dtype=bool)
    return dead

"""``haptic export``: a dataset in another tool's layout.

``lhf``: the layout of the published LSTM-Haptic-Fusion dataset, so the paper's notebooks and
MATLAB fusion script read our recordings as they read the published ones::

    Kinesthetic-Data/<object>_/<object>_<n>.mat   datos2  (4, 41) float64 degrees,
                                                   rows theta_2l, theta_2r, theta_al, theta_ar
    Tactile_Data_Norm/<object>_/<object>_<n>.mat  frames2 (50, 28, 21) float64, raw / 255

The exact inverse of :mod:`.importers.lhf` (``frames2[c, r, t] = cells[t, r, c] / 255``,
``datos2 = kinesthetic.T``), so ``haptic import lhf`` of an export gives back the same arrays
for tactile data in whole raw units (all imported and Tekscan-recorded data; a fractional
value, from resampling, comes back rounded, as the published 8-bit data would).
The grasp number ``n`` is the one the grasp was imported with where it has one, else its
place (1, 2, ...) among its object's grasps in file-name order.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DatasetError
from .importers.lhf import KINESTHETIC_DIR, KINESTHETIC_VAR, TACTILE_DIR, TACTILE_VAR
from .store import DatasetStore

#: parquet: :mod:`.parquet` (one row per grasp and a dataset card)
FORMATS = ("lhf", "parquet")
_SAFE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass
class ExportResult:
    dest: str
    grasps: int = 0
    kinesthetic_files: int = 0
    tactile_files: int = 0
    objects: dict[str, int] = field(default_factory=dict)
    renumbered: int = 0  #: grasps without (or with a clashing) imported grasp number
    #: grasp files left out because their squeeze was stopped early: the published layout
    #: has 41 steps per grasp, and the paper's code would read their NaN steps as data
    stopped: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "dest": self.dest,
            "grasps": self.grasps,
            "kinesthetic_files": self.kinesthetic_files,
            "tactile_files": self.tactile_files,
            "objects": dict(sorted(self.objects.items())),
            "renumbered": self.renumbered,
            "stopped_early_left_out": list(self.stopped),
        }


def datos2_of(kinesthetic: np.ndarray) -> np.ndarray:
    """(41, 4) degrees -> (4, 41) float64 (the importer's ``kinesthetic_from_mat`` inverted).

    Each float32 angle becomes the double of its shortest decimal (32.279998779 -> 32.28), as
    MATLAB would print it; the import maps it to the same float32 again. (A dataset keeps
    float32, so a published double comes back to float32 precision, not to its last bit.)
    """
    k = np.asarray(kinesthetic)
    if k.dtype == np.float32:
        return k.T.astype(str).astype(np.float64)  # numpy prints the shortest round-trip decimal
    return np.asarray(k, dtype=np.float64).T.copy()


def frames2_of(tactile: np.ndarray) -> np.ndarray:
    """(21, 28, 50) raw -> (50, 28, 21) float64 in 0..1: frames2[c, r, t] = cells[t, r, c] / 255."""
    return np.transpose(np.asarray(tactile, dtype=np.float64), (2, 1, 0)) / 255.0


def _numbers(grasps: list, result: ExportResult) -> list[int]:
    """Each grasp's number among its object's: the imported one where unique, else the next free."""
    taken: dict[str, set[int]] = {}
    out: list[int | None] = []
    for g in grasps:
        n = (g.provenance or {}).get("grasp_number")
        # ASCII digits only: "²".isdigit() is True, and int("²") raises
        n = (
            int(n)
            if (isinstance(n, (int, np.integer)) and not isinstance(n, bool))
            or (isinstance(n, str) and n.isascii() and n.isdigit() and len(n) <= 9)
            else None
        )
        if n is not None and n >= 1 and n not in taken.setdefault(g.label, set()):
            taken[g.label].add(n)
            out.append(n)
        else:
            out.append(None)
    for i, g in enumerate(grasps):
        if out[i] is None:
            n = 1
            while n in taken.setdefault(g.label, set()):
                n += 1
            taken[g.label].add(n)
            out[i] = n
            result.renumbered += 1
    return [int(n) for n in out]


def check_dest(store: DatasetStore, dest: str | os.PathLike) -> Path:
    """The export folder: outside the dataset, new or empty (an export never overwrites)."""
    out = Path(dest)
    if out.resolve() == store.path.resolve() or store.path.resolve() in out.resolve().parents:
        raise DatasetError(
            f"{dest}: the export cannot go inside the dataset it exports",
            hint="write it next to the dataset",
        )
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DatasetError(
            f"{dest} exists and is not empty",
            hint="export into a new folder (an export never overwrites)",
        )
    return out


def export_lhf(
    src: str | os.PathLike,
    dest: str | os.PathLike,
    *,
    progress: Callable[[int, int, str], None] | None = None,
) -> ExportResult:
    import scipy.io

    store = DatasetStore(src, create=False)
    paths = store.grasp_paths()
    if not paths:
        raise DatasetError(f"dataset {src} holds no grasp files")
    out = check_dest(store, dest)
    grasps, stopped = [], []
    for i, p in enumerate(paths):
        g = store.read(p, raw=False)
        if g.early_stop is not None:
            stopped.append(p.name)
            continue
        if not _SAFE.match(g.label) or g.label.endswith("_"):
            raise DatasetError(
                f"{p.name}: object name {g.label!r} cannot be a folder of the "
                "published layout (letters, digits, _ . - only, not ending in _)"
            )
        grasps.append(g)
        if progress:
            progress(i, 2 * len(paths), f"reading {p.name}")
    result = ExportResult(dest=str(out), stopped=stopped)
    numbers = _numbers(grasps, result)
    try:
        for i, (g, n) in enumerate(zip(grasps, numbers, strict=True)):
            if progress:
                progress(len(paths) + i, 2 * len(paths), f"{g.label}_{n}.mat")
            folder = f"{g.label}_"
            wrote = False
            for sub, var, arr, conv in (
                (KINESTHETIC_DIR, KINESTHETIC_VAR, g.kinesthetic, datos2_of),
                (TACTILE_DIR, TACTILE_VAR, g.tactile, frames2_of),
            ):
                if arr is None:
                    continue
                d = out / sub / folder
                d.mkdir(parents=True, exist_ok=True)
                # MATLAB 5 format, as the published files: scipy and MATLAB both read it
                scipy.io.savemat(
                    d / f"{g.label}_{n}.mat",
                    {var: conv(arr)},
                    format="5",
                    do_compression=False,
                    oned_as="column",
                )
                wrote = True
                if var == KINESTHETIC_VAR:
                    result.kinesthetic_files += 1
                else:
                    result.tactile_files += 1
            if wrote:
                result.grasps += 1
                result.objects[g.label] = result.objects.get(g.label, 0) + 1
    except OSError as exc:
        raise DatasetError(
            f"cannot write the export into {out}: {exc.strerror or exc}",
            hint="check free space and permissions",
        ) from None
    if progress:
        progress(2 * len(paths), 2 * len(paths), "")
    return result

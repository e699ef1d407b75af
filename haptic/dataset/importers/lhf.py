"""Import the published LSTM-Haptic-Fusion dataset (one MATLAB .mat file per grasp).

Layout (see the dataset's README): ``Kinesthetic-Data/<object>_/<object>_<n>.mat`` with
``datos2`` (4, 41) degrees, rows theta_2l, theta_2r, theta_al, theta_ar; and
``Tactile_Data_Norm/<object>_/<object>_<n>.mat`` with ``frames2`` (50, 28, 21), 0..1 =
raw 8-bit / 255. The same object folder and grasp number in both is one grasp.

Conversions: kinesthetic ``datos2.T`` as float32 degrees (unchanged values); tactile
``cells[t, r, c] = frames2[c, r, t] * 255`` (time first, 28 rows x 50 columns, raw units).
``Kinesthetic-Data_Norm`` repeats the kinesthetic grasps scaled to 0..1; it is not imported
(the raw degrees are kept), only counted in the report.
"""

from __future__ import annotations

import logging
import math
import os
import re
import uuid as uuidlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ... import __version__
from ...errors import DatasetError
from ...grasp import Grasp
from ..store import DatasetStore
from .staging import staged_import

DATASET_NAME = "lstm-haptic-fusion"
KINESTHETIC_DIR = "Kinesthetic-Data"
KINESTHETIC_NORM_DIR = "Kinesthetic-Data_Norm"
TACTILE_DIR = "Tactile_Data_Norm"
KINESTHETIC_VAR = "datos2"
TACTILE_VAR = "frames2"
KINESTHETIC_MAT_SHAPE = (4, 41)
TACTILE_MAT_SHAPE = (50, 28, 21)
#: what a variable's element may inflate to beyond its numbers (name, dimensions, flags)
HEAD_ROOM_BYTES = 64 * 2**10
#: deterministic ids, so that importing twice gives the same grasp ids
_NAMESPACE = uuidlib.uuid5(uuidlib.NAMESPACE_URL, "https://github.com/fpastorm/LSTM-Haptic-Fusion")
_NUMBERED = re.compile(r"^(?P<stem>.+?)_?(?P<n>\d+)\.mat$", re.IGNORECASE)


log = logging.getLogger(__name__)


@dataclass
class Skipped:
    path: str  #: relative to the source directory
    reason: str


@dataclass
class ImportReport:
    source: str
    dest: str
    imported: int = 0
    with_tactile: int = 0
    kinesthetic_only: int = 0
    tactile_only: int = 0
    already_present: int = 0
    objects: dict[str, int] = field(default_factory=dict)  #: label -> grasps imported
    skipped: list[Skipped] = field(default_factory=list)
    empty_folders: list[str] = field(default_factory=list)
    not_imported_dirs: dict[str, int] = field(default_factory=dict)  #: e.g. the _Norm copy

    def to_dict(self) -> dict:
        return {
            "source": self.source,
            "dest": self.dest,
            "imported": self.imported,
            "with_tactile": self.with_tactile,
            "kinesthetic_only": self.kinesthetic_only,
            "tactile_only": self.tactile_only,
            "already_present": self.already_present,
            "objects": dict(sorted(self.objects.items())),
            "skipped": [{"path": s.path, "reason": s.reason} for s in self.skipped],
            "empty_folders": self.empty_folders,
            "not_imported_dirs": self.not_imported_dirs,
        }


def normalise_label(folder: str) -> str:
    """``sponge_tube_`` -> ``sponge_tube`` (the published spelling is kept otherwise)."""
    return folder.rstrip("_")


def grasp_uuid(label: str, number: int) -> str:
    return str(uuidlib.uuid5(_NAMESPACE, f"{label}/{number}"))


def tactile_from_mat(frames2: np.ndarray) -> np.ndarray:
    """(50, 28, 21) 0..1 -> (21, 28, 50) raw 0..255 float32: cells[t, r, c] = frames2[c, r, t]."""
    return np.rint(np.transpose(np.asarray(frames2, dtype=np.float64), (2, 1, 0)) * 255.0).astype(
        np.float32
    )


def kinesthetic_from_mat(datos2: np.ndarray) -> np.ndarray:
    """(4, 41) degrees -> (41, 4) float32, channels theta_2l, theta_2r, theta_al, theta_ar."""
    return np.asarray(datos2, dtype=np.float64).T.astype(np.float32)


def _scan(
    root: Path,
    sub: str,
    report: ImportReport,
    objects: set[str] | None,
) -> dict[str, dict[int, Path]]:
    """object folder -> grasp number -> file; everything else goes to ``report.skipped``."""
    out: dict[str, dict[int, Path]] = {}
    base = root / sub
    if not base.is_dir():
        return out
    for entry in sorted(base.iterdir()):
        rel = entry.relative_to(root).as_posix()
        if not entry.is_dir():
            report.skipped.append(Skipped(rel, "not a grasp (not in an object folder)"))
            continue
        label = normalise_label(entry.name)
        if objects is not None and label not in objects:
            continue
        grasps: dict[int, Path] = {}
        for f in sorted(entry.iterdir()):
            frel = f.relative_to(root).as_posix()
            m = _NUMBERED.match(f.name)
            if not f.is_file() or m is None:
                report.skipped.append(Skipped(frel, "not a grasp file (<object>_<n>.mat)"))
                continue
            if normalise_label(m.group("stem")) != label:
                report.skipped.append(
                    Skipped(frel, f"file name does not match its folder {entry.name}")
                )
                continue
            grasps[int(m.group("n"))] = f
        if grasps:
            out[entry.name] = grasps
        else:
            report.empty_folders.append(rel)
    return out


def _declared_problem(path: Path, var: str, shape: tuple[int, ...]) -> str | None:
    """Why the file cannot hold ``var`` of ``shape``, from what it declares: its size, its
    format, the variable's dimensions and how far its data inflates (counted in bounded
    steps), all before any of it is decompressed into memory."""
    import scipy.io

    from .matfile import (
        MAX_MAT_FILE_BYTES,
        NUMERIC_CLASSES,
        MatError,
        declared_variable,
        mat_version,
    )

    try:
        size = path.stat().st_size
        if size > MAX_MAT_FILE_BYTES:
            return f"the file holds {size} bytes, more than a grasp's .mat ({MAX_MAT_FILE_BYTES})"
        with open(path, "rb") as fh:
            version = mat_version(fh.read(520))
        if version == "7.3":
            return "a MATLAB v7.3 (HDF5) file, not read: save it with -v7 like the published files"
        # a numeric array of ``shape`` in double precision, complex at most, and its header
        budget = 2 * 8 * math.prod(shape) + HEAD_ROOM_BYTES
        if version == "5":
            d = declared_variable(path, var, budget)
            if d is None:
                return f"no variable {var!r}"
            # a char, cell or struct variable's dimensions are not its array's: the kind is
            # named once scipy has read it (within the budget) and the import stops there
            declared = d.shape if d.mclass in NUMERIC_CLASSES else shape
            inflated = d.inflated_bytes
        else:  # level 4 files are never compressed, so scipy's listing reads headers only
            found = [s for n, s, _ in scipy.io.whosmat(path) if n == var]
            if not found:
                return f"no variable {var!r}"
            declared, inflated = tuple(found[0]), 0
    except OSError as exc:
        return f"unreadable .mat file ({exc.strerror or exc})"
    except MatError as exc:
        return f"unreadable .mat file ({str(exc)[:80]})"
    except Exception as exc:  # scipy raises many kinds for a damaged .mat  # noqa: BLE001
        return f"unreadable .mat file ({type(exc).__name__}: {str(exc)[:80]})"
    if declared != shape:
        return f"{var} has shape {declared}, expected {shape}"
    if inflated > budget:
        return f"{var} inflates to more than {budget} bytes, more than a {shape} array holds"
    return None


def _load_var(path: Path, var: str, shape: tuple[int, ...], root: Path) -> np.ndarray | str:
    """The variable, or a reason why the file cannot be used."""
    import scipy.io

    reason = _declared_problem(path, var, shape)
    if reason is not None:
        return reason
    try:
        mat = scipy.io.loadmat(path, variable_names=[var])
    except Exception as exc:  # scipy raises many kinds for a damaged .mat  # noqa: BLE001
        return f"unreadable .mat file ({type(exc).__name__}: {str(exc)[:80]})"
    if var not in mat:
        return f"no variable {var!r}"
    a = np.asarray(mat[var])
    if a.shape != shape:
        return f"{var} has shape {a.shape}, expected {shape}"
    # a file of the right shape but the wrong kind is not a grasp to skip quietly: the
    # import stops and names it (nothing is imported)
    if a.dtype.kind not in "biuf" or a.dtype.names:
        raise DatasetError(
            f"{path}: {var} holds {_kind(a.dtype)} values, expected numbers",
            hint="the file is not from the published dataset; move it out and import again",
        )
    if not np.all(np.isfinite(a)):
        return f"{var} holds NaN or Inf"
    if var == TACTILE_VAR and (a.min() < 0 or a.max() > 1):
        raise DatasetError(
            f"{path}: {var} values span {a.min():g}..{a.max():g}, expected 0..1 (raw / 255)",
            hint="the file is not from the published Tactile_Data_Norm; "
            "move it out and import again",
        )
    return a


def _kind(dt: np.dtype) -> str:
    return {
        "U": "character",
        "S": "character",
        "O": "object",
        "c": "complex",
        "V": "structured",
    }.get(dt.kind, str(dt))


def import_lhf(
    src: str | os.PathLike,
    dest: str | os.PathLike,
    *,
    objects: list[str] | None = None,
    max_objects: int | None = None,
    progress: Callable[[int, int, str], None] | None = None,
) -> ImportReport:
    """Import the published dataset from ``src`` into the dataset directory ``dest``.

    ``objects`` limits the import to these labels, ``max_objects`` to the first n objects
    (sorted by name); both are for quick tests. Grasps already in ``dest`` are left alone.
    """
    root = Path(src)
    if not (root / KINESTHETIC_DIR).is_dir() and not (root / TACTILE_DIR).is_dir():
        raise DatasetError(
            f"{root} does not look like the LSTM-Haptic-Fusion dataset",
            hint=f"expected the folders {KINESTHETIC_DIR}/ and {TACTILE_DIR}/ inside it",
        )
    dest_path = Path(dest)
    existing = DatasetStore(dest_path, create=False) if dest_path.exists() else None
    with staged_import(dest_path, existing) as store:
        report = _import_into(root, store, existing, dest_path, objects, max_objects, progress)
    return report


def _import_into(
    root: Path,
    store: DatasetStore,
    existing: DatasetStore | None,
    dest: Path,
    objects: list[str] | None,
    max_objects: int | None,
    progress: Callable[[int, int, str], None] | None,
) -> ImportReport:
    report = ImportReport(source=str(root), dest=str(dest))
    wanted = set(objects) if objects else None
    kin = _scan(root, KINESTHETIC_DIR, report, wanted)
    tac = _scan(root, TACTILE_DIR, report, wanted)
    if (root / KINESTHETIC_NORM_DIR).is_dir():
        report.not_imported_dirs[KINESTHETIC_NORM_DIR] = sum(
            1 for _ in (root / KINESTHETIC_NORM_DIR).glob("*/*.mat")
        )
    folders = sorted(set(kin) | set(tac))
    if max_objects is not None:
        folders = folders[:max_objects]
    present = {p.name for p in existing.grasp_paths()} if existing is not None else set()
    todo = [
        (folder, n)
        for folder in folders
        for n in sorted(set(kin.get(folder, {})) | set(tac.get(folder, {})))
    ]
    for i, (folder, n) in enumerate(todo):
        label = normalise_label(folder)
        if progress:
            progress(i, len(todo), f"{label}/{n}")
        uid = grasp_uuid(label, n)
        kfile, tfile = kin.get(folder, {}).get(n), tac.get(folder, {}).get(n)
        files: dict[str, str] = {}
        k_arr = t_arr = None
        if kfile is not None:
            a = _load_var(kfile, KINESTHETIC_VAR, KINESTHETIC_MAT_SHAPE, root)
            if isinstance(a, str):
                report.skipped.append(Skipped(kfile.relative_to(root).as_posix(), a))
            else:
                k_arr = kinesthetic_from_mat(a)
                files["kinesthetic"] = kfile.relative_to(root).as_posix()
        if tfile is not None:
            a = _load_var(tfile, TACTILE_VAR, TACTILE_MAT_SHAPE, root)
            if isinstance(a, str):
                report.skipped.append(Skipped(tfile.relative_to(root).as_posix(), a))
            else:
                t_arr = tactile_from_mat(a)
                files["tactile"] = tfile.relative_to(root).as_posix()
        if k_arr is None and t_arr is None:
            continue
        grasp = Grasp(
            label=label,
            uuid=uid,
            source="imported",
            started_utc="",
            session_id=DATASET_NAME,
            kinesthetic=k_arr,
            tactile=t_arr,
            provenance={
                "dataset": DATASET_NAME,
                "reference": "Pastor et al., IEEE RA-L 6(1), 2021, doi:10.1109/LRA.2020.3038377",
                "object_folder": folder,
                "grasp_number": n,
                "group": f"{label}/{n}",
                "files": files,
                "source_dir": str(root.resolve()),
                "tactile_transform": "cells[t, r, c] = round(frames2[c, r, t] * 255)",
                "kinesthetic_transform": "datos2.T as float32 degrees",
            },
            software_version=__version__,
        )
        if store.path_for(grasp).name in present:
            report.already_present += 1
            continue
        store.write(grasp)
        report.imported += 1
        report.objects[label] = report.objects.get(label, 0) + 1
        if k_arr is not None and t_arr is not None:
            report.with_tactile += 1
        elif k_arr is not None:
            report.kinesthetic_only += 1
        else:
            report.tactile_only += 1
    if progress:
        progress(len(todo), len(todo), "")
    for s in report.skipped:
        log.info("skipped %s: %s", s.path, s.reason)
    return report

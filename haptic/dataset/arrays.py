"""The training arrays: every grasp of a dataset stacked, what the classifiers read.

Rows are sorted by grasp id, so a dataset directory and the file packed from it give the
same arrays and the same fingerprint.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DatasetError
from ..grasp import Grasp
from . import schema as S


@dataclass
class GraspArrays:
    grasp_ids: np.ndarray  #: (n,) str, the grasp uuids
    labels: np.ndarray  #: (n,) str object labels
    kinesthetic: np.ndarray  #: (n, 41, 4) float32 deg (zeros where absent)
    has_kinesthetic: np.ndarray  #: (n,) bool
    tactile: np.ndarray  #: (n, 21, 28, 50) float32 raw units 0..255 (zeros where absent)
    has_tactile: np.ndarray  #: (n,) bool
    sources: np.ndarray  #: (n,) str
    groups: np.ndarray  #: (n,) str: "object/grasp number" for imported grasps, else the uuid
    fingerprint: str  #: SHA-256 over ids, labels and arrays
    #: (n,) str recording session per grasp, "" where unknown (imported grasps, packed files);
    #: not part of the fingerprint: it groups grasps for splits, it is not data
    sessions: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.grasp_ids.shape[0])


def grasp_group(grasp: Grasp) -> str:
    return str(grasp.provenance.get("group") or grasp.uuid)


def grasp_session(grasp: Grasp) -> str:
    """The recording session, where one is known: an importer's dataset-wide session id names
    the source, not a sitting at the rig, so imported grasps have none."""
    if grasp.source == "imported":
        return ""
    return str(grasp.session_id or "")


def row_sha256(grasp_id: str, label: str, kinesthetic: np.ndarray | None,
               tactile: np.ndarray | None) -> str:
    """The hash of one row as packed: id, label and the float32 arrays (absent = no bytes)."""
    h = hashlib.sha256()
    for part in (grasp_id, label):
        b = part.encode("utf-8")
        h.update(len(b).to_bytes(4, "little") + b)
    for arr, shape in ((kinesthetic, S.KINESTHETIC_SHAPE), (tactile, S.TACTILE_SHAPE)):
        if arr is None:
            h.update(b"\x00")
        else:
            a = np.ascontiguousarray(arr, dtype="<f4").reshape(shape)
            h.update(b"\x01" + a.tobytes())
    return h.hexdigest()


def fingerprint_of(row_hashes: list[str] | np.ndarray) -> str:
    h = hashlib.sha256(b"haptic-arrays-v1")
    for r in row_hashes:
        h.update(bytes.fromhex(str(r)))
    return h.hexdigest()


def row_hashes(a: GraspArrays) -> list[str]:
    return [
        row_sha256(str(a.grasp_ids[i]), str(a.labels[i]),
                   a.kinesthetic[i] if a.has_kinesthetic[i] else None,
                   a.tactile[i] if a.has_tactile[i] else None)
        for i in range(len(a))
    ]


def arrays_from_grasps(grasps: list[Grasp]) -> GraspArrays:
    grasps = sorted(grasps, key=lambda g: g.uuid)
    n = len(grasps)
    kin = np.zeros((n, *S.KINESTHETIC_SHAPE), dtype=np.float32)
    tac = np.zeros((n, *S.TACTILE_SHAPE), dtype=np.float32)
    has_k = np.zeros(n, dtype=bool)
    has_t = np.zeros(n, dtype=bool)
    for i, g in enumerate(grasps):
        if g.kinesthetic is not None:
            kin[i] = g.kinesthetic
            has_k[i] = True
        if g.tactile is not None:
            tac[i] = g.tactile
            has_t[i] = True
    out = GraspArrays(
        grasp_ids=np.array([g.uuid for g in grasps], dtype=str),
        labels=np.array([g.label for g in grasps], dtype=str),
        kinesthetic=kin, has_kinesthetic=has_k, tactile=tac, has_tactile=has_t,
        sources=np.array([g.source for g in grasps], dtype=str),
        groups=np.array([grasp_group(g) for g in grasps], dtype=str),
        fingerprint="",
        sessions=np.array([grasp_session(g) for g in grasps], dtype=str),
    )
    out.fingerprint = fingerprint_of(row_hashes(out))
    return out


def is_packed(path: str | os.PathLike) -> bool:
    return Path(path).is_file()


def _strings(ds) -> np.ndarray:
    return np.array([x.decode("utf-8") if isinstance(x, bytes) else str(x) for x in ds[()]], dtype=str)


def load_packed(path: str | os.PathLike) -> GraspArrays:
    from .hdf5io import _str_attr, open_h5, schema_version_of

    with open_h5(path) as f:
        if _str_attr(f.attrs, S.ATTR_FORMAT) != S.FORMAT_PACKED:
            raise DatasetError(f"{path}: not a packed haptic dataset",
                               hint="give a dataset directory or a file made by 'haptic pack'")
        schema_version_of(f, str(path))
        try:
            out = GraspArrays(
                grasp_ids=_strings(f[S.PACKED_GRASP_IDS]),
                labels=_strings(f[S.PACKED_LABELS]),
                kinesthetic=f[S.PACKED_KINESTHETIC][()].astype(np.float32, copy=False),
                has_kinesthetic=f[S.PACKED_HAS_KINESTHETIC][()].astype(bool),
                tactile=f[S.PACKED_TACTILE][()].astype(np.float32, copy=False),
                has_tactile=f[S.PACKED_HAS_TACTILE][()].astype(bool),
                sources=_strings(f[S.PACKED_SOURCES]),
                groups=_strings(f[S.PACKED_GROUPS]),
                fingerprint=_str_attr(f.attrs, S.ATTR_FINGERPRINT),
            )
        except (KeyError, OSError, ValueError) as exc:
            raise DatasetError(f"{path}: packed dataset is damaged ({exc})",
                               hint="run 'haptic validate' on it, or pack it again") from None
    n = len(out.grasp_ids)
    if out.kinesthetic.shape != (n, *S.KINESTHETIC_SHAPE) or out.tactile.shape != (n, *S.TACTILE_SHAPE):
        raise DatasetError(f"{path}: packed arrays have shapes {out.kinesthetic.shape} and "
                           f"{out.tactile.shape} for {n} grasps")
    return out


def load_arrays(path: str | os.PathLike) -> GraspArrays:
    """The training arrays of a dataset directory or a packed file (fast: one read)."""
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"dataset {p} does not exist")
    if is_packed(p):
        return load_packed(p)
    from .hdf5io import read_grasp
    from .store import DatasetStore

    store = DatasetStore(p, create=False)
    paths = store.grasp_paths()
    if not paths:
        raise DatasetError(f"dataset {p} holds no grasp files")
    return arrays_from_grasps([read_grasp(q, raw=False) for q in paths])

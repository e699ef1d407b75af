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


def row_sha256(
    grasp_id: str, label: str, kinesthetic: np.ndarray | None, tactile: np.ndarray | None
) -> str:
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
        row_sha256(
            str(a.grasp_ids[i]),
            str(a.labels[i]),
            a.kinesthetic[i] if a.has_kinesthetic[i] else None,
            a.tactile[i] if a.has_tactile[i] else None,
        )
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
        kinesthetic=kin,
        has_kinesthetic=has_k,
        tactile=tac,
        has_tactile=has_t,
        sources=np.array([g.source for g in grasps], dtype=str),
        groups=np.array([grasp_group(g) for g in grasps], dtype=str),
        fingerprint="",
        sessions=np.array([grasp_session(g) for g in grasps], dtype=str),
    )
    out.fingerprint = fingerprint_of(row_hashes(out))
    return out


def is_packed(path: str | os.PathLike) -> bool:
    return Path(path).is_file()


def is_grasp_file(path: str | os.PathLike) -> bool:
    """True for a file that says it is one grasp (a packed file says otherwise), or whose
    kind cannot be told: then :func:`read_one_grasp` names what is wrong with it. The
    file's attributes are checked before one is read."""
    from .guarded import ProblemError
    from .hdf5io import _str_attr
    from .reader import attrs_problem, open_h5

    p = Path(path)
    if not p.is_file():
        return False
    with open_h5(p) as f:
        problem = attrs_problem(f, "/")
        if problem is not None:
            raise problem.error(str(p))
        try:
            return _str_attr(f.attrs, S.ATTR_FORMAT) == S.FORMAT_GRASP
        except ProblemError:
            return True


def read_one_grasp(path: str | os.PathLike) -> GraspArrays:
    """The arrays of a single grasp file, through the checked reader."""
    from .reader import read_grasp

    return arrays_from_grasps([read_grasp(path, raw=False, values=True)])


def load_packed(path: str | os.PathLike, *, verify: bool = True) -> GraspArrays:
    """The arrays of a packed file, checked from its metadata before reading and, with
    ``verify``, every row hashed while loading and compared with the manifest and the
    fingerprint (the rows are in memory anyway: 0.5 s per 1000 rows on the shared 2-core VM at load 22)."""
    from .guarded import H5_ERRORS, naming
    from .hdf5io import _str_attr
    from .reader import Problem, first_line, open_h5, packed_file_problems, strings

    where = str(path)
    with open_h5(path) as f, naming(where):
        n, problems = packed_file_problems(f)
        if problems:
            raise problems[0].error(where)
        try:
            out = GraspArrays(
                grasp_ids=np.array(strings(f[S.PACKED_GRASP_IDS]), dtype=str),
                labels=np.array(strings(f[S.PACKED_LABELS]), dtype=str),
                kinesthetic=f[S.PACKED_KINESTHETIC][()],
                has_kinesthetic=f[S.PACKED_HAS_KINESTHETIC][()].astype(bool),
                tactile=f[S.PACKED_TACTILE][()],
                has_tactile=f[S.PACKED_HAS_TACTILE][()].astype(bool),
                sources=np.array(strings(f[S.PACKED_SOURCES]), dtype=str),
                groups=np.array(strings(f[S.PACKED_GROUPS]), dtype=str),
                fingerprint=_str_attr(f.attrs, S.ATTR_FINGERPRINT),
            )
            manifest = strings(f[S.GROUP_MANIFEST][S.MANIFEST_ROW_SHA256]) if verify else []
        except H5_ERRORS as exc:
            raise Problem(
                "file.damaged",
                f"the packed file cannot be read to the end ({first_line(exc)})",
                "pack the dataset again",
            ).error(where) from None
    if verify:
        _verify_packed(out, manifest, where)
    return out


def _verify_packed(a: GraspArrays, manifest: list[str], where: str) -> None:
    from .reader import Problem, value_problems

    for name, arr in ((S.DS_KINESTHETIC, a.kinesthetic), (S.DS_TACTILE, a.tactile)):
        # absent rows are zeros, so the whole array can be checked without a copy
        p = next(iter(value_problems(name, arr)), None)
        if p is not None:
            raise p.error(where)
    hashes = row_hashes(a)
    bad = [i for i, (h, m) in enumerate(zip(hashes, manifest, strict=True)) if h != m]
    if bad:
        raise Problem(
            "pack.hash_mismatch",
            f"{len(bad)} row(s) do not match their manifest SHA-256 "
            f"(first: grasp {a.grasp_ids[bad[0]]})",
            "the packed file is corrupt or was edited; pack it again",
        ).error(where)
    if fingerprint_of(hashes) != a.fingerprint:
        raise Problem(
            "pack.fingerprint",
            "the fingerprint attribute does not match the rows",
            "pack the dataset again",
        ).error(where)


@dataclass
class SkippedFile:
    file: str
    reason: str  #: the one-line error


def load_arrays(
    path: str | os.PathLike, *, skip_invalid: bool = False, skipped: list[SkippedFile] | None = None
) -> GraspArrays:
    """The training arrays of a dataset directory or a packed file (fast: one read).

    Every grasp file goes through the checked reader; a file validate calls an error stops
    the load with its one-line error, or with ``skip_invalid`` is left out and listed in
    ``skipped``. A packed file is all or nothing: its rows are verified against its manifest.
    """
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"dataset {p} does not exist")
    if is_packed(p):
        return load_packed(p)
    from .reader import read_grasp
    from .store import DatasetStore

    store = DatasetStore(p, create=False)
    paths = store.grasp_paths()
    if not paths:
        raise DatasetError(f"dataset {p} holds no grasp files")
    grasps, seen = [], {}
    for q in paths:
        try:
            g = read_grasp(q, raw=False, values=True)
        except DatasetError as exc:
            if not skip_invalid:
                raise
            if skipped is not None:
                skipped.append(SkippedFile(q.name, str(exc)))
            continue
        if g.uuid in seen:
            raise DatasetError(
                f"{q}: [duplicate.uuid] grasp {g.uuid} is stored twice "
                f"({seen[g.uuid]} and {q.name})",
                hint="keep one copy",
            )
        seen[g.uuid] = q.name
        grasps.append(g)
    if not grasps:
        raise DatasetError(
            f"dataset {p}: none of its {len(paths)} grasp file(s) is valid",
            hint="run 'haptic validate' on it",
        )
    return arrays_from_grasps(grasps)

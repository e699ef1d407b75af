"""The training arrays: every grasp of a dataset stacked, what the classifiers read.

Rows are sorted by grasp id, so a dataset directory and the file packed from it give the
same arrays and the same fingerprint.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DatasetError
from ..grasp import Grasp
from . import schema as S
from .digests import (  # noqa: F401 (the digests' names here, where their users import them)
    array_digest,
    data_field_digests,
    fingerprint_of,
    flag_digest,
    row_sha256,
    row_sha256_of,
    text_digest,
)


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
    fingerprint: str  #: SHA-256 over the row hashes (see row_sha256)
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


def row_hashes(a: GraspArrays, rows=None) -> list[str]:
    """The row hashes of ``rows`` (every row by default), in that order."""
    return [
        row_sha256(
            str(a.grasp_ids[i]),
            str(a.labels[i]),
            str(a.sources[i]),
            str(a.groups[i]),
            a.kinesthetic[i] if a.has_kinesthetic[i] else None,
            a.tactile[i] if a.has_tactile[i] else None,
        )
        for i in (range(len(a)) if rows is None else rows)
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

    g = read_grasp(path, raw=False, values=True)
    if g.early_stop is not None:
        raise DatasetError(
            f"{path}: the grasp was {stopped_note(g).split(': ')[0]}; the classifiers need a "
            "full squeeze",
            hint="its posterior at the stop is in its stop_json attribute ('haptic show')",
        )
    return arrays_from_grasps([g])


def load_packed(path: str | os.PathLike) -> GraspArrays:
    """The arrays of a packed file, checked from its metadata before reading, then every
    stored field of every row (the arrays, ids, labels, sources, groups, flags, manifest
    and raw streams) compared with its SHA-256 in the manifest, and the rows with the
    fingerprint (:mod:`haptic.dataset.packcheck`); a pack that fails any is refused."""
    from .guarded import H5_ERRORS, naming
    from .hdf5io import _str_attr
    from .packcheck import damaged, verify_loaded
    from .reader import open_h5, packed_file_problems, value_problems

    where = str(path)
    with open_h5(path) as f, naming(where):
        n, problems = packed_file_problems(f)
        if problems:
            raise problems[0].error(where)
        try:
            fingerprint = _str_attr(f.attrs, S.ATTR_FINGERPRINT)
            kin, tac = f[S.PACKED_KINESTHETIC][()], f[S.PACKED_TACTILE][()]
        except H5_ERRORS as exc:
            raise damaged(exc).error(where) from None
        c = verify_loaded(f, where, fingerprint, kin, tac)
    for name, arr in ((S.DS_KINESTHETIC, kin), (S.DS_TACTILE, tac)):
        # absent rows are zeros (their digests say so), so the whole array is checked
        p = next(iter(value_problems(name, arr)), None)
        if p is not None:
            raise p.error(where)
    return GraspArrays(
        grasp_ids=np.array(c.ids, dtype=str),
        labels=np.array(c.labels, dtype=str),
        kinesthetic=kin,
        has_kinesthetic=c.has_k.astype(bool),
        tactile=tac,
        has_tactile=c.has_t.astype(bool),
        sources=np.array(c.sources, dtype=str),
        groups=np.array(c.groups, dtype=str),
        fingerprint=fingerprint,
    )


@dataclass
class SkippedFile:
    file: str
    reason: str  #: the one-line error
    #: a valid grasp left out because its squeeze was stopped early (not an error)
    stopped: bool = False


def stopped_note(g: Grasp) -> str:
    """Why a grasp stopped early is not in the training arrays: the classifiers are trained
    and tested on full squeezes, and a prefix padded to the full length would be a squeeze
    that never happened (``haptic evaluate --anytime`` scores prefixes of full grasps)."""
    stop = g.early_stop
    return (
        f"stopped early at {100 * stop.fraction:.0f} % of the squeeze "
        f"({stop.kinesthetic_steps} of {S.KINESTHETIC_STEPS} steps): left out, the "
        "classifiers train and test on full squeezes"
    )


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
    grasps, seen, stopped = [], {}, 0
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
        if g.early_stop is not None:
            stopped += 1
            if skipped is not None:
                skipped.append(SkippedFile(q.name, f"{q.name}: {stopped_note(g)}", stopped=True))
            continue
        grasps.append(g)
    if not grasps:
        why = (
            f" ({stopped} stopped early, left out: the classifiers train and test on full squeezes)"
            if stopped
            else ""
        )
        raise DatasetError(
            f"dataset {p}: none of its {len(paths)} grasp file(s) is a valid full squeeze{why}",
            hint="run 'haptic validate' on it",
        )
    return arrays_from_grasps(grasps)

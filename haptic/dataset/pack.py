"""``haptic pack``: one consolidated, compressed file of a dataset's resampled arrays.

The packed file holds the rows of :class:`~haptic.dataset.arrays.GraspArrays` (sorted by
grasp id) and a manifest: for each row the grasp file it came from, that file's SHA-256,
the SHA-256 of each stored field of the row and of the row itself, which every reader
recomputes (:mod:`haptic.dataset.packcheck`).
"""

from __future__ import annotations

import hashlib
import io
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import h5py
import numpy as np

from ..errors import DatasetError
from ..writes import output_path
from . import schema as S
from .arrays import arrays_from_grasps, data_field_digests, grasp_group, stopped_note
from .guarded import H5_ERRORS
from .limits import MAX_DECLARED_BYTES
from .packcheck import (
    header_sha256,
    hex_digests,
    pack_field_digests,
    pack_row_sha256,
    raw_digest,
)
from .reader import decode_checked, first_line, packed_declared_bytes, text_problem
from .store import DatasetStore, fsync_dir

#: rows per chunk: 8 tactile rows are ~0.9 MB, under HDF5's 1 MB chunk cache
_CHUNK_ROWS = 8


@dataclass
class PackResult:
    path: Path
    grasps: int
    fingerprint: str
    bytes: int
    raw_grasps: int = 0  #: grasps whose raw streams were kept (pack --raw)
    #: grasp files left out because their squeeze was stopped early (file name, why)
    stopped: list[tuple[str, str]] = field(default_factory=list)


def _read_one(path: Path):
    """The grasp (through the checked reader: pack refuses what validate refuses) and the
    SHA-256 of the very bytes it was decoded from."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        with h5py.File(io.BytesIO(data), "r") as f:
            grasp = decode_checked(f, str(path), raw=False)
            # what an HDF5 string cannot hold (a NUL) must stop here, not in the write
            for what, text in (("source", grasp.source), ("group", grasp_group(grasp))):
                p = text_problem(what, text)
                if p is not None:
                    raise p.error(path)
    except H5_ERRORS as exc:
        raise DatasetError(
            f"{path}: [file.unreadable] not a readable HDF5 file ({first_line(exc)})",
            hint="run 'haptic validate' and move damaged files out before packing",
        ) from None
    return grasp, hashlib.sha256(data).hexdigest()


def _vlen(values) -> np.ndarray:
    return np.array([str(v) for v in values], dtype=h5py.string_dtype("utf-8"))


def _copy_raw(f: h5py.File, paths: list[Path], file_of: dict[str, str]) -> int:
    """raw/<grasp id> in the packed file: each grasp file's raw group, copied as stored."""
    by_name = {p.name: p for p in paths}
    raw = f.create_group(S.PACKED_RAW)
    n = 0
    for uid, name in sorted(file_of.items()):
        try:
            with h5py.File(by_name[name], "r") as g:
                if S.GROUP_RAW in g:
                    g.copy(g[S.GROUP_RAW], raw, name=uid)
                    n += 1
        except H5_ERRORS as exc:
            raise DatasetError(
                f"{by_name[name]}: [file.damaged] its raw streams cannot be copied "
                f"({first_line(exc)})",
                hint="run 'haptic validate' and move damaged files out before packing",
            ) from None
    return n


def pack_dataset(
    src: str | os.PathLike,
    out: str | os.PathLike,
    progress: Callable[[int, int], None] | None = None,
    *,
    raw: bool = False,
    skip_invalid: bool = False,
    skipped: list | None = None,
) -> PackResult:
    """``raw``: also keep every grasp's raw streams (``raw/<grasp id>``), several times the
    size; without it the packed file holds the resampled arrays only."""
    store = DatasetStore(src, create=False)
    if Path(out).resolve().parent == store.path.resolve():
        raise DatasetError(
            f"{out}: the packed file cannot go inside the dataset it packs",
            hint="write it next to the dataset, e.g. -o dataset.h5",
        )
    paths = store.grasp_paths()
    if not paths:
        raise DatasetError(f"dataset {src} holds no grasp files")
    grasps, file_of, sha_of, stopped = [], {}, {}, []
    for i, p in enumerate(paths):
        try:
            g, sha = _read_one(p)
        except DatasetError as exc:
            if not skip_invalid:
                raise
            if skipped is not None:
                skipped.append((p.name, str(exc)))
            continue
        if g.uuid in file_of:
            raise DatasetError(
                f"grasp {g.uuid} is stored twice: {file_of[g.uuid]} and {p.name}",
                hint="remove one of them",
            )
        if g.early_stop is not None:
            # the pack holds the training arrays, which a directory gives without these
            # (see arrays.stopped_note): left out, so both have one fingerprint
            stopped.append((p.name, f"{p.name}: {stopped_note(g)}"))
            file_of[g.uuid] = p.name
            continue
        grasps.append(g)
        file_of[g.uuid], sha_of[g.uuid] = p.name, sha
        if progress:
            progress(i + 1, len(paths))
    if not grasps:
        raise DatasetError(
            f"dataset {src}: none of its {len(paths)} grasp file(s) is a valid full squeeze"
            + (f" ({len(stopped)} stopped early, left out)" if stopped else ""),
            hint="run 'haptic validate' on it",
        )
    for name, _ in stopped:
        file_of = {u: n for u, n in file_of.items() if n != name}
    if packed_declared_bytes(len(grasps)) > MAX_DECLARED_BYTES:
        raise DatasetError(
            f"dataset {src}: {len(grasps)} grasps are more than one packed file may hold "
            f"({MAX_DECLARED_BYTES / 2**20:.0f} MiB declared, limits.MAX_DECLARED_BYTES)",
            hint="train from the directory, or pack parts of it into several files",
        )
    arr = arrays_from_grasps(grasps)
    out = Path(out)
    n = len(arr)
    # HDF5 writes into memory, never onto the disk: after a failed write (ENOSPC) HDF5
    # cannot close its file, and h5py closing it again at exit crashed the interpreter
    # (SIGSEGV). The finished image is then written with plain writes, which fail cleanly.
    buf = io.BytesIO()
    with h5py.File(buf, "w") as f:
        f.attrs[S.ATTR_FORMAT] = S.FORMAT_PACKED
        f.attrs[S.ATTR_SCHEMA_VERSION] = S.PACKED_SCHEMA_VERSION
        f.attrs[S.ATTR_FINGERPRINT] = arr.fingerprint
        f.attrs[S.ATTR_CREATED_UTC] = datetime.now(UTC).isoformat(timespec="seconds")
        f.attrs[S.ATTR_SOURCE_PATH] = str(Path(src).resolve())
        f.attrs[S.ATTR_GRASPS] = n
        for name, values in (
            (S.PACKED_GRASP_IDS, arr.grasp_ids),
            (S.PACKED_LABELS, arr.labels),
            (S.PACKED_SOURCES, arr.sources),
            (S.PACKED_GROUPS, arr.groups),
        ):
            f.create_dataset(name, data=_vlen(values))
        rows = min(_CHUNK_ROWS, n)
        for name, data in (
            (S.PACKED_KINESTHETIC, arr.kinesthetic),
            (S.PACKED_TACTILE, arr.tactile),
        ):
            d = f.create_dataset(
                name,
                data=data,
                chunks=(rows, *data.shape[1:]),
                compression="gzip",
                compression_opts=4,
                shuffle=True,
            )
            d.attrs[S.ATTR_UNITS] = (
                S.KINESTHETIC_UNITS if name == S.PACKED_KINESTHETIC else S.TACTILE_UNITS
            )
        f[S.PACKED_TACTILE].attrs[S.ATTR_AXES] = "grasp," + S.TACTILE_AXES
        f.create_dataset(S.PACKED_HAS_KINESTHETIC, data=arr.has_kinesthetic)
        f.create_dataset(S.PACKED_HAS_TACTILE, data=arr.has_tactile)
        f.attrs[S.ATTR_PACKED_RAW] = bool(raw)
        raw_grasps = _copy_raw(f, paths, file_of) if raw else 0
        field_sha, row_sha = [], []
        for i, uid in enumerate(arr.grasp_ids):
            digests = data_field_digests(
                str(uid),
                str(arr.labels[i]),
                str(arr.sources[i]),
                str(arr.groups[i]),
                arr.kinesthetic[i] if arr.has_kinesthetic[i] else None,
                arr.tactile[i] if arr.has_tactile[i] else None,
            ) + pack_field_digests(file_of[uid], sha_of[uid], raw_digest(f, str(uid), str(out)))
            field_sha.append(hex_digests(digests))
            row_sha.append(pack_row_sha256(digests))
        m = f.create_group(S.GROUP_MANIFEST)
        m.create_dataset(S.MANIFEST_FILES, data=_vlen(file_of[u] for u in arr.grasp_ids))
        m.create_dataset(S.MANIFEST_FILE_SHA256, data=_vlen(sha_of[u] for u in arr.grasp_ids))
        m.create_dataset(S.MANIFEST_ROW_SHA256, data=_vlen(row_sha))
        m.create_dataset(S.MANIFEST_FIELD_SHA256, data=np.stack(field_sha))
        f.attrs[S.ATTR_HEADER_SHA256] = header_sha256(f)
    with output_path(out, DatasetError, "the packed file") as tmp:
        with open(tmp, "xb") as fh:
            fh.write(buf.getbuffer())
    del buf
    fsync_dir(out.parent)
    return PackResult(
        path=out,
        grasps=n,
        fingerprint=arr.fingerprint,
        bytes=out.stat().st_size,
        raw_grasps=raw_grasps,
        stopped=stopped,
    )

"""What every reader of a packed file checks of its rows: each stored field against its digest.

A packed row has the fields of :data:`schema.PACKED_ROW_FIELDS`: the data (id, label,
source, group, the modality flags and the arrays), the grasp file it came from with that
file's SHA-256, and its raw streams (``pack --raw``). ``manifest/field_sha256`` holds the
SHA-256 of each field of each row, ``manifest/row_sha256`` the SHA-256 over those digests,
and the ``fingerprint`` attribute the SHA-256 over the rows' data hashes
(:func:`haptic.dataset.arrays.row_sha256`, which a dataset directory gives alike). A reader
recomputes every digest, so a changed byte anywhere in the payload is refused, and the error
names the row, its grasp id and the field that does not match.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from dataclasses import dataclass

import h5py
import numpy as np

from . import schema as S
from .digests import (
    array_digest,
    data_field_digests,
    fingerprint_of,
    flag_digest,
    row_sha256_of,
    text_digest,
)
from .reader import (
    Problem,
    _raw_dataset_problem,
    first_line,
    node,
    storage_problem,
    strings,
    text_problem,
)

#: the pack's own row hash: the data fields and what only the pack holds
PACK_ROW_KIND = b"haptic-pack-row-v2"
#: rows per block when the arrays are read to be checked (64 tactile rows: ~7.5 MB)
BLOCK_ROWS = 64
#: bytes of a raw dataset read at once while hashing it
_RAW_SLICE_BYTES = 8 * 2**20
_EDITED = "the packed file is corrupt or was edited; pack it again"


@dataclass
class PackColumns:
    """The small per-row datasets of a packed file, read whole."""

    ids: list[str]
    labels: list[str]
    sources: list[str]
    groups: list[str]
    has_k: np.ndarray
    has_t: np.ndarray
    files: list[str]
    file_sha: list[str]
    row_sha: list[str]
    field_sha: np.ndarray  #: (n, fields) bytes


def read_columns(f: h5py.File) -> PackColumns:
    """Call after :func:`reader.packed_file_problems` found nothing: shapes and kinds hold."""
    m = f[S.GROUP_MANIFEST]
    return PackColumns(
        ids=strings(f[S.PACKED_GRASP_IDS]),
        labels=strings(f[S.PACKED_LABELS]),
        sources=strings(f[S.PACKED_SOURCES]),
        groups=strings(f[S.PACKED_GROUPS]),
        has_k=f[S.PACKED_HAS_KINESTHETIC][()],
        has_t=f[S.PACKED_HAS_TACTILE][()],
        files=strings(m[S.MANIFEST_FILES]),
        file_sha=strings(m[S.MANIFEST_FILE_SHA256]),
        row_sha=strings(m[S.MANIFEST_ROW_SHA256]),
        field_sha=m[S.MANIFEST_FIELD_SHA256][()],
    )


def column_problems(c: PackColumns) -> list[Problem]:
    """What is wrong with the per-row text and flags, before any array is read: a grasp id
    stored twice, a control character in a text field, a flag that is neither 0 nor 1."""
    out: list[Problem] = []
    for what, values in (
        ("grasp id", c.ids),
        ("label", c.labels),
        ("source", c.sources),
        ("group", c.groups),
        ("file name", c.files),
    ):
        for i, v in enumerate(values):
            p = text_problem(what, v)
            if p is not None:
                out.append(Problem(p.code, f"row {i}: {p.message}", _EDITED))
                break
    first: dict[str, int] = {}
    for i, uid in enumerate(c.ids):
        if uid in first:
            out.append(
                Problem(
                    "duplicate.uuid",
                    f"grasp {uid} is stored twice (rows {first[uid]} and {i})",
                    "pack the dataset again from a directory that stores each grasp once",
                )
            )
            break
        first[uid] = i
    for name, flags in ((S.PACKED_HAS_KINESTHETIC, c.has_k), (S.PACKED_HAS_TACTILE, c.has_t)):
        # a bool is stored as one byte; any value but 0 or 1 reads as True
        bad = np.flatnonzero(np.asarray(flags).view(np.uint8) > 1)
        if bad.size:
            out.append(
                Problem(
                    "pack.hash_mismatch",
                    f"row {bad[0]}: /{name} holds {int(np.asarray(flags).view(np.uint8)[bad[0]])}, "
                    "not 0 or 1",
                    _EDITED,
                )
            )
    return out


def _raw_datasets(group: h5py.Group, at: str, where: str) -> Iterator[tuple[str, h5py.Dataset]]:
    """(name, dataset) of raw/<id>/<stream>/<field>, in name order, each checked like the
    raw streams of a grasp file before it is read; a node a grasp file's raw group cannot
    hold is a DatasetError naming ``where``."""
    for stream in sorted(group.keys()):
        fields = S.RAW_STREAMS.get(stream)
        if fields is None:
            raise Problem("pack.raw", f"/{at}/{stream[:40]!r} is not a raw stream").error(where)
        g, p = node(group, stream, f"{at}/{stream}", h5py.Group)
        if p is not None:
            raise p.error(where)
        known = {name for name, _ in fields}
        for fname in sorted(g.keys()):
            path = f"{at}/{stream}/{fname}"
            if fname not in known:
                raise Problem("pack.raw", f"/{path[:80]!r} is not a field of {stream}").error(where)
            ds, p = node(g, fname, path, h5py.Dataset)
            p = p or _raw_dataset_problem(ds, path) or storage_problem(ds, path)
            if p is not None:
                raise p.error(where)
            yield f"{stream}/{fname}", ds


def raw_digest(f: h5py.File, uid: str, where: str) -> bytes:
    """SHA-256 of the raw streams packed for grasp ``uid`` (names, dtypes, shapes, values),
    read in slices so a stream costs at most a few MB; no raw streams hash as one byte."""
    h = hashlib.sha256()
    if f.get(S.PACKED_RAW, getlink=True) is None or f[S.PACKED_RAW].get(uid, getlink=True) is None:
        h.update(b"\x00")
        return h.digest()
    at = f"{S.PACKED_RAW}/{uid}"
    group, p = node(f[S.PACKED_RAW], uid, at, h5py.Group)
    if p is not None:
        raise p.error(where)
    h.update(b"\x01")
    for name, ds in _raw_datasets(group, at, where):
        dt = ds.dtype.newbyteorder("<")
        head = f"{name}|{dt.str}|{ds.shape}".encode()
        h.update(len(head).to_bytes(4, "little") + head)
        per_row = max(1, int(np.prod(ds.shape[1:], dtype=np.int64)) * dt.itemsize)
        step = max(1, _RAW_SLICE_BYTES // per_row)
        for start in range(0, ds.shape[0], step):
            h.update(np.ascontiguousarray(ds[start : start + step], dtype=dt).tobytes())
    return h.digest()


def raw_owner_problem(f: h5py.File, ids: list[str]) -> Problem | None:
    """Every raw/<name> must belong to a row."""
    if f.get(S.PACKED_RAW, getlink=True) is None:
        return None
    raw, p = node(f, S.PACKED_RAW, S.PACKED_RAW, h5py.Group)
    if p is not None:
        return p
    extra = sorted(set(raw.keys()) - set(ids))
    if extra:
        return Problem(
            "pack.raw", f"/{S.PACKED_RAW}/{extra[0][:40]!r} belongs to no row of the file", _EDITED
        )
    return None


def header_sha256(f: h5py.File) -> str:
    """SHA-256 over what describes the rows: the root attributes and the arrays' units and
    axes (a changed source path or creation time is an edited file too)."""
    from .hdf5io import _str_attr

    h = hashlib.sha256(b"haptic-pack-header-v2")
    parts = [
        (name, _str_attr(f.attrs, name))
        for name in (
            S.ATTR_FORMAT,
            S.ATTR_SCHEMA_VERSION,
            S.ATTR_FINGERPRINT,
            S.ATTR_CREATED_UTC,
            S.ATTR_SOURCE_PATH,
            S.ATTR_GRASPS,
            S.ATTR_PACKED_RAW,
        )
    ]
    for ds in (S.PACKED_KINESTHETIC, S.PACKED_TACTILE):
        parts += [(f"{ds}.{a}", _str_attr(f[ds].attrs, a)) for a in (S.ATTR_UNITS, S.ATTR_AXES)]
    for name, value in parts:
        h.update(text_digest(name) + text_digest(value))
    return h.hexdigest()


def header_problem(f: h5py.File) -> Problem | None:
    from .hdf5io import _str_attr

    if _str_attr(f.attrs, S.ATTR_HEADER_SHA256) != header_sha256(f):
        return Problem(
            "pack.hash_mismatch",
            f"the file's attributes do not match its {S.ATTR_HEADER_SHA256} attribute",
            _EDITED,
        )
    return None


def count_problem(f: h5py.File, n: int) -> Problem | None:
    """The root attributes that describe the rows must agree with them."""
    try:
        grasps = f.attrs.get(S.ATTR_GRASPS)
        raw_flag = f.attrs.get(S.ATTR_PACKED_RAW)
        has_raw = f.get(S.PACKED_RAW, getlink=True) is not None
    except (OSError, RuntimeError, ValueError, TypeError, KeyError) as exc:
        return Problem(
            "file.damaged",
            f"the attributes of the file cannot be read ({first_line(exc)})",
            "the file is truncated or corrupt; pack the dataset again",
        )
    if not isinstance(grasps, (int, np.integer)) or int(grasps) != n:
        return Problem(
            "pack.rows",
            f"the grasps attribute is {str(grasps)[:40]!r}, but the file holds {n} rows",
            "pack the dataset again",
        )
    if not isinstance(raw_flag, (bool, np.bool_)) or bool(raw_flag) != has_raw:
        return Problem(
            "pack.raw",
            f"the {S.ATTR_PACKED_RAW} attribute is {str(raw_flag)[:40]!r} but the file "
            f"{'holds' if has_raw else 'has no'} /{S.PACKED_RAW} group",
            "pack the dataset again",
        )
    return None


def pack_field_digests(file_name: str, file_sha256: str, raw: bytes) -> list[bytes]:
    """The digests of the fields only a pack holds, after the data's (PACKED_ROW_FIELDS)."""
    return [text_digest(file_name), text_digest(file_sha256), raw]


def pack_row_sha256(digests: list[bytes]) -> str:
    return row_sha256_of(digests, PACK_ROW_KIND)


def hex_digests(digests: list[bytes]) -> np.ndarray:
    return np.array([d.hex().encode() for d in digests], dtype="S64")


def check_row(
    c: PackColumns, i: int, kin: np.ndarray, tac: np.ndarray, raw: bytes
) -> tuple[str, Problem | None]:
    """(the row's data hash, the first mismatch) of row ``i``; ``kin``/``tac`` are the
    stored rows (zeros where the flag says absent), hashed as stored."""
    data = [text_digest(x) for x in (c.ids[i], c.labels[i], c.sources[i], c.groups[i])]
    data += [flag_digest(bool(c.has_k[i])), array_digest(kin, S.KINESTHETIC_SHAPE)]
    data += [flag_digest(bool(c.has_t[i])), array_digest(tac, S.TACTILE_SHAPE)]
    digests = data + pack_field_digests(c.files[i], c.file_sha[i], raw)
    stored = [bytes(x) for x in c.field_sha[i]]
    data_hash = row_sha256_of(data)
    fields = [
        name
        for name, d, s in zip(S.PACKED_ROW_FIELDS, digests, stored, strict=True)
        if d.hex().encode() != s
    ]
    if fields:
        what = ", ".join(fields)
        return data_hash, Problem(
            "pack.hash_mismatch",
            f"row {i} (grasp {c.ids[i][:40]}): {what} "
            f"{'does' if len(fields) == 1 else 'do'} not match the manifest's SHA-256",
            _EDITED,
        )
    if pack_row_sha256(digests) != c.row_sha[i]:
        return data_hash, Problem(
            "pack.hash_mismatch",
            f"row {i} (grasp {c.ids[i][:40]}): /{S.GROUP_MANIFEST}/{S.MANIFEST_ROW_SHA256} "
            "does not match the row's fields",
            _EDITED,
        )
    return data_hash, None


def fingerprint_problem(fingerprint: str, data_hashes: list[str]) -> Problem | None:
    if fingerprint_of(data_hashes) != fingerprint:
        return Problem(
            "pack.fingerprint",
            "the fingerprint attribute does not match the rows",
            "pack the dataset again",
        )
    return None


def array_blocks(f: h5py.File, n: int) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """(first row, kinesthetic rows, tactile rows) in blocks of BLOCK_ROWS."""
    kd, td = f[S.PACKED_KINESTHETIC], f[S.PACKED_TACTILE]
    for start in range(0, n, BLOCK_ROWS):
        yield start, kd[start : start + BLOCK_ROWS], td[start : start + BLOCK_ROWS]


def verify_packed_file(f: h5py.File, where: str, fingerprint: str) -> PackColumns:
    """Every row of an open packed file (after packed_file_problems found nothing) checked
    against its digests, the arrays read block by block; the first problem is raised as a
    one-line DatasetError naming ``where``."""
    c = _columns_checked(f, where)
    return _verify_rows(f, where, fingerprint, c, _guarded(array_blocks(f, len(c.ids)), where))


def verify_loaded(
    f: h5py.File, where: str, fingerprint: str, kin: np.ndarray, tac: np.ndarray
) -> PackColumns:
    """The same as :func:`verify_packed_file` for arrays already read whole."""
    return _verify_rows(f, where, fingerprint, _columns_checked(f, where), [(0, kin, tac)])


def _verify_rows(f: h5py.File, where: str, fingerprint: str, c: PackColumns, blocks) -> PackColumns:
    data_hashes = []
    for start, kin, tac in blocks:
        for j in range(kin.shape[0]):
            h, p = check_row(c, start + j, kin[j], tac[j], _raw(f, c.ids[start + j], where))
            if p is not None:
                raise p.error(where)
            data_hashes.append(h)
    p = fingerprint_problem(fingerprint, data_hashes)
    if p is not None:
        raise p.error(where)
    return c


def _columns_checked(f: h5py.File, where: str) -> PackColumns:
    try:
        c = read_columns(f)
    except (KeyError, OSError, ValueError, TypeError, RuntimeError) as exc:
        raise damaged(exc).error(where) from None
    try:
        problems = [count_problem(f, len(c.ids)), header_problem(f)] + column_problems(c)
    except (KeyError, OSError, ValueError, TypeError, RuntimeError) as exc:
        raise damaged(exc).error(where) from None
    problems = [p for p in problems if p is not None]
    p = problems[0] if problems else raw_owner_problem(f, c.ids)
    if p is not None:
        raise p.error(where)
    return c


def _raw(f: h5py.File, uid: str, where: str) -> bytes:
    try:
        return raw_digest(f, uid, where)
    except (KeyError, OSError, ValueError, TypeError, RuntimeError) as exc:
        raise damaged(exc).error(where) from None


def _guarded(blocks: Iterator, where: str) -> Iterator:
    while True:
        try:
            item = next(blocks)
        except StopIteration:
            return
        except (KeyError, OSError, ValueError, TypeError, RuntimeError) as exc:
            raise damaged(exc).error(where) from None
        yield item


def damaged(exc: BaseException) -> Problem:
    return Problem(
        "file.damaged",
        f"the packed file cannot be read to the end ({first_line(exc)})",
        "pack the dataset again",
    )


__all__ = [
    "PackColumns",
    "check_row",
    "column_problems",
    "data_field_digests",
    "hex_digests",
    "pack_field_digests",
    "pack_row_sha256",
    "raw_digest",
    "verify_loaded",
    "verify_packed_file",
]

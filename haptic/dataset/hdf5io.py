"""One grasp <-> one HDF5 file, with the names of :mod:`haptic.dataset.schema`.

Low level: no atomicity here (that is :mod:`haptic.dataset.store`). A grasp is encoded
into bytes in memory first, so the store writes a finished file in one go and can hash it.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import unicodedata
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..errors import DatasetError
from ..grasp import (
    KINESTHETIC_CHANNELS,
    SOURCES,
    Grasp,
)
from . import schema as S
from .decode import (  # noqa: F401 (the readers' names, where their users import them)
    _json_attr,
    _str_attr,
    decode_grasp,
    schema_version_of,
)
from .limits import MAX_TEXT_BYTES

#: compress only what is big enough to be worth a chunked layout
_COMPRESS_MIN_BYTES = 16_384


def check_grasp(grasp: Grasp) -> None:
    """Refuse to write a grasp that a reader would reject (shapes, dtypes, label, source)."""
    if not isinstance(grasp.label, str) or not grasp.label.strip():
        raise DatasetError(f"grasp {grasp.uuid!r} has no object label", hint="set Grasp.label")
    for what, text in (
        ("label", grasp.label),
        ("operator", grasp.operator),
        ("session id", grasp.session_id),
    ):
        if len((text or "").encode("utf-8", "surrogatepass")) > MAX_TEXT_BYTES:
            raise DatasetError(
                f"grasp {grasp.uuid!r}: the {what} is longer than {MAX_TEXT_BYTES} bytes",
                hint="readers refuse longer text attributes; shorten it",
            )
        bad = [c for c in text if unicodedata.category(c) in ("Cc", "Cs")]
        if bad:
            raise DatasetError(
                f"grasp {grasp.uuid!r}: the {what} {text!r} contains control character {bad[0]!r}",
                hint="use printable text (HDF5 strings cannot hold NUL)",
            )
    if not isinstance(grasp.uuid, str) or not grasp.uuid:
        raise DatasetError(f"grasp of {grasp.label!r} has no uuid")
    if S.NAME_SEP in grasp.uuid or "/" in grasp.uuid:
        raise DatasetError(f"grasp uuid {grasp.uuid!r} contains {S.NAME_SEP!r} or '/'")
    if grasp.source not in SOURCES:
        raise DatasetError(
            f"grasp {grasp.uuid}: source {grasp.source!r} is not one of {', '.join(SOURCES)}"
        )
    for name, arr, shape in (
        ("kinesthetic", grasp.kinesthetic, S.KINESTHETIC_SHAPE),
        ("tactile", grasp.tactile, S.TACTILE_SHAPE),
    ):
        if arr is not None and np.shape(arr) != shape:
            raise DatasetError(
                f"grasp {grasp.uuid}: {name} has shape {np.shape(arr)}, expected {shape}"
            )
    for group, fields in S.RAW_STREAMS.items():
        stream = getattr(grasp, S.RAW_GRASP_FIELD[group])
        if stream is None:
            continue
        n = None
        for fname, _ in fields:
            a = np.asarray(getattr(stream, fname))
            if n is None:
                n = a.shape[0] if a.ndim else -1
            if a.ndim == 0 or a.shape[0] != n:
                raise DatasetError(
                    f"grasp {grasp.uuid}: raw {group}.{fname} has {a.shape}, "
                    f"its stream has {n} samples"
                )


def _json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, default=_json_default)


def _json_default(o: Any):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, os.PathLike):
        return os.fspath(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _dataset(g: h5py.Group, name: str, data: np.ndarray) -> h5py.Dataset:
    if data.nbytes >= _COMPRESS_MIN_BYTES:
        return g.create_dataset(
            name, data=data, compression="gzip", compression_opts=4, shuffle=True
        )
    return g.create_dataset(name, data=data)


def encode_grasp(grasp: Grasp) -> bytes:
    """The complete HDF5 file of one grasp, as bytes."""
    check_grasp(grasp)
    buf = io.BytesIO()
    with h5py.File(buf, "w", libver=("earliest", "v110")) as f:
        a = f.attrs
        a[S.ATTR_FORMAT] = S.FORMAT_GRASP
        stopped = grasp.early_stop is not None
        a[S.ATTR_SCHEMA_VERSION] = S.SCHEMA_VERSION_STOPPED if stopped else S.SCHEMA_VERSION_FULL
        a[S.ATTR_LABEL] = grasp.label
        a[S.ATTR_UUID] = grasp.uuid
        a[S.ATTR_SOURCE] = grasp.source
        a[S.ATTR_STARTED_UTC] = grasp.started_utc or ""
        a[S.ATTR_SESSION_ID] = grasp.session_id or ""
        a[S.ATTR_OPERATOR] = grasp.operator or ""
        a[S.ATTR_SOFTWARE_VERSION] = grasp.software_version or ""
        a[S.ATTR_MODALITIES] = ",".join(grasp.modalities)
        for fld, attr in S.JSON_ATTRS.items():
            a[attr] = _json(getattr(grasp, fld) or {})
        if stopped:
            a[S.ATTR_STOP] = _json(grasp.early_stop.to_dict())
        res = f.create_group(S.GROUP_RESAMPLED)
        if grasp.kinesthetic is not None:
            d = _dataset(
                res, S.DS_KINESTHETIC, np.asarray(grasp.kinesthetic, dtype=S.RESAMPLED_DTYPE)
            )
            d.attrs[S.ATTR_CHANNELS] = ",".join(KINESTHETIC_CHANNELS)
            d.attrs[S.ATTR_UNITS] = S.KINESTHETIC_UNITS
        if grasp.tactile is not None:
            d = _dataset(res, S.DS_TACTILE, np.asarray(grasp.tactile, dtype=S.RESAMPLED_DTYPE))
            d.attrs[S.ATTR_AXES] = S.TACTILE_AXES
            d.attrs[S.ATTR_UNITS] = S.TACTILE_UNITS
        raw = None
        for group, fields in S.RAW_STREAMS.items():
            stream = getattr(grasp, S.RAW_GRASP_FIELD[group])
            if stream is None:
                continue
            if raw is None:
                raw = f.create_group(S.GROUP_RAW)
            g = raw.create_group(group)
            for fname, dtype in fields:
                _dataset(g, fname, np.asarray(getattr(stream, fname), dtype=dtype))
    return buf.getvalue()


def write_grasp_file(path: str | os.PathLike, grasp: Grasp) -> None:
    """Write one grasp file in place (not atomic; use DatasetStore.write for that)."""
    Path(path).write_bytes(encode_grasp(grasp))


def open_h5(path: str | os.PathLike) -> h5py.File:
    """Open read-only; a file that is not HDF5 (or truncated) is a DatasetError."""
    from .reader import open_h5 as _open

    return _open(path)


def read_grasp(path: str | os.PathLike, *, raw: bool = True) -> Grasp:
    """Read one grasp file, checked before its arrays are read (see :mod:`.reader`).
    ``raw=False`` skips the raw streams (faster, for training)."""
    from .reader import read_grasp as _read

    return _read(path, raw=raw)


def grasp_equal(a: Grasp, b: Grasp) -> bool:
    """Field by field, arrays by value (tests and the store's read-back)."""
    for fld in dataclasses.fields(Grasp):
        x, y = getattr(a, fld.name), getattr(b, fld.name)
        if dataclasses.is_dataclass(x) or dataclasses.is_dataclass(y):
            if (x is None) != (y is None):
                return False
            if x is not None and not all(
                np.array_equal(getattr(x, s.name), getattr(y, s.name))
                for s in dataclasses.fields(x)
            ):
                return False
        elif isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if (x is None) != (y is None) or (x is not None and not np.array_equal(x, y)):
                return False
        elif x != y:
            return False
    return True

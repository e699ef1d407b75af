"""One HDF5 grasp file -> one Grasp: the decoding both readers share.

Below the plain reader (:mod:`.hdf5io`, whose ``read_grasp`` is the checked reader's) and
the checked reader (:mod:`.reader`, which decodes a file only after checking its layout),
so that neither imports the other.
"""

from __future__ import annotations

import json
from typing import Any

import h5py
import numpy as np

from ..errors import DatasetError
from ..grasp import Grasp, PotentiometerStream, PwmCommandStream, ServoStream, TactileStream
from . import schema as S

_STREAM_TYPES = {
    "commands": PwmCommandStream,
    "servos": ServoStream,
    "potentiometers": PotentiometerStream,
    "tactile": TactileStream,
}


def _str_attr(attrs, name: str, default: str = "") -> str:
    """A text attribute through the guarded reader: within its length limit (a JSON
    attribute may hold ``limits.MAX_ATTR_BYTES``), damage a ProblemError, never h5py's."""
    from . import guarded as G
    from . import limits as L

    if name in S.JSON_ATTRS.values():
        limit = L.MAX_ATTR_BYTES
    elif name == S.ATTR_SOURCE_PATH:
        limit = L.MAX_PATH_BYTES
    else:
        limit = L.MAX_TEXT_BYTES
    return G.attr_str(attrs, name, default, limit=limit)


def _json_attr(attrs, name: str, where: str) -> dict:
    text = _str_attr(attrs, name, "{}") or "{}"
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{where}: attribute {name} is not valid JSON ({exc})") from None
    except RecursionError:  # [[[[...]]]] nested deeper than Python's stack
        raise DatasetError(f"{where}: attribute {name} is JSON nested too deep") from None
    return obj if isinstance(obj, dict) else {"value": obj}


def schema_version_of(f: h5py.File, where: str) -> int:
    from .guarded import attr_scalar

    raw = attr_scalar(f, S.ATTR_SCHEMA_VERSION)
    if raw is None:
        raise DatasetError(f"{where}: no {S.ATTR_SCHEMA_VERSION} attribute; not a haptic file")
    if not isinstance(raw, (int, np.integer)) or isinstance(raw, (bool, np.bool_)):
        raise DatasetError(f"{where}: {S.ATTR_SCHEMA_VERSION} is not an integer")
    version = int(raw)
    if version not in S.KNOWN_SCHEMA_VERSIONS:
        if version > S.SCHEMA_VERSION:
            raise DatasetError(
                f"{where}: schema version {version} is newer than this haptic "
                f"understands ({S.SCHEMA_VERSION})",
                hint="upgrade haptic to read it",
            )
        raise DatasetError(f"{where}: unknown schema version {version}")
    return version


def decode_grasp(f: h5py.File, where: str, *, raw: bool = True) -> Grasp:
    """The Grasp held by an open grasp file; DatasetError when it is not one (a damaged
    one: a :class:`~.guarded.ProblemError`, which the checked reader names the file in)."""
    from . import guarded as G

    fmt = _str_attr(f.attrs, S.ATTR_FORMAT)
    if fmt != S.FORMAT_GRASP:
        raise DatasetError(f"{where}: format attribute is {fmt!r}, not {S.FORMAT_GRASP!r}")
    version = schema_version_of(f, where)
    a = f.attrs
    kw: dict[str, Any] = {
        "label": _str_attr(a, S.ATTR_LABEL),
        "uuid": _str_attr(a, S.ATTR_UUID),
        "source": _str_attr(a, S.ATTR_SOURCE),
        "started_utc": _str_attr(a, S.ATTR_STARTED_UTC),
        "session_id": _str_attr(a, S.ATTR_SESSION_ID),
        "operator": _str_attr(a, S.ATTR_OPERATOR),
        "software_version": _str_attr(a, S.ATTR_SOFTWARE_VERSION),
    }
    for fld, attr in S.JSON_ATTRS.items():
        kw[fld] = _json_attr(a, attr, where)
    from .stopped import read_stop

    kw["early_stop"] = read_stop(f, version)
    if G.has(f, S.GROUP_RESAMPLED):
        res = G.child(f, S.GROUP_RESAMPLED)
        for name in (S.DS_KINESTHETIC, S.DS_TACTILE):
            path = f"{S.GROUP_RESAMPLED}/{name}"
            if G.has(res, name, path):
                kw[name] = G.read(G.child(res, name, path), path)
    if raw and G.has(f, S.GROUP_RAW):
        rg = G.child(f, S.GROUP_RAW)
        for group, fields in S.RAW_STREAMS.items():
            if not G.has(rg, group, f"{S.GROUP_RAW}/{group}"):
                continue
            g = G.child(rg, group, f"{S.GROUP_RAW}/{group}")
            missing = [n for n, _ in fields if not G.has(g, n, f"{S.GROUP_RAW}/{group}/{n}")]
            if missing:
                raise DatasetError(f"{where}: raw/{group} lacks {', '.join(missing)}")
            kw[S.RAW_GRASP_FIELD[group]] = _STREAM_TYPES[group](
                **{n: G.read(G.child(g, n), f"{S.GROUP_RAW}/{group}/{n}", ()) for n, _ in fields}
            )
    return Grasp(**kw)

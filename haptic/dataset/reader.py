"""The one checked way into grasp files and packed files.

Every command that reads a dataset (validate, info, show, pack, train, predict, evaluate)
goes through the functions here. They check what HDF5's metadata declares -- link kinds,
node kinds, dtypes, ranks, shapes, declared versus stored sizes, external or virtual
storage -- against :mod:`haptic.dataset.schema` and :mod:`haptic.dataset.limits`
*before* reading any data, so a 25 KB file that declares 10^9 rows costs nothing. Each
problem is a :class:`Problem` with the same code and words ``validate`` prints; the
readers raise the first one as a one-line :class:`DatasetError` naming the file.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import h5py
import numpy as np

from ..errors import DatasetError
from ..grasp import SOURCES, Grasp
from ..text import unsafe_char
from . import guarded as G
from . import limits as L
from . import schema as S
from .guarded import Problem, first_line  # noqa: F401 (the readers' names for them)

_DAMAGED_HINT = G.DAMAGED_HINT


# --------------------------------------------------------------------------- nodes
def _link_problem(parent: h5py.Group, name: str, where: str) -> Problem | None:
    """A node must be a hard link: a soft link may loop, an external one leads out of the file."""
    link = G.link(parent, name, where)
    if link is None or isinstance(link, h5py.HardLink):
        return None
    kind = "an external link" if isinstance(link, h5py.ExternalLink) else "a soft link"
    return Problem(
        "schema.link",
        f"/{where} is {kind}, not a stored node",
        "haptic files hold no links; the file was edited by hand",
    )


def node(
    parent: h5py.Group, name: str, where: str, kind: type
) -> tuple[object | None, Problem | None]:
    """``parent[name]`` if it is a hard-linked ``kind`` (Group or Dataset)."""
    p = _link_problem(parent, name, where)
    if p is not None:
        return None, p
    try:
        obj = parent[name]
    except G.H5_ERRORS as exc:
        return None, Problem(
            "file.damaged", f"/{where} cannot be opened ({first_line(exc)})", _DAMAGED_HINT
        )
    if not isinstance(obj, kind):
        what = "group" if kind is h5py.Group else "dataset"
        return None, Problem(
            "schema.node_kind",
            f"/{where} is not a {what}",
            "the file was written by another program or edited by hand",
        )
    return obj, None


def storage_problem(ds: h5py.Dataset, where: str) -> Problem | None:
    """Data must live in this file, and every declared value must be stored (a dataset that
    declares 10^6 rows but stores none would read back as 10^6 rows of zeros)."""
    try:
        if ds.is_virtual:
            return Problem(
                "schema.storage", f"/{where} is a virtual dataset (its data is in other files)"
            )
        if ds.external:
            return Problem("schema.storage", f"/{where} keeps its data in an external file")
        if ds.size == 0:
            return None
        if ds.chunks is None:
            stored = (
                ds.id.get_storage_size() > 0
                or ds.id.get_create_plist().get_layout() == h5py.h5d.COMPACT
            )
        else:
            expected = math.prod(-(-s // c) for s, c in zip(ds.shape, ds.chunks, strict=True))
            stored = ds.id.get_num_chunks() == expected
    except G.H5_ERRORS as exc:
        return Problem(
            "file.damaged", f"/{where} cannot be inspected ({first_line(exc)})", _DAMAGED_HINT
        )
    if not stored:
        return Problem(
            "schema.not_stored",
            f"/{where} declares shape {ds.shape} but does not store it all",
            "the file was cut short or forged; write it again",
        )
    return None


def attrs_problem(obj, where: str) -> Problem | None:
    try:
        names = list(obj.attrs.keys())
        if len(names) > L.MAX_ATTRS:
            return Problem(
                "schema.attrs", f"{where} has {len(names)} attributes (at most {L.MAX_ATTRS})"
            )
        for n in names:
            size = obj.attrs.get_id(n).get_storage_size()
            if size > L.MAX_ATTR_BYTES:
                return Problem(
                    "schema.attrs",
                    f"{where} attribute {n!r} holds {size} bytes (at most {L.MAX_ATTR_BYTES})",
                )
    except G.H5_ERRORS as exc:
        return Problem(
            "file.damaged",
            f"the attributes of {where} cannot be read ({first_line(exc)})",
            _DAMAGED_HINT,
        )
    return None


def _dtype_name(dt: np.dtype) -> str:
    if h5py.check_string_dtype(dt) is not None or dt.kind in "SUO":
        return "string"
    if dt.names:
        return "compound"
    return str(dt)


# --------------------------------------------------------------------------- arrays
def array_problems(name: str, shape: tuple, dtype: np.dtype) -> list[Problem]:
    """Shape and dtype of a resampled array (from metadata or from the array itself)."""
    expected = S.KINESTHETIC_SHAPE if name == S.DS_KINESTHETIC else S.TACTILE_SHAPE
    if dtype.kind not in "biuf" or dtype.names:  # a string or a record: its shape says nothing
        return [
            Problem(
                f"dtype.{name}", f"{name} is {_dtype_name(dtype)}, expected {S.RESAMPLED_DTYPE}"
            )
        ]
    if tuple(shape) != expected:
        return [
            Problem(
                f"shape.{name}",
                f"{name} has shape {tuple(shape)}, expected {expected}",
                "the grasp was resampled or converted wrongly; record or import it again",
            )
        ]
    if dtype != S.RESAMPLED_DTYPE:
        return [
            Problem(
                f"dtype.{name}", f"{name} is {_dtype_name(dtype)}, expected {S.RESAMPLED_DTYPE}"
            )
        ]
    return []


def value_problems(name: str, arr: np.ndarray) -> list[Problem]:
    """The value errors of a resampled array of the right shape and dtype."""
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        return [
            Problem(
                "values.nonfinite",
                f"{name} holds {bad} NaN or Inf value(s)",
                "a sensor dropped out; record the grasp again",
            )
        ]
    if name == S.DS_TACTILE and arr.size and (arr.min() < 0 or arr.max() > S.TACTILE_MAX):
        return [
            Problem(
                "tactile.range",
                f"tactile values span {arr.min():g}..{arr.max():g}, "
                f"outside 0..{S.TACTILE_MAX:g} raw units",
                "tactile must be stored in raw sensor units (0..255), not normalised",
            )
        ]
    return []


def name_control_problem(what: str, text: str) -> Problem | None:
    """A label, operator or session id holding a control character (NUL, ESC, a bidi
    override): collect never writes one (the label names the grasp's file) and no screen
    should receive it."""
    bad = unsafe_char(text)
    if bad is None:
        return None
    return Problem(
        "name.control",
        f"the {what} contains control character {bad!r}",
        f"rewrite the {what} attribute in printable text",
    )


def grasp_value_problems(g: Grasp) -> list[Problem]:
    """What validate calls an error in a decoded grasp's attributes and arrays."""
    out: list[Problem] = []
    if not g.label.strip():
        out.append(
            Problem(
                "label.missing",
                "the grasp has no object label",
                "set the label attribute (the object's name)",
            )
        )
    for what, text in (("label", g.label), ("operator", g.operator), ("session id", g.session_id)):
        problem = name_control_problem(what, text)
        if problem:
            out.append(problem)
    if g.source not in SOURCES:
        out.append(
            Problem("source.unknown", f"source {g.source!r} is not one of {', '.join(SOURCES)}")
        )
    if not g.modalities:
        out.append(
            Problem("modality.none", "the grasp holds neither kinesthetic nor tactile arrays")
        )
    out += [p for p in (text_problem("uuid", g.uuid),) if p]
    from .stopped import recorded, stop_problems

    stopped = stop_problems(g)  # a stopped grasp: NaN after its recorded steps, and only there
    for name, arr in ((S.DS_KINESTHETIC, g.kinesthetic), (S.DS_TACTILE, g.tactile)):
        if arr is not None:
            out += array_problems(name, np.shape(arr), np.asarray(arr).dtype) or (
                [] if stopped else value_problems(name, recorded(arr, g, name))
            )
    return out + stopped


# --------------------------------------------------------------------------- grasp files
def _version_problem(
    f: h5py.File,
    kind: str,
    known: tuple[int, ...] = S.KNOWN_SCHEMA_VERSIONS,
    current: int = S.SCHEMA_VERSION,
) -> Problem | None:
    fmt = G.attr_str(f, S.ATTR_FORMAT)
    if fmt != kind:
        hint = (
            "not a haptic grasp file"
            if kind == S.FORMAT_GRASP
            else "give a dataset directory or a file made by 'haptic pack'"
        )
        if kind == S.FORMAT_GRASP and fmt == S.FORMAT_PACKED:
            hint += "; a packed file goes outside the directory"
        return Problem("file.format", f"format attribute is {fmt[:80]!r}, not {kind!r}", hint)
    raw = G.attr_scalar(f, S.ATTR_SCHEMA_VERSION)
    if raw is None:
        return Problem("schema.missing", "no schema_version attribute")
    # an integer type only: a float 1.5 is no version (int() would read it as 1)
    if not isinstance(raw, (int, np.integer)) or isinstance(raw, (bool, np.bool_)):
        return Problem("schema.invalid", f"schema_version is {str(raw)[:40]!r}, not an integer")
    version = int(raw)
    if version not in known:
        newer = version > current
        return Problem(
            "schema.newer" if newer else "schema.unknown",
            f"schema version {version} is {'newer than' if newer else 'not one of'} the versions "
            f"this haptic reads ({', '.join(map(str, known))})",
            "upgrade haptic to read it" if newer else "",
        )
    return None


def declared_bytes(ds: h5py.Dataset) -> int:
    """What reading ``ds`` allocates: shape x item size (a string: see limits)."""
    item = L.STRING_DECLARED_BYTES if _dtype_name(ds.dtype) == "string" else ds.dtype.itemsize
    return math.prod(ds.shape or ()) * item


def budget_problem(datasets: list[h5py.Dataset]) -> Problem | None:
    """The one budget of a file: all its datasets together (``limits.MAX_DECLARED_BYTES``)."""
    total = sum(declared_bytes(ds) for ds in datasets)
    if total <= L.MAX_DECLARED_BYTES:
        return None
    return Problem(
        "file.budget",
        f"the file's datasets declare {total / 2**20:.0f} MiB in all "
        f"(this haptic reads at most {L.MAX_DECLARED_BYTES / 2**20:.0f} MiB per file)",
        "the file was forged or is not haptic's; a pack holds at most ~2250 grasps: split bigger datasets",
    )


@G.problems_guarded("the file's layout")
def grasp_file_problems(f: h5py.File) -> list[Problem]:
    """Everything about an open grasp file that can be known without reading its arrays."""
    p = attrs_problem(f, "the file")
    if p is not None:
        return [p]
    p = _version_problem(f, S.FORMAT_GRASP)
    if p is not None:
        return [p]
    out: list[Problem] = []
    missing = [a for a in S.REQUIRED_ATTRS if not G.has_attr(f, a)]
    if missing:
        out.append(
            Problem(
                "schema.missing_attr", f"missing attribute(s): {', '.join(missing)}", fatal=False
            )
        )
    if not G.has(f, S.GROUP_RESAMPLED):
        return out + [Problem("schema.missing_node", f"no /{S.GROUP_RESAMPLED} group")]
    res, p = node(f, S.GROUP_RESAMPLED, S.GROUP_RESAMPLED, h5py.Group)
    if p is not None:
        return out + [p]
    for m in [m for m in G.attr_str(f, S.ATTR_MODALITIES).split(",") if m]:
        if not G.has(res, m, f"{S.GROUP_RESAMPLED}/{m[:40]}"):
            out.append(
                Problem(
                    "schema.missing_node",
                    f"modalities says {m[:40]} but /{S.GROUP_RESAMPLED}/{m[:40]} is missing",
                    fatal=False,
                )
            )
    datasets: list[h5py.Dataset] = []
    for m in S.MODALITIES:
        if not G.has(res, m):
            continue
        where = f"{S.GROUP_RESAMPLED}/{m}"
        ds, p = node(res, m, where, h5py.Dataset)
        if p is None:
            p = next(iter(array_problems(m, ds.shape, ds.dtype)), None) or storage_problem(
                ds, where
            )
            datasets.append(ds)
        if p is not None:
            out.append(p)
    # the raw layout is checked even where the raw streams will not be read: a file that
    # validate refuses is refused by every reader
    if G.has(f, S.GROUP_RAW):
        out += _raw_problems(f, datasets)
    if not any(p.fatal for p in out):
        p = budget_problem(datasets)
        if p is not None:
            out.append(p)
    return out


def _raw_problems(f: h5py.File, datasets: list[h5py.Dataset]) -> list[Problem]:
    rg, p = node(f, S.GROUP_RAW, S.GROUP_RAW, h5py.Group)
    if p is not None:
        return [p]
    out: list[Problem] = []
    for group, fields in S.RAW_STREAMS.items():
        if not G.has(rg, group):
            continue
        g, p = node(rg, group, f"{S.GROUP_RAW}/{group}", h5py.Group)
        if p is not None:
            out.append(p)
            continue
        for fname, _ in fields:
            if not G.has(g, fname):
                continue  # decode_grasp names every missing field at once
            where = f"{S.GROUP_RAW}/{group}/{fname}"
            ds, p = node(g, fname, where, h5py.Dataset)
            if p is None:
                p = _raw_dataset_problem(ds, where) or storage_problem(ds, where)
                datasets.append(ds)
            if p is not None:
                out.append(p)
    return out


def _raw_dataset_problem(ds: h5py.Dataset, where: str) -> Problem | None:
    dt = ds.dtype
    if dt.kind not in "biuf" or dt.names:
        return Problem("raw.layout", f"/{where} is {_dtype_name(dt)}, expected numbers")
    if ds.ndim == 0:
        return Problem("raw.layout", f"/{where} is a scalar, expected one value per sample")
    if ds.shape[0] > L.MAX_RAW_SAMPLES:
        return Problem(
            "raw.layout", f"/{where} declares {ds.shape[0]} samples (at most {L.MAX_RAW_SAMPLES})"
        )
    if ds.size * dt.itemsize > L.MAX_RAW_DATASET_BYTES:
        return Problem(
            "raw.layout",
            f"/{where} declares {ds.size * dt.itemsize} bytes (at most {L.MAX_RAW_DATASET_BYTES})",
        )
    return None


def decode_checked(f: h5py.File, where: str, *, raw: bool, values: bool = True) -> Grasp:
    """The grasp of an open file, refused with validate's words where validate finds an
    error: in the layout always; with ``values`` -- what trains or packs needs them, a plot
    or a round trip not -- in the decoded values (labels, modalities, NaN, tactile range)
    and in the raw streams (NaN, time stamps that go back), which are then read even where
    ``raw`` is False (and dropped after the check)."""
    from .decode import decode_grasp
    from .rawcheck import raw_problems

    with G.naming(where):
        problems = grasp_file_problems(f)
        if problems:
            raise problems[0].error(where)
        try:
            g = decode_grasp(f, where, raw=raw or values)
        except DatasetError:
            raise
        except G.H5_ERRORS as exc:
            raise G.damaged("the file", exc).error(where) from None
    problems = (grasp_value_problems(g) + raw_problems(g)) if values else []
    if problems:
        raise problems[0].error(where)
    if values and not raw:
        g = dataclasses.replace(g, **{field: None for field in S.RAW_GRASP_FIELD.values()})
    return g


def open_h5(path: str | os.PathLike) -> h5py.File:
    """Open read-only; a file that is not HDF5 (or truncated) is a DatasetError."""
    try:
        return h5py.File(path, "r")
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise DatasetError(f"{path}: is a directory, not a file") from None
    except G.H5_ERRORS as exc:
        raise DatasetError(
            f"{path}: [file.unreadable] not a readable HDF5 file ({first_line(exc)})",
            hint="the file is truncated, corrupt or of another kind",
        ) from None


def read_grasp(path: str | os.PathLike, *, raw: bool = True, values: bool = False) -> Grasp:
    """One grasp file, checked (see the module docstring and :func:`decode_checked`)."""
    with open_h5(path) as f:
        return decode_checked(f, str(path), raw=raw, values=values)


# --------------------------------------------------------------------------- packed files
_PACKED_STRINGS = (
    S.PACKED_GRASP_IDS,
    S.PACKED_LABELS,
    S.PACKED_SOURCES,
    S.PACKED_GROUPS,
    f"{S.GROUP_MANIFEST}/{S.MANIFEST_FILES}",
    f"{S.GROUP_MANIFEST}/{S.MANIFEST_FILE_SHA256}",
    f"{S.GROUP_MANIFEST}/{S.MANIFEST_ROW_SHA256}",
)
_PACKED_FIELD_SHA = f"{S.GROUP_MANIFEST}/{S.MANIFEST_FIELD_SHA256}"
_PACKED_BOOLS = (S.PACKED_HAS_KINESTHETIC, S.PACKED_HAS_TACTILE)
_PACKED_ARRAYS = ((S.PACKED_KINESTHETIC, S.KINESTHETIC_SHAPE), (S.PACKED_TACTILE, S.TACTILE_SHAPE))
PACKED_NODES = (
    _PACKED_STRINGS[:4]
    + (S.PACKED_KINESTHETIC, S.PACKED_HAS_KINESTHETIC, S.PACKED_TACTILE, S.PACKED_HAS_TACTILE)
    + _PACKED_STRINGS[4:]
    + (_PACKED_FIELD_SHA,)
)


def _packed_node(f: h5py.File, path: str) -> tuple[h5py.Dataset | None, Problem | None]:
    parent: h5py.Group = f
    parts = path.split("/")
    for i, part in enumerate(parts):
        kind = h5py.Dataset if i == len(parts) - 1 else h5py.Group
        if not G.has(parent, part, path):
            return None, Problem(
                "schema.missing_node", f"missing dataset /{path}", "pack the dataset again"
            )
        obj, p = node(parent, part, "/".join(parts[: i + 1]), kind)
        if p is not None:
            return None, p
        parent = obj
    return parent, None


@G.problems_guarded("the packed file's layout", with_rows=True)
def packed_file_problems(f: h5py.File) -> tuple[int, list[Problem]]:
    """(rows, problems) of an open packed file, from its metadata only."""
    p = attrs_problem(f, "the file") or _packed_version_problem(f)
    if p is not None:
        return 0, [p]
    nodes: dict[str, h5py.Dataset] = {}
    out: list[Problem] = []
    for path in PACKED_NODES:
        ds, p = _packed_node(f, path)
        if p is not None:
            out.append(p)
        else:
            nodes[path] = ds
    if out:
        return 0, out
    ids = nodes[S.PACKED_GRASP_IDS]
    if ids.ndim != 1:
        return 0, [
            Problem(
                "pack.shapes",
                f"/{S.PACKED_GRASP_IDS} has shape {ids.shape}, expected one id per row",
            )
        ]
    n = int(ids.shape[0])
    if n > L.MAX_PACK_ROWS:
        return n, [
            Problem(
                "pack.rows",
                f"the file declares {n} rows (this haptic reads at most {L.MAX_PACK_ROWS})",
                "split the dataset into smaller packs",
            )
        ]
    for path in _PACKED_STRINGS + _PACKED_BOOLS:
        ds = nodes[path]
        if ds.shape != (n,):
            out.append(
                Problem(
                    "pack.shapes",
                    f"/{path} has shape {ds.shape}, expected ({n},) like /{S.PACKED_GRASP_IDS}",
                    "pack the dataset again",
                )
            )
        elif path in _PACKED_STRINGS and _dtype_name(ds.dtype) != "string":
            out.append(
                Problem("pack.dtype", f"/{path} is {_dtype_name(ds.dtype)}, expected strings")
            )
        elif path in _PACKED_BOOLS and ds.dtype.kind != "b":
            out.append(Problem("pack.dtype", f"/{path} is {_dtype_name(ds.dtype)}, expected bool"))
    fs = nodes[_PACKED_FIELD_SHA]
    if fs.shape != (n, len(S.PACKED_ROW_FIELDS)):
        out.append(
            Problem(
                "pack.shapes",
                f"/{_PACKED_FIELD_SHA} has shape {fs.shape}, "
                f"expected {(n, len(S.PACKED_ROW_FIELDS))} (one digest per row and field)",
                "pack the dataset again",
            )
        )
    elif fs.dtype != np.dtype("S64"):
        out.append(
            Problem("pack.dtype", f"/{_PACKED_FIELD_SHA} is {fs.dtype}, expected 64-byte hex")
        )
    for path, shape in _PACKED_ARRAYS:
        ds = nodes[path]
        if ds.shape != (n, *shape):
            out.append(
                Problem(
                    "pack.shapes",
                    f"/{path} has shape {ds.shape}, expected {(n, *shape)}",
                    "pack the dataset again",
                )
            )
        elif ds.dtype != S.RESAMPLED_DTYPE:
            out.append(
                Problem("pack.dtype", f"/{path} is {_dtype_name(ds.dtype)}, expected float32")
            )
    if not out:
        for path, ds in nodes.items():
            p = storage_problem(ds, path)
            if p is not None:
                out.append(p)
    p = None if out else budget_problem(list(nodes.values()))
    return n, out + ([p] if p else [])


def packed_declared_bytes(rows: int) -> int:
    """What a packed file of ``rows`` rows declares, as :func:`budget_problem` counts it
    (so ``pack`` refuses to write what its readers would refuse)."""
    row = 4 * (math.prod(S.KINESTHETIC_SHAPE) + math.prod(S.TACTILE_SHAPE)) + len(_PACKED_BOOLS)
    field_digests = 64 * len(S.PACKED_ROW_FIELDS)  # manifest/field_sha256: one hex SHA-256 each
    return rows * (row + field_digests + len(_PACKED_STRINGS) * L.STRING_DECLARED_BYTES)


def _packed_version_problem(f: h5py.File) -> Problem | None:
    p = _version_problem(
        f, S.FORMAT_PACKED, S.KNOWN_PACKED_SCHEMA_VERSIONS, S.PACKED_SCHEMA_VERSION
    )
    if p is not None and p.code == "schema.unknown":
        version = int(f.attrs[S.ATTR_SCHEMA_VERSION])  # an integer: _version_problem said so
        return Problem(
            "schema.old_pack",
            f"packed by an older haptic (pack schema version {version}, this haptic reads "
            f"{S.PACKED_SCHEMA_VERSION}): its row hashes leave out groups, sources and the "
            "manifest, so its contents cannot be verified",
            "pack the dataset directory again: haptic pack DIR -o FILE",
        )
    return p


def text_problem(what: str, text: str) -> Problem | None:
    """A uuid, or a pack's id, label, source, group or file name, must be printable text
    (the rule of haptic.text.unsafe_char): a NUL cannot be stored in an HDF5 string and a
    control character (escape, carriage return) rewrites a terminal."""
    bad = unsafe_char(text)
    if bad is None:
        return None
    return Problem(
        "text.control",
        f"the {what} {text[:40]!r} holds the control character {bad!r}",
        f"set the {what} to printable text",
    )


def strings(ds: h5py.Dataset) -> list[str]:
    """A packed file's strings, each read within ``limits.MAX_TEXT_BYTES``."""
    return G.dataset_strings(ds, ds.name.lstrip("/") if ds.name else "?")


def packed_source_file(src: Path, name: str) -> Path | None:
    """The grasp file ``name`` of the pack's source directory, or None where the manifest's
    name would lead out of it (``..``, a path, a link elsewhere) or to a huge file."""
    if (
        not name
        or name != Path(name).name
        or name.startswith(".")
        or not name.endswith(S.GRASP_SUFFIX)
    ):
        return None
    p = src / name
    try:
        if p.is_symlink() or not p.is_file() or p.resolve().parent != src.resolve():
            return None
        if p.stat().st_size > L.MAX_GRASP_FILE_BYTES:
            return None
    except OSError:
        return None
    return p

"""A dataset as Parquet: one row per grasp, the arrays as fixed-shape lists, and a card.

``OUT/data/train-00000-of-00001.parquet`` and ``OUT/README.md`` (the dataset card), the
layout the Hugging Face ``datasets`` library, pandas, polars and pyarrow read as they are::

    grasp_id, file_name, label, session_id, operator, source, group, started_utc   string
    has_kinesthetic  bool    kinesthetic  (41, 4) float32 degrees, null where absent
    has_tactile      bool    tactile      (21, 28, 50) float32 raw units 0..255, null where absent
    software_version, rig_json, ep_json, resample_json, provenance_json, notes_json  string
    raw_<stream>_<field>   (--raw) the raw streams, (n, ...) per grasp, null where absent

Rows are sorted by grasp id, as in a pack, and the card states the dataset fingerprint
(the pack's: SHA-256 over each row's id, label, source, group and arrays). pyarrow is an
optional dependency (``pip install 'haptic-toolkit[parquet]'``).
"""

from __future__ import annotations

import html
import json
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np

from .. import __version__
from ..errors import DatasetError
from ..grasp import Grasp
from ..text import clean
from ..writes import output_path, write_error
from . import schema as S
from .arrays import fingerprint_of, grasp_group, row_sha256
from .store import DatasetStore

DATA_DIR = "data"
DATA_FILE = "train-00000-of-00001.parquet"
CARD = "README.md"
#: rows per row group: 32 tactile rows are ~3.8 MB, what a reader holds at once
ROW_GROUP_ROWS = 32
#: the trailing shape of each raw field (the first axis is the stream's samples)
RAW_TRAILING: dict[tuple[str, str], tuple[int, ...]] = {
    ("commands", "pwm_frac"): (2,),
    ("servos", "position_deg"): (2,),
    ("servos", "pwm_frac"): (2,),
    ("servos", "load_frac"): (2,),
    ("potentiometers", "counts"): (2,),
    ("potentiometers", "angle_deg"): (2,),
    ("tactile", "frames"): (S.TACTILE_ROWS, S.TACTILE_COLS),
}
TEXT_COLUMNS = (
    "grasp_id",
    "file_name",
    "label",
    "session_id",
    "operator",
    "source",
    "group",
    "started_utc",
    "software_version",
)
JSON_COLUMNS = tuple(f"{k}_json" for k in S.JSON_ATTRS)
ARRAY_COLUMNS = {"kinesthetic": S.KINESTHETIC_SHAPE, "tactile": S.TACTILE_SHAPE}


#: a licence identifier as the Hugging Face card metadata takes it (cc-by-4.0, mit, other)
_LICENCE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9.+_-]{0,63}$")


def require_pyarrow():
    try:
        import pyarrow
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        raise DatasetError(
            "Parquet needs pyarrow, which is not installed",
            hint="pip install 'haptic-toolkit[parquet]' (or pip install pyarrow)",
        ) from None
    return pyarrow


def raw_column(group: str, fname: str) -> str:
    return f"raw_{group}_{fname}"


def _fixed(pa, leaf, shape: tuple[int, ...]):
    t = leaf
    for k in reversed(shape):
        t = pa.list_(t, k)
    return t


def arrow_schema(raw: bool):
    """The columns of an export (``raw``: with the raw streams)."""
    pa = require_pyarrow()
    fields = [pa.field(c, pa.string(), nullable=False) for c in TEXT_COLUMNS]
    for name, shape in ARRAY_COLUMNS.items():
        fields.append(pa.field(f"has_{name}", pa.bool_(), nullable=False))
        fields.append(pa.field(name, _fixed(pa, pa.float32(), shape)))
    fields += [pa.field(c, pa.string(), nullable=False) for c in JSON_COLUMNS]
    if raw:
        for group, fields_ in S.RAW_STREAMS.items():
            for fname, dtype in fields_:
                trailing = RAW_TRAILING.get((group, fname), ())
                leaf = pa.from_numpy_dtype(np.dtype(dtype))
                fields.append(
                    pa.field(raw_column(group, fname), pa.list_(_fixed(pa, leaf, trailing)))
                )
    return pa.schema(fields)


def _fixed_array(pa, arrays: list, shape: tuple[int, ...], dtype: str):
    """(n, *shape) values with None rows as nulls, as nested fixed-size lists."""
    dense = np.zeros((len(arrays), *shape), dtype=dtype)
    mask = np.zeros(len(arrays), dtype=bool)
    for i, a in enumerate(arrays):
        if a is None:
            mask[i] = True
        else:
            dense[i] = a
    out = pa.array(dense.reshape(-1))
    for k in reversed(shape[1:]):
        out = pa.FixedSizeListArray.from_arrays(out, k)
    return pa.FixedSizeListArray.from_arrays(out, shape[0], mask=pa.array(mask))


def _list_array(pa, arrays: list, trailing: tuple[int, ...], dtype: str):
    """Variable-length streams (n_i, *trailing), None as null."""
    parts = [np.asarray(a, dtype=dtype).reshape(-1, *trailing) for a in arrays if a is not None]
    counts = [0 if a is None else len(np.asarray(a)) for a in arrays]
    flat = np.concatenate(parts) if parts else np.zeros((0, *trailing), dtype=dtype)
    values = pa.array(flat.reshape(-1))
    for k in reversed(trailing):
        values = pa.FixedSizeListArray.from_arrays(values, k)
    offsets = pa.array(np.concatenate([[0], np.cumsum(counts)]).astype(np.int32))
    mask = pa.array(np.array([a is None for a in arrays]))
    return pa.ListArray.from_arrays(offsets, values, mask=mask)


def _batch(pa, schema, grasps: list[Grasp], names: list[str], raw: bool):
    cols: dict[str, object] = {
        "grasp_id": [g.uuid for g in grasps],
        "file_name": names,
        "label": [g.label for g in grasps],
        "session_id": [g.session_id or "" for g in grasps],
        "operator": [g.operator or "" for g in grasps],
        "source": [g.source for g in grasps],
        "group": [grasp_group(g) for g in grasps],
        "started_utc": [g.started_utc or "" for g in grasps],
        "software_version": [g.software_version or "" for g in grasps],
    }
    for name, shape in ARRAY_COLUMNS.items():
        arrs = [getattr(g, name) for g in grasps]
        cols[f"has_{name}"] = [a is not None for a in arrs]
        cols[name] = _fixed_array(pa, arrs, shape, "float32")
    for key, col in zip(S.JSON_ATTRS, JSON_COLUMNS, strict=True):
        cols[col] = [
            json.dumps(getattr(g, key) or {}, sort_keys=True, default=_plain) for g in grasps
        ]
    if raw:
        for group, fields in S.RAW_STREAMS.items():
            for fname, dtype in fields:
                streams = [getattr(g, S.RAW_GRASP_FIELD[group]) for g in grasps]
                arrs = [None if s is None else getattr(s, fname) for s in streams]
                trailing = RAW_TRAILING.get((group, fname), ())
                for g, a in zip(grasps, arrs, strict=True):
                    if a is not None and np.shape(a)[1:] != trailing:
                        raise DatasetError(
                            f"grasp {g.uuid}: raw {group}.{fname} has shape {np.shape(a)}, "
                            f"the Parquet layout holds (n, {', '.join(map(str, trailing))})"
                        )
                cols[raw_column(group, fname)] = _list_array(pa, arrs, trailing, dtype)
    return pa.record_batch([cols[f.name] for f in schema], schema=schema)


def _plain(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


@dataclass
class ParquetExport:
    dest: str
    grasps: int = 0
    objects: dict[str, int] = field(default_factory=dict)
    with_tactile: int = 0
    raw: bool = False
    fingerprint: str = ""
    bytes: int = 0

    def to_dict(self) -> dict:
        return {
            "dest": self.dest,
            "format": "parquet",
            "grasps": self.grasps,
            "objects": dict(sorted(self.objects.items())),
            "with_tactile": self.with_tactile,
            "raw": self.raw,
            "fingerprint": self.fingerprint,
            "bytes": self.bytes,
        }


def export_parquet(
    src: str | os.PathLike,
    dest: str | os.PathLike,
    *,
    raw: bool = False,
    license: str = "unknown",
    progress: Callable[[int, int, str], None] | None = None,
) -> ParquetExport:
    if not _LICENCE.match(license):
        raise DatasetError(
            f"--license {clean(license, 40)!r} is not a licence identifier",
            hint="e.g. cc-by-4.0, mit, other (letters, digits, . + _ -)",
        )
    pa = require_pyarrow()
    import pyarrow.parquet as pq

    from .export import check_dest

    store = DatasetStore(src, create=False)
    out = check_dest(store, dest)
    by_id = sorted((S.uuid_from_file_name(p.name) or p.name, p) for p in store.grasp_paths())
    if not by_id:
        raise DatasetError(f"dataset {src} holds no grasp files")
    paths = [p for _, p in by_id]
    schema = arrow_schema(raw)
    res = ParquetExport(dest=str(out), raw=raw)
    rows: list[tuple[str, str]] = []  # (grasp id, row hash) for the fingerprint
    tactile_of: dict[str, int] = {}
    final = out / DATA_DIR / DATA_FILE
    try:
        with output_path(final, DatasetError, "the Parquet export") as tmp:
            # page checksums (CRC-32): a reader that verifies them refuses a flipped byte
            with pq.ParquetWriter(
                tmp, schema, compression="zstd", write_page_checksum=True
            ) as writer:
                for start in range(0, len(paths), ROW_GROUP_ROWS):
                    chunk = paths[start : start + ROW_GROUP_ROWS]
                    grasps = []
                    for i, p in enumerate(chunk):
                        if progress:
                            progress(start + i, len(paths), p.name)
                        grasps.append(store.read(p, raw=raw))
                    writer.write_batch(_batch(pa, schema, grasps, [p.name for p in chunk], raw))
                    for g in grasps:
                        rows.append((g.uuid, _row_hash(g)))
                        res.objects[g.label] = res.objects.get(g.label, 0) + 1
                        tactile_of[g.label] = tactile_of.get(g.label, 0) + (g.tactile is not None)
        res.grasps = len(rows)
        res.with_tactile = sum(tactile_of.values())
        res.fingerprint = fingerprint_of([h for _, h in sorted(rows)])
        res.bytes = final.stat().st_size
        with output_path(out / CARD, DatasetError, "the dataset card") as tmp:
            tmp.write_text(card(store, res, tactile_of, schema, license), encoding="utf-8")
    except OSError as exc:
        raise write_error(out, exc, DatasetError, "the Parquet export into") from None
    if progress:
        progress(len(paths), len(paths), "")
    return res


def _row_hash(g: Grasp) -> str:
    return row_sha256(g.uuid, g.label, g.source, grasp_group(g), g.kinesthetic, g.tactile)


_MD_SPECIAL = re.compile(r"([\\`*_{}\[\]()#+\-.!|~>])")


def md(text: str, max_chars: int = 200) -> str:
    """Text from a grasp file as Markdown that shows it literally: control characters
    escaped (haptic.text.clean), HTML and Markdown punctuation neutralised."""
    return _MD_SPECIAL.sub(r"\\\1", html.escape(clean(text, max_chars), quote=True))


def _type_text(t) -> str:
    return str(t).replace("<item: ", "<").replace("|", "/")


_MEANING = {
    "grasp_id": "the grasp's uuid (unique)",
    "file_name": "its grasp file in the haptic dataset",
    "label": "the object",
    "session_id": "recording session",
    "operator": "who recorded it",
    "source": "real, virtual or imported",
    "group": "one physical grasp (grouped splits); the uuid unless imported",
    "started_utc": "start of the exploratory procedure, ISO 8601",
    "software_version": "haptic version that wrote the grasp",
    "has_kinesthetic": "whether kinesthetic is present",
    "kinesthetic": "(41, 4) float32 degrees: theta_2l, theta_2r, theta_al, theta_ar",
    "has_tactile": "whether tactile is present",
    "tactile": "(21, 28, 50) float32 raw sensor units 0..255, time first",
}


def card(store: DatasetStore, res: ParquetExport, tactile_of: dict, schema, license: str) -> str:
    name = md(store.path.resolve().name)
    lines = [
        "---",
        f"license: {json.dumps(license)}",
        "configs:",
        "- config_name: default",
        "  data_files:",
        "  - split: train",
        f"    path: {DATA_DIR}/*.parquet",
        "tags:",
        "- robotics",
        "- haptics",
        "- tactile",
        "---",
        "",
        f"# Haptic grasps: {name}",
        "",
        f"{res.grasps} grasps of {len(res.objects)} objects recorded with a three-finger "
        "gripper (squeeze-and-release exploratory procedure, Pastor et al., RA-L 2021), "
        f"exported by haptic {__version__} on {datetime.now(UTC).strftime('%Y-%m-%d')}.",
        "",
        f"- licence: {md(license)}",
        f"- fingerprint: `{res.fingerprint}` (SHA-256 over each row's id, label, source, group "
        "and arrays, sorted by grasp id; `haptic pack` of the same grasps states the same one)",
        f"- raw streams: {'included (raw_* columns)' if res.raw else 'not included'}",
        f"- file: `{DATA_DIR}/{DATA_FILE}` ({res.bytes} bytes, zstd)",
        "",
        "## Objects",
        "",
        "| object | grasps | with tactile |",
        "|---|---:|---:|",
    ]
    for label, n in sorted(res.objects.items()):
        lines.append(f"| {md(label)} | {n} | {tactile_of.get(label, 0)} |")
    lines += ["", "## Schema", "", "| column | type | meaning |", "|---|---|---|"]
    for f in schema:
        meaning = _MEANING.get(f.name, "")
        if f.name.endswith("_json"):
            meaning = "JSON object of the grasp file's attribute of that name"
        elif f.name.startswith("raw_"):
            meaning = "raw stream samples, null where the grasp has none"
        lines.append(f"| `{f.name}` | {md(_type_text(f.type), 400)} | {meaning} |")
    lines += [
        "",
        "## Loading",
        "",
        "```python",
        "import numpy as np, pandas as pd",
        f'df = pd.read_parquet("{DATA_DIR}/{DATA_FILE}")',
        'tactile = np.stack([np.stack([np.stack(r) for r in t]) for t in df["tactile"] if t is not None])',
        "",
        "import pyarrow.parquet as pq",
        f'table = pq.read_table("{DATA_DIR}/{DATA_FILE}", columns=["grasp_id", "label", "kinesthetic"])',
        "",
        "import datasets",
        'ds = datasets.load_dataset("parquet", data_dir="THIS_FOLDER", split="train").with_format("numpy")',
        'ds[0]["kinesthetic"].shape  # (41, 4)',
        "```",
        "",
        "Back into a haptic dataset (every row checked): `haptic import parquet THIS_FOLDER -o D`.",
        "",
    ]
    return "\n".join(lines)

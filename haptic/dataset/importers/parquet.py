"""Import a Parquet export (``haptic export --format parquet``) back into a dataset directory.

A Parquet file from elsewhere is untrusted. Before a row group is read, its declared rows
and uncompressed bytes are checked against the limits below (so what it can make us hold
is bounded); every column's Arrow type must be the export's (which fixes every array's
shape); then every row is checked as the grasp reader checks a grasp file (labels,
operators and session ids in printable text, a known source, finite values, tactile in
0..255, unique grasp ids, JSON objects). Any refusal is one line naming the file and the
row, and nothing is written: grasps go into a staging folder that reaches the dataset
only when every row has passed.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ... import __version__
from ...errors import DatasetError
from ...grasp import (
    SOURCES,
    Grasp,
    PotentiometerStream,
    PwmCommandStream,
    ServoStream,
    TactileStream,
)
from ...text import one_line
from .. import schema as S
from ..limits import MAX_ATTR_BYTES, MAX_PACK_ROWS, MAX_RAW_SAMPLES, MAX_TEXT_BYTES
from ..parquet import (
    ARRAY_COLUMNS,
    DATA_DIR,
    JSON_COLUMNS,
    RAW_TRAILING,
    TEXT_COLUMNS,
    arrow_schema,
    raw_column,
    require_pyarrow,
)
from ..reader import grasp_value_problems
from ..store import DatasetStore, name_problem
from .staging import staged_import

#: rows of one row group (the export writes 32) and what its columns may declare
#: uncompressed: 1024 tactile rows are 120 MB; 256 MiB is what one read may hold
MAX_GROUP_ROWS = 1024
MAX_GROUP_BYTES = 256 * 2**20
_STREAMS = {
    "commands": PwmCommandStream,
    "servos": ServoStream,
    "potentiometers": PotentiometerStream,
    "tactile": TactileStream,
}


@dataclass
class ParquetImport:
    source: str
    dest: str
    imported: int = 0
    already_present: int = 0
    objects: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "source": self.source,
            "dest": self.dest,
            "imported": self.imported,
            "already_present": self.already_present,
            "objects": dict(sorted(self.objects.items())),
            "notes": self.notes,
        }


class RowError(Exception):
    """A row refused; the caller adds the file and the row."""


def parquet_files(src: Path) -> list[Path]:
    if src.is_file():
        return [src]
    files = sorted((src / DATA_DIR).glob("*.parquet")) + sorted(src.glob("*.parquet"))
    if not files:
        raise DatasetError(
            f"{src} holds no .parquet file (nor {DATA_DIR}/*.parquet)",
            hint="give the folder 'haptic export --format parquet' wrote",
        )
    return files


def _first_line(exc: BaseException) -> str:
    return one_line(
        str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__, 200
    )


def _columns(pf, path: Path, notes: list[str]) -> list[str]:
    """The columns to read: the export's, each with the export's type; raw ones all or none."""
    expected = arrow_schema(raw=True)
    have = {f.name: f.type for f in pf.schema_arrow}
    base = [f.name for f in arrow_schema(raw=False)]
    raw = [f.name for f in expected if f.name not in base]
    missing = [c for c in base if c not in have]
    if missing:
        raise DatasetError(
            f"{path}: no column {missing[0]!r} ({len(missing)} of the export's columns missing)",
            hint="import only what 'haptic export --format parquet' wrote",
        )
    present_raw = [c for c in raw if c in have]
    if present_raw and len(present_raw) != len(raw):
        gone = next(c for c in raw if c not in have)
        raise DatasetError(
            f"{path}: raw column {gone!r} is missing (the raw columns come together)"
        )
    wanted = base + present_raw
    for name in wanted:
        if have[name] != expected.field(name).type:
            raise DatasetError(
                f"{path}: column {name!r} is {one_line(str(have[name]), 120)}, "
                f"expected {one_line(str(expected.field(name).type), 120)}",
                hint="the arrays must be the export's fixed-shape lists",
            )
    extra = sorted(set(have) - set(expected.names))
    if extra:
        notes.append(f"{path.name}: ignored {len(extra)} unknown column(s): {', '.join(extra[:5])}")
    return wanted


def _check_sizes(pf, path: Path, rows_so_far: int) -> None:
    md = pf.metadata
    if rows_so_far + md.num_rows > MAX_PACK_ROWS:
        raise DatasetError(
            f"{path}: {md.num_rows} rows, more than the {MAX_PACK_ROWS} a dataset may hold here"
        )
    for i in range(md.num_row_groups):
        rg = md.row_group(i)
        declared = sum(max(rg.column(c).total_uncompressed_size, 0) for c in range(rg.num_columns))
        if rg.num_rows > MAX_GROUP_ROWS or declared > MAX_GROUP_BYTES:
            raise DatasetError(
                f"{path}: row group {i} declares {rg.num_rows} rows and {declared} bytes, "
                f"more than {MAX_GROUP_ROWS} rows or {MAX_GROUP_BYTES} bytes",
                hint="write it with smaller row groups (the export writes 32 rows each)",
            )


def _dense(arr, shape: tuple[int, ...], what: str, *, null_rows: bool = True) -> np.ndarray:
    """Nested fixed-size lists -> (len(arr), *shape), whatever lies under null rows (which
    only the outer level may have, and only with ``null_rows``)."""
    start, count, a = arr.offset, len(arr), arr
    for k in shape:
        if a.null_count and (a is not arr or not null_rows):
            raise RowError(f"{what} holds a null inside an array")
        a = a.values.slice(start * k, count * k)
        start, count = a.offset, len(a)
    if a.null_count:
        raise RowError(f"{what} holds a null value")
    return a.to_numpy(zero_copy_only=False).reshape(len(arr), *shape)


def _dense_rows(arr, shape: tuple[int, ...], what: str) -> tuple[np.ndarray, np.ndarray]:
    """(values, valid): the rows that are set, with no null anywhere inside them (under a
    null row Parquet gives back null children, which are not data)."""
    import pyarrow.compute as pc

    valid = arr.is_valid().to_numpy(zero_copy_only=False)
    out = np.zeros((len(arr), *shape), dtype=np.float32)  # the export's resampled arrays
    if valid.any():
        out[valid] = _dense(pc.drop_null(arr), shape, what, null_rows=False)
    return out, valid


def _stream_values(arr, r: int, trailing: tuple[int, ...], what: str) -> np.ndarray | None:
    """Row r of a list-of-samples column, (n, *trailing), or None where null."""
    if not arr[r].is_valid:
        return None
    offsets = arr.offsets.to_numpy()
    lo, hi = int(offsets[r]), int(offsets[r + 1])
    if hi - lo > MAX_RAW_SAMPLES:
        raise RowError(f"{what} has {hi - lo} samples, more than {MAX_RAW_SAMPLES}")
    return _dense(arr.values.slice(lo, hi - lo), trailing, what, null_rows=False)


def _text(col, r: int, name: str, limit: int = MAX_TEXT_BYTES) -> str:
    v = col[r].as_py()
    if v is None:
        raise RowError(f"{name} is null")
    if len(v.encode("utf-8", "surrogatepass")) > limit:
        raise RowError(f"{name} is longer than {limit} bytes")
    return v


def _row(t: dict, r: int, arrays: dict, raw: bool) -> Grasp:
    """Row r of a row group (``t``: column name -> its one Arrow array)."""
    text = {c: _text(t[c], r, c) for c in TEXT_COLUMNS}
    uid = text["grasp_id"]
    if not uid or S.NAME_SEP in uid or "/" in uid or "\\" in uid or uid.startswith("."):
        raise RowError(f"grasp_id {uid[:60]!r} cannot name a grasp file")
    if not text["label"].strip():
        raise RowError("the label is empty")
    for what, col in (("label", "label"), ("operator", "operator"), ("session id", "session_id")):
        problem = name_problem(what, text[col])
        if problem:
            raise RowError(problem)
    if text["source"] not in SOURCES:
        raise RowError(f"source {text['source'][:40]!r} is not one of {', '.join(SOURCES)}")
    meta = {}
    for key, col in zip(S.JSON_ATTRS, JSON_COLUMNS, strict=True):
        try:
            obj = json.loads(_text(t[col], r, col, MAX_ATTR_BYTES))
        except (json.JSONDecodeError, RecursionError):
            raise RowError(f"{col} is not valid JSON") from None
        if not isinstance(obj, dict):
            raise RowError(f"{col} is not a JSON object")
        meta[key] = obj
    values = {}
    for name in ARRAY_COLUMNS:
        flag = t[f"has_{name}"][r].as_py()
        dense, valid = arrays[name]
        if flag is None or bool(flag) != bool(valid[r]):
            raise RowError(f"has_{name} is {flag} but {name} is {'set' if valid[r] else 'null'}")
        values[name] = dense[r].copy() if flag else None
    streams = {}
    if raw:
        for group, fields in S.RAW_STREAMS.items():
            got = {
                f: _stream_values(
                    t[raw_column(group, f)],
                    r,
                    RAW_TRAILING.get((group, f), ()),
                    raw_column(group, f),
                )
                for f, _ in fields
            }
            present = [v is not None for v in got.values()]
            if any(present) and not all(present):
                raise RowError(f"raw {group} has some of its fields null, not all")
            if all(present):
                lengths = {len(v) for v in got.values()}
                if len(lengths) != 1:
                    raise RowError(
                        f"raw {group}'s fields have different sample counts {sorted(lengths)}"
                    )
                streams[S.RAW_GRASP_FIELD[group]] = _STREAMS[group](**got)
    provenance = dict(meta["provenance"])
    if text["group"] != uid:
        provenance["group"] = text["group"]
    g = Grasp(
        label=text["label"],
        uuid=uid,
        source=text["source"],
        started_utc=text["started_utc"],
        session_id=text["session_id"],
        operator=text["operator"],
        kinesthetic=values["kinesthetic"],
        tactile=values["tactile"],
        rig=meta["rig"],
        ep=meta["ep"],
        resample=meta["resample"],
        provenance=provenance,
        software_version=text["software_version"] or __version__,
        notes=meta["notes"],
        **streams,
    )
    problems = grasp_value_problems(g)
    if problems:
        raise RowError(problems[0].message)
    return g


def read_rows(src: Path, notes: list[str]) -> Iterator[tuple[Path, int, Grasp]]:
    """Every grasp of the Parquet files of ``src``, checked; a DatasetError at the first bad row."""
    require_pyarrow()
    import pyarrow.parquet as pq

    seen: dict[str, tuple[Path, int]] = {}
    total = 0
    for path in parquet_files(src):
        try:
            pf = pq.ParquetFile(path, page_checksum_verification=True)
            wanted = _columns(pf, path, notes)
            _check_sizes(pf, path, total)
        except DatasetError:
            raise
        except Exception as exc:  # pyarrow's errors on damaged bytes: ArrowInvalid, OSError, ...
            raise DatasetError(
                f"{path}: not a readable Parquet file ({_first_line(exc)})"
            ) from None
        raw = any(c.startswith("raw_") for c in wanted)
        for i in range(pf.metadata.num_row_groups):
            first = total
            try:
                t = pf.read_row_group(i, columns=wanted)
                t = t.combine_chunks()
                arrays = {}
                for name, shape in ARRAY_COLUMNS.items():
                    col = t.column(name).chunk(0) if t.column(name).num_chunks else None
                    if col is None:
                        arrays[name] = (np.zeros((0, *shape), np.float32), np.zeros(0, bool))
                        continue
                    arrays[name] = _dense_rows(col, shape, name)
            except RowError as exc:
                raise DatasetError(f"{path}: row group {i} (rows from {first}): {exc}") from None
            except Exception as exc:
                raise DatasetError(
                    f"{path}: row group {i} (rows from {first}) cannot be read ({_first_line(exc)})"
                ) from None
            t = {c: (t.column(c).chunk(0) if t.column(c).num_chunks else None) for c in wanted}
            for r in range(pf.metadata.row_group(i).num_rows):
                try:
                    g = _row(t, r, arrays, raw)
                except RowError as exc:
                    raise DatasetError(f"{path}: row {total}: {exc}") from None
                except Exception as exc:  # a value pyarrow decodes but we did not foresee
                    raise DatasetError(
                        f"{path}: row {total}: cannot be read ({_first_line(exc)})"
                    ) from None
                if g.uuid in seen:
                    p0, r0 = seen[g.uuid]
                    raise DatasetError(
                        f"{path}: row {total}: grasp_id {g.uuid} is also row {r0} of {p0}",
                        hint="two rows with one grasp id; nothing was imported",
                    )
                seen[g.uuid] = (path, total)
                yield path, total, g
                total += 1


def import_parquet(
    src: str | os.PathLike,
    dest: str | os.PathLike,
    *,
    progress: Callable[[int, int, str], None] | None = None,
) -> ParquetImport:
    """All or nothing: every row is checked into a staging folder, which then joins ``dest``."""
    root, dest_path = Path(src), Path(dest)
    existing = DatasetStore(dest_path, create=False) if dest_path.exists() else None
    res = ParquetImport(source=str(root), dest=str(dest_path))
    live = {S.uuid_from_file_name(p.name) for p in existing.grasp_paths()} if existing else set()
    with staged_import(dest_path, existing) as store:
        for _, r, g in read_rows(root, res.notes):
            if progress:
                progress(r, 0, g.label)
            if g.uuid in live:
                res.already_present += 1
                continue
            store.write(g)
            res.imported += 1
            res.objects[g.label] = res.objects.get(g.label, 0) + 1
    return res

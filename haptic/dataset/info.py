"""``haptic info``: what a dataset holds, read from the attributes and shapes only (fast)."""

from __future__ import annotations

import json
import os
from collections import Counter
from pathlib import Path

import h5py
import numpy as np

from ..errors import DatasetError
from . import guarded as G
from . import schema as S
from .hdf5io import _str_attr
from .reader import grasp_file_problems, open_h5, packed_file_problems
from .store import DatasetStore


def _json_attr(f: h5py.File, what: str) -> dict:
    try:
        value = json.loads(_str_attr(f.attrs, S.JSON_ATTRS[what], "{}") or "{}")
    except json.JSONDecodeError:
        return {}
    return value if isinstance(value, dict) else {}


def _number(value) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _squeeze_window_s(f: h5py.File) -> float | None:
    """The length of the window the grasp was resampled over (the squeeze: up ramp + hold)."""
    return _number(_json_attr(f, "resample").get("window_duration_s"))


def _ep_duration_s(f: h5py.File) -> float | None:
    """The whole EP's length (approach, squeeze, release): as planned, else the command stream's span."""
    planned = _number(_json_attr(f, "ep").get("duration_s"))
    if planned is not None:
        return planned
    for group in ("commands", "servos"):
        path = f"{S.GROUP_RAW}/{group}/t_s"
        # the layout was checked (grasp_file_problems): these are hard-linked datasets
        if not (G.has(f, S.GROUP_RAW) and G.has(G.child(f, S.GROUP_RAW), group, path[:-4])):
            continue
        g = G.child(f, path[:-4])
        if not G.has(g, "t_s", path):
            continue
        t = G.child(g, "t_s", path)
        shape = G.shape(t, path)
        if len(shape) == 1 and shape[0] >= 2:
            first, last = G.read(t, path, 0), G.read(t, path, -1)
            return float(last - first)
    return None


def _stats(values: list[float]) -> dict:
    if not values:
        return {"count": 0}
    return {
        "count": len(values),
        "min": float(np.min(values)),
        "median": float(np.median(values)),
        "max": float(np.max(values)),
    }


def _shape_key(shape) -> str:
    return "x".join(str(int(s)) for s in shape)


def _summary(records: list[dict], extra: dict) -> dict:
    objects = Counter(r["label"] for r in records)
    tactile_objects = Counter(r["label"] for r in records if "tactile" in r["modalities"])
    kin_objects = Counter(r["label"] for r in records if "kinesthetic" in r["modalities"])
    mods = Counter()
    for r in records:
        m = r["modalities"]
        for x in m:
            mods[x] += 1
        mods["both" if len(m) == 2 else (f"{m[0]}_only" if m else "none")] += 1
    shapes: dict[str, Counter] = {"kinesthetic": Counter(), "tactile": Counter()}
    for r in records:
        for k, v in r["shapes"].items():
            shapes[k][v] += 1
    out = {
        "grasps": len(records),
        "objects": dict(sorted(objects.items())),
        "object_count": len(objects),
        "objects_with_tactile": len(tactile_objects),
        "objects_with_kinesthetic": len(kin_objects),
        "tactile_per_object": dict(sorted(tactile_objects.items())),
        "sessions": dict(sorted(Counter(r["session_id"] or "(none)" for r in records).items())),
        "sources": dict(sorted(Counter(r["source"] for r in records).items())),
        "modalities": dict(sorted(mods.items())),
        "shapes": {k: dict(v) for k, v in shapes.items()},
        "schema_versions": {
            str(k): v for k, v in sorted(Counter(r["schema_version"] for r in records).items())
        },
        # two different lengths, named apart: the squeeze the grasp's arrays cover, and the EP
        "squeeze_window_s": _stats(
            [r["squeeze_window_s"] for r in records if r.get("squeeze_window_s") is not None]
        ),
        "ep_duration_s": _stats(
            [r["ep_duration_s"] for r in records if r.get("ep_duration_s") is not None]
        ),
        # grasps whose squeeze was stopped once sure, and the share of the squeeze they reached
        "stopped_early": _stats(
            [r["stopped_fraction"] for r in records if r.get("stopped_fraction") is not None]
        ),
    }
    out.update(extra)
    return out


def _record_of_file(path: Path) -> dict:
    with open_h5(path) as f, G.naming(path.name):
        problems = [p for p in grasp_file_problems(f) if p.fatal]
        if problems:
            raise problems[0].error(path.name)
        res = G.child(f, S.GROUP_RESAMPLED)
        mods = [m for m in S.MODALITIES if G.has(res, m)]
        from .stopped import read_stop

        stop = read_stop(f, int(G.attr_scalar(f, S.ATTR_SCHEMA_VERSION)))
        return {
            "stopped_fraction": stop.fraction if stop is not None else None,
            "file": path.name,
            "uuid": _str_attr(f.attrs, S.ATTR_UUID),
            "label": _str_attr(f.attrs, S.ATTR_LABEL),
            "source": _str_attr(f.attrs, S.ATTR_SOURCE),
            "session_id": _str_attr(f.attrs, S.ATTR_SESSION_ID),
            "schema_version": int(G.attr_scalar(f, S.ATTR_SCHEMA_VERSION)),
            "modalities": mods,
            "shapes": {m: _shape_key(G.shape(G.child(res, m), m)) for m in mods},
            "squeeze_window_s": _squeeze_window_s(f),
            "ep_duration_s": _ep_duration_s(f),
            "raw_streams": (
                sorted(G.keys(G.child(f, S.GROUP_RAW), S.GROUP_RAW))
                if G.has(f, S.GROUP_RAW)
                else []
            ),
        }


def dataset_info(path: str | os.PathLike, *, list_grasps: bool = False) -> dict:
    p = Path(path)
    if p.is_file():
        return _packed_info(p, list_grasps)
    store = DatasetStore(p, create=False)
    paths = store.grasp_paths()
    if not paths:
        raise DatasetError(
            f"{p} holds no grasp files (*.h5): not a dataset",
            hint="give a dataset directory or a file made by 'haptic pack'",
        )
    records, unreadable = [], []
    for q in paths:
        try:
            records.append(_record_of_file(q))
        except Exception:  # noqa: BLE001 -- a damaged file is counted, validate says why
            unreadable.append(q.name)
    extra = {
        "path": str(p),
        "kind": "directory",
        "unreadable": unreadable,
        "temp_leftovers": len(store.temp_leftovers()),
        "raw_streams": dict(sorted(Counter(s for r in records for s in r["raw_streams"]).items())),
    }
    if list_grasps:
        extra["grasp_list"] = [
            {k: r[k] for k in ("uuid", "label", "file", "source", "modalities", "stopped_fraction")}
            for r in records
        ]
    return _summary(records, extra)


def _packed_info(p: Path, list_grasps: bool) -> dict:
    """Every row checked against its digests (block by block: a few MB at a time), so
    what info describes is what the other commands would read."""
    from .packcheck import verify_packed_file

    with open_h5(p) as f, G.naming(p):
        n, problems = packed_file_problems(f)
        if problems:
            raise problems[0].error(p)
        version = int(G.attr_scalar(f, S.ATTR_SCHEMA_VERSION))
        created = _str_attr(f.attrs, S.ATTR_CREATED_UTC)
        source = _str_attr(f.attrs, S.ATTR_SOURCE_PATH)
        fingerprint = _str_attr(f.attrs, S.ATTR_FINGERPRINT)
        c = verify_packed_file(f, str(p), fingerprint)
    ids, labels, sources = c.ids, c.labels, c.sources
    has_k, has_t = c.has_k.astype(bool), c.has_t.astype(bool)
    records = []
    for i in range(n):
        mods = [m for m, has in (("kinesthetic", has_k[i]), ("tactile", has_t[i])) if has]
        records.append(
            {
                "uuid": ids[i],
                "label": labels[i],
                "source": sources[i],
                "session_id": "",
                "schema_version": version,
                "modalities": mods,
                "squeeze_window_s": None,
                "ep_duration_s": None,
                "shapes": {
                    m: _shape_key(S.KINESTHETIC_SHAPE if m == "kinesthetic" else S.TACTILE_SHAPE)
                    for m in mods
                },
                "file": ids[i],
            }
        )
    extra = {
        "path": str(p),
        "kind": "packed",
        "fingerprint": fingerprint,
        "created_utc": created,
        "packed_from": source,
        "bytes": p.stat().st_size,
    }
    out = _summary(records, extra)
    out.pop("sessions")
    if list_grasps:
        out["grasp_list"] = [
            {k: r[k] for k in ("uuid", "label", "source", "modalities")} for r in records
        ]
    return out

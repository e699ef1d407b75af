"""Curation that cannot lose data: remove, restore, relabel and merge grasps.

Each operation is planned first (every GRASP argument resolved, every refusal raised, nothing
changed yet), shown, and then applied under the dataset's curation lock. Applying moves or
writes one file at a time with atomic renames, so a kill at any point leaves each grasp
whole and live exactly once (or in the trash for ``remove``):

- remove: ``D/x.h5 -> D/.trash/x.h5`` (one rename);
- restore: the reverse, refused when the grasp's uuid is live again;
- relabel: the file copied to a temporary, its label and provenance attributes rewritten
  there (the arrays are not touched, so they stay byte-identical), then ``old -> new name``
  and ``temporary -> new name``: between the two renames the grasp is live once, under its
  new name with its old label, and running the command again finishes it;
- merge: each grasp of A, B, ... written into C through a temporary file; a rerun after a
  kill copies only what is missing.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DatasetError
from ..writes import temp_name
from . import schema as S
from .arrays import grasp_group
from .hdf5io import read_grasp
from .store import DatasetStore, durable_write_bytes, fsync_dir, name_problem
from .trash import (
    Record,
    append_record,
    match,
    move,
    now_utc,
    os_user,
    resolve,
    trash_dir,
    trashed_paths,
)

#: provenance key holding the labels a grasp had before, oldest first
RELABELLED = "relabelled"


@dataclass
class Step:
    """One grasp the plan acts on."""

    uuid: str
    file: str  #: where it is now (file name in its folder)
    to: str  #: where it goes (file name)
    source: str = ""  #: merge: the dataset it comes from
    label_from: str = ""
    label_to: str = ""

    def to_dict(self) -> dict:
        d = {"uuid": self.uuid, "file": self.file, "to": self.to}
        if self.source:
            d["source"] = self.source
        if self.label_from or self.label_to:
            d["label_from"], d["label_to"] = self.label_from, self.label_to
        return d


@dataclass
class Plan:
    action: str  #: remove, restore, relabel, merge
    dataset: str  #: the dataset changed (merge: the output)
    steps: list[Step] = field(default_factory=list)
    #: grasps named but left alone, with why (already labelled so, an identical duplicate)
    unchanged: list[dict] = field(default_factory=list)
    sources: list[str] = field(default_factory=list)
    done: int = 0

    def to_dict(self) -> dict:
        return {
            "action": self.action,
            "dataset": self.dataset,
            **({"sources": self.sources} if self.sources else {}),
            "grasps": [s.to_dict() for s in self.steps],
            "unchanged": self.unchanged,
            "done": self.done,
        }


def _uuid(p: Path) -> str:
    return S.uuid_from_file_name(p.name) or ""


def plan_remove(store: DatasetStore, keys: list[str]) -> Plan:
    paths = resolve(store.grasp_paths(), keys, str(store.path))
    in_trash = {p.name for p in trashed_paths(store)}
    for p in paths:
        if p.name in in_trash:
            raise DatasetError(
                f"{trash_dir(store)} already holds {p.name}",
                hint="restore it or delete that copy by hand first; nothing was changed",
            )
    steps = [
        Step(uuid=_uuid(p), file=p.name, to=f"{trash_dir(store).name}/{p.name}") for p in paths
    ]
    return Plan("remove", str(store.path), steps)


def plan_restore(store: DatasetStore, keys: list[str] | None) -> Plan:
    trashed = trashed_paths(store)
    where = str(trash_dir(store))
    paths = resolve(trashed, keys, where) if keys else trashed
    if not paths:
        raise DatasetError(f"the trash of {store.path} is empty", hint="nothing to restore")
    live = {_uuid(p): p.name for p in store.grasp_paths()}
    for p in paths:
        if _uuid(p) in live:
            raise DatasetError(
                f"cannot restore {p.name}: its uuid is live as {live[_uuid(p)]} in {store.path}",
                hint="remove that one first to swap them; nothing was changed",
            )
    steps = [
        Step(uuid=_uuid(p), file=f"{trash_dir(store).name}/{p.name}", to=p.name) for p in paths
    ]
    return Plan("restore", str(store.path), steps)


def check_label(label: str) -> None:
    """The rule collect applies to a label (a grasp's file is named after it)."""
    if not label.strip():
        raise DatasetError("--object must name the object", hint="nothing was changed")
    problem = name_problem("label", label)
    if problem:
        raise DatasetError(f"--object: {problem}", hint="nothing was changed")


def plan_relabel(store: DatasetStore, keys: list[str], label: str) -> Plan:
    check_label(label)
    plan = Plan("relabel", str(store.path))
    for p in resolve(store.grasp_paths(), keys, str(store.path)):
        g = read_grasp(p, raw=False)
        new_name = S.grasp_file_name(label, g.uuid)
        if g.label == label and new_name == p.name:
            plan.unchanged.append({"uuid": g.uuid, "file": p.name, "why": "already so labelled"})
            continue
        if new_name != p.name and (store.path / new_name).exists():
            raise DatasetError(
                f"cannot relabel {p.name}: {new_name} already exists in {store.path}",
                hint="two files hold one uuid; run 'haptic validate'; nothing was changed",
            )
        plan.steps.append(
            Step(uuid=g.uuid, file=p.name, to=new_name, label_from=g.label, label_to=label)
        )
    return plan


def _data_digest(path: Path) -> str:
    """What makes two files with one uuid the same grasp: every field a result depends on
    (label, source, group, session, the arrays and raw streams), not where or when it was
    copied (provenance paths, software version)."""
    g = read_grasp(path, raw=True)
    h = hashlib.sha256(b"haptic-grasp-data-v1")
    for text in (g.uuid, g.label, g.source, grasp_group(g), g.session_id, g.started_utc):
        h.update(hashlib.sha256(str(text).encode("utf-8", "surrogatepass")).digest())
    arrays = [g.kinesthetic, g.tactile]
    for group, fields in S.RAW_STREAMS.items():
        stream = getattr(g, S.RAW_GRASP_FIELD[group])
        arrays += [None if stream is None else getattr(stream, f) for f, _ in fields]
    for a in arrays:
        if a is None:
            h.update(b"\x00")
            continue
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(hashlib.sha256(a.tobytes()).digest())
    return h.hexdigest()


def _same_grasp(a: Path, b: Path) -> bool:
    if a.stat().st_size == b.stat().st_size and a.read_bytes() == b.read_bytes():
        return True
    return _data_digest(a) == _data_digest(b)


def plan_merge(sources: list[str], dest: str) -> Plan:
    out = Path(dest)
    stores = []
    for src in sources:
        s = DatasetStore(src, create=False)
        if s.path.resolve() == out.resolve() or s.path.resolve() in out.resolve().parents:
            raise DatasetError(
                f"{src}: the output cannot be a source or inside one",
                hint="name a new folder with -o; nothing was changed",
            )
        stores.append(s)
    plan = Plan("merge", str(out), sources=[str(s.path) for s in stores])
    first: dict[str, Path] = {}
    existing = DatasetStore(out, create=False) if out.is_dir() else None
    live = {_uuid(p): p for p in existing.grasp_paths()} if existing else {}
    for s in stores:
        for p in s.grasp_paths():
            read_grasp(p, raw=False)  # a damaged file is refused before anything is written
            uid = _uuid(p)
            seen = first.get(uid) or live.get(uid)
            if seen is None:
                first[uid] = p
                plan.steps.append(Step(uuid=uid, file=p.name, to=p.name, source=str(s.path)))
                continue
            if not _same_grasp(seen, p):
                raise DatasetError(
                    f"two different grasps have uuid {uid}: {seen} and {p}",
                    hint="remove or fix one of them before merging; nothing was written",
                )
            why = "already in the output" if seen is live.get(uid) else f"identical to {seen}"
            plan.unchanged.append({"uuid": uid, "file": str(p), "why": why})
    return plan


def _record(store: DatasetStore, plan: Plan, command: str) -> None:
    append_record(
        store,
        Record(
            action=plan.action,
            grasps=[s.to_dict() for s in plan.steps],
            command=command,
            details={"sources": plan.sources} if plan.sources else {},
        ),
    )


def apply(plan: Plan, *, command: str = "", progress=None) -> Plan:
    """Carry out a plan (the caller holds :func:`trash.curation_lock` on its dataset)."""
    store = DatasetStore(plan.dataset, create=plan.action == "merge")
    if not plan.steps:
        return plan
    _record(store, plan, command)
    for i, step in enumerate(plan.steps):
        if progress:
            progress(i, len(plan.steps), step.file)
        if plan.action in ("remove", "restore"):
            move(store.path / step.file, store.path / step.to)
        elif plan.action == "relabel":
            _relabel_one(store, step, command)
        else:
            _copy_one(store, step)
        plan.done += 1
    if progress:
        progress(len(plan.steps), len(plan.steps), "")
    return plan


def _copy_one(store: DatasetStore, step: Step) -> None:
    src = Path(step.source) / step.file
    try:
        data = src.read_bytes()
        durable_write_bytes(store.path / step.to, data, temp_name=temp_name(step.uuid))
    except OSError as exc:
        raise DatasetError(
            f"cannot copy {src} into {store.path}: {exc.strerror}",
            hint="check free space; what was copied is complete, run merge again to finish",
        ) from None


def _relabel_one(store: DatasetStore, step: Step, command: str) -> None:
    import h5py

    old, new = store.path / step.file, store.path / step.to
    tmp = store.path / temp_name(step.uuid)
    try:
        shutil.copyfile(old, tmp)
        with h5py.File(tmp, "r+") as f:
            text = f.attrs.get(S.JSON_ATTRS["provenance"], "{}")
            prov = json.loads(text.decode() if isinstance(text, bytes) else text or "{}")
            if not isinstance(prov, dict):
                prov = {"value": prov}
            history = prov.get(RELABELLED) if isinstance(prov.get(RELABELLED), list) else []
            history.append(
                {
                    "from": step.label_from,
                    "to": step.label_to,
                    "utc": now_utc(),
                    "user": os_user(),
                    "command": command,
                }
            )
            prov[RELABELLED] = history
            f.attrs[S.ATTR_LABEL] = step.label_to
            f.attrs[S.JSON_ATTRS["provenance"]] = json.dumps(prov, sort_keys=True)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        if new != old:
            move(old, new)  # live once, under the new name, still with the old label
        os.replace(tmp, new)
        fsync_dir(store.path)
    except OSError as exc:
        with _suppress():
            tmp.unlink()
        raise DatasetError(
            f"cannot relabel {old}: {exc.strerror or exc}",
            hint="check free space; the grasp is unchanged or relabelled, never lost",
        ) from None
    except BaseException:
        with _suppress():
            tmp.unlink()
        raise


def _suppress():
    import contextlib

    return contextlib.suppress(OSError)


__all__ = [
    "Plan",
    "Step",
    "apply",
    "check_label",
    "match",
    "plan_merge",
    "plan_relabel",
    "plan_remove",
    "plan_restore",
]

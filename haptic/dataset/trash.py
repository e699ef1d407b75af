"""A dataset's trash: grasps removed by ``haptic remove`` wait in ``D/.trash/`` to be restored.

Every move is one ``os.replace`` between ``D`` and ``D/.trash`` (the same file system, so a
rename, atomic on POSIX and Windows), and both folders are fsynced after it: a kill at any
moment leaves each grasp either in place or in the trash, never lost and never two live
copies. ``D/.trash/`` is a folder whose name starts with a dot, so every reader of the
dataset (``DatasetStore.grasp_paths`` lists plain files of ``D`` only) ignores it.

``D/.trash/log.jsonl`` records who did what and when (the OS user, the host, the UTC time,
the command line, the grasps). A record is written before the files move, and the log is
rewritten whole through a temporary file, so it is never half a line: every grasp in the
trash has the record that put it there. The folder's contents, not the log, say where a
grasp is now (a record of a command killed half-way names grasps it never moved).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import getpass
import json
import os
import socket
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import DatasetError
from . import schema as S
from .store import DatasetStore, durable_write_bytes, fsync_dir

TRASH_DIR = ".trash"
LOG_NAME = "log.jsonl"
#: a log bigger than this is refused rather than read whole (a record is about 1 kB)
MAX_LOG_BYTES = 64 * 2**20


@dataclass(frozen=True)
class GraspRef:
    """One grasp file a curation command acts on."""

    uuid: str
    file: str  #: its file name (in the dataset or its trash)

    def to_dict(self) -> dict:
        return {"uuid": self.uuid, "file": self.file}


@dataclass
class Record:
    """One entry of the trash log."""

    action: str
    grasps: list[dict]
    command: str = ""
    user: str = ""
    host: str = ""
    utc: str = ""
    details: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "action": self.action,
            "utc": self.utc,
            "user": self.user,
            "host": self.host,
            "command": self.command,
            "grasps": self.grasps,
            **({"details": self.details} if self.details else {}),
        }


def os_user() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):  # no USER and no passwd entry (a container)
        return f"uid {os.getuid()}" if hasattr(os, "getuid") else "unknown"


def now_utc() -> str:
    return dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def trash_dir(store: DatasetStore) -> Path:
    return store.path / TRASH_DIR


def trashed_paths(store: DatasetStore) -> list[Path]:
    """The grasp files in the trash, sorted by name."""
    d = trash_dir(store)
    if not d.is_dir():
        return []
    return sorted(
        p
        for p in d.iterdir()
        if p.name.endswith(S.GRASP_SUFFIX) and not p.name.startswith(".") and p.is_file()
    )


def match(paths: list[Path], key: str, where: str) -> Path:
    """The one path of ``paths`` that ``key`` names (file name, stem, uuid or unique uuid
    prefix), as ``haptic show`` resolves a GRASP; a DatasetError otherwise."""
    key = os.fspath(key)
    if "/" in key or os.sep in key:  # a path names that very file, not its namesake here
        target = Path(key).resolve()
        hits = [p for p in paths if p.resolve() == target]
    else:
        hits = [p for p in paths if p.name == key or p.stem == key]
        hits = hits or [p for p in paths if (S.uuid_from_file_name(p.name) or "").startswith(key)]
    if not key or not hits:
        raise DatasetError(
            f"no grasp {key!r} in {where}",
            hint="give a uuid, a unique uuid prefix or a file name "
            "('haptic info DATASET --grasps' lists them); nothing was changed",
        )
    if len(hits) > 1:
        raise DatasetError(
            f"{key!r} matches {len(hits)} grasps in {where}",
            hint="give more characters of the uuid; nothing was changed",
        )
    return hits[0]


def resolve(paths: list[Path], keys: list[str], where: str) -> list[Path]:
    """Every key resolved before anything changes (duplicates once, in the keys' order)."""
    out: list[Path] = []
    for k in keys:
        p = match(paths, k, where)
        if p not in out:
            out.append(p)
    return out


def ref_of(path: Path) -> GraspRef:
    return GraspRef(uuid=S.uuid_from_file_name(path.name) or "", file=path.name)


@contextlib.contextmanager
def curation_lock(store: DatasetStore) -> Iterator[None]:
    """One curation command at a time on a dataset, where the OS has advisory locks: an
    flock on the dataset folder itself, so that taking it creates no file."""
    try:
        import fcntl
    except ImportError:  # Windows: no advisory lock; the moves are still atomic
        yield
        return
    try:
        fd = os.open(store.path, os.O_RDONLY)
    except OSError:  # a folder that cannot be opened: the moves are still atomic
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise DatasetError(
                f"another curation command is working on {store.path}",
                hint="wait for it to finish, then run this again; nothing was changed",
            ) from None
        yield
    finally:
        os.close(fd)


def _mkdir(d: Path, parent: Path) -> None:
    if d.is_dir():
        return
    try:
        d.mkdir()
    except FileExistsError:
        if not d.is_dir():
            raise DatasetError(
                f"{d} is not a folder", hint="move that file away; nothing was changed"
            ) from None
        return
    except OSError as exc:
        raise DatasetError(
            f"cannot create {d}: {exc.strerror}", hint="check permissions; nothing was changed"
        ) from None
    fsync_dir(parent)


def read_log(store: DatasetStore) -> list[dict]:
    """The records of the trash log (an unreadable line is skipped, not fatal)."""
    path = trash_dir(store) / LOG_NAME
    if not path.is_file():
        return []
    out = []
    for line in _log_bytes(path).decode("utf-8", "replace").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict):
            out.append(rec)
    return out


def _log_bytes(path: Path) -> bytes:
    try:
        size = path.stat().st_size
        if size > MAX_LOG_BYTES:
            raise DatasetError(
                f"{path} is {size} bytes, more than {MAX_LOG_BYTES}",
                hint="move the old log aside (it is only a history); nothing was changed",
            )
        return path.read_bytes()
    except FileNotFoundError:
        return b""
    except OSError as exc:
        raise DatasetError(f"cannot read {path}: {exc.strerror}") from None


def append_record(store: DatasetStore, record: Record) -> None:
    """Append one line to the log: the whole log rewritten through a temporary file, so a
    kill leaves the old log or the new one (the caller holds the curation lock)."""
    d = trash_dir(store)
    _mkdir(d, store.path)
    path = d / LOG_NAME
    record.user = record.user or os_user()
    record.host = record.host or socket.gethostname()
    record.utc = record.utc or now_utc()
    old = _log_bytes(path)
    if old and not old.endswith(b"\n"):
        old += b"\n"
    line = json.dumps(record.to_dict(), ensure_ascii=True, sort_keys=True).encode() + b"\n"
    try:
        durable_write_bytes(path, old + line, overwrite=True)
    except OSError as exc:
        raise DatasetError(
            f"cannot write {path}: {exc.strerror}", hint="check free space; nothing was changed"
        ) from None


def move(src: Path, dest: Path) -> None:
    """One grasp file from one folder to the other, refusing to overwrite."""
    if dest.exists():
        raise DatasetError(
            f"{dest} already exists",
            hint="move it away (or restore/remove it first); it was left as it is",
        )
    try:
        os.replace(src, dest)
    except OSError as exc:
        raise DatasetError(f"cannot move {src} to {dest}: {exc.strerror}") from None
    fsync_dir(dest.parent)
    fsync_dir(src.parent)

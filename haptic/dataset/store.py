"""The dataset directory: one file per grasp, each written so that a crash loses nothing.

A grasp reaches its final name only once its bytes are on the disk: it is written to a
uniquely named temporary file in the same directory, flushed and fsynced, renamed with
``os.replace`` (atomic on POSIX and Windows), and the directory is fsynced so the rename
itself survives a power cut. A SIGKILL at any moment leaves either the complete file or a
temporary leftover (``.tmp-*.part``) that ``validate`` reports and ``haptic clean`` removes;
never a half-written grasp under a final name. Temporary and final names both carry the
uuid (and the temporary one the pid and a random token), so any number of processes can
write into one directory at once.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path

from ..errors import DatasetError
from ..grasp import Grasp
from ..procs import pid_alive
from ..text import unsafe_char
from ..writes import host_tag, temp_name, temp_writer
from . import schema as S
from .hdf5io import encode_grasp, read_grasp, write_grasp_file

__all__ = [
    "DatasetStore",
    "read_grasp",
    "write_grasp_file",
    "fsync_dir",
    "durable_write_bytes",
    "MAX_NAME_CHARS",
    "name_problem",
    "check_names",
]

#: Longest label, operator and session id, in characters. A grasp's file is named
#: ``<label>--<uuid>.h5`` (41 characters beside the label) and most file systems refuse a
#: name over 255 bytes, so a long label fails only when the grasp is written, after its EP.
#: 100 leaves room for that and for the copies tools make (``.bak``, an archive's prefix);
#: operators and session ids get the same limit, as the attributes beside the label.
MAX_NAME_CHARS = 100


def name_problem(what: str, text: str) -> str | None:
    """Why ``text`` cannot be a grasp's ``what`` (label, operator, session id); None when it can."""
    if len(text) > MAX_NAME_CHARS:
        return (
            f"the {what} is {len(text)} characters long; at most {MAX_NAME_CHARS} "
            f"(the label names each grasp's file)"
        )
    bad = unsafe_char(text)  # the one rule for what text may reach a screen as it is
    if bad is not None:
        return f"the {what} contains control character {bad!r}; use printable text"
    return None


def check_names(label: str, operator: str = "", session_id: str = "") -> None:
    """Refuse, before an EP, a label, operator or session id that no grasp could be stored with."""
    for what, text in (("label", label), ("operator", operator), ("session id", session_id)):
        problem = name_problem(what, text)
        if problem:
            raise DatasetError(
                f"{problem}: {text[:40]!r}{'...' if len(text) > 40 else ''}",
                hint="shorten it; nothing was recorded",
            )


def fsync_dir(path: Path) -> None:
    """Make a rename in ``path`` durable (a no-op where directories cannot be opened)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _temp_name(uuid: str) -> str:
    return temp_name(uuid)


def durable_write_bytes(
    final: Path, data: bytes, *, temp_name: str | None = None, overwrite: bool = False
) -> Path:
    """Write ``data`` to ``final`` through a temporary file in the same directory."""
    final = Path(final)
    directory = final.parent
    tmp = directory / (temp_name or _temp_name(final.stem))
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o644)
    try:
        try:
            view = memoryview(data)
            while view:
                n = os.write(fd, view)
                view = view[n:]
            os.fsync(fd)
        finally:
            os.close(fd)
        if not overwrite and final.exists():
            raise DatasetError(
                f"{final} already exists", hint="a grasp with this uuid is already stored"
            )
        os.replace(tmp, final)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_dir(directory)
    return final


def _writer_alive(name: str) -> bool:
    """Whether the writer named in a temporary file's name may still be running: its pid is
    alive here, or the name says another host wrote it (that host's pids are not ours to
    judge). A name that says no pid belongs to no live writer."""
    pid, host = temp_writer(name)
    if pid is None:
        return False
    if host is not None and host != host_tag():
        return True
    return pid != os.getpid() and pid_alive(pid)


class DatasetStore:
    """A dataset directory of grasp files."""

    def __init__(self, path: str | os.PathLike, *, create: bool = True) -> None:
        self.path = Path(path)
        if self.path.exists() and not self.path.is_dir():
            raise DatasetError(
                f"{self.path} is a file, not a dataset directory",
                hint="a packed dataset is read-only; write into a directory",
            )
        if not self.path.exists():
            if not create:
                raise DatasetError(f"dataset {self.path} does not exist")
            try:
                self.path.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise DatasetError(
                    f"cannot create dataset directory {self.path}: {exc.strerror}"
                ) from None

    def path_for(self, grasp: Grasp) -> Path:
        return self.path / S.grasp_file_name(grasp.label, grasp.uuid)

    def write(self, grasp: Grasp) -> Path:
        """Store one grasp durably; returns its final path. Refuses to overwrite a grasp."""
        check_names(grasp.label, grasp.operator, grasp.session_id)
        data = encode_grasp(grasp)
        final = self.path_for(grasp)
        if final.exists():
            raise DatasetError(
                f"{final} already exists", hint="a grasp with this uuid is already stored"
            )
        try:
            return durable_write_bytes(final, data, temp_name=_temp_name(grasp.uuid))
        except OSError as exc:
            raise DatasetError(
                f"cannot write grasp {grasp.uuid} into {self.path}: {exc.strerror or exc}",
                hint="check free space and permissions",
            ) from None

    def grasp_paths(self) -> list[Path]:
        """The grasp files (``*.h5``, not temporaries), sorted by name."""
        return sorted(
            p
            for p in self.path.iterdir()
            if p.name.endswith(S.GRASP_SUFFIX) and not p.name.startswith(".") and p.is_file()
        )

    def other_files(self) -> list[Path]:
        """Files that are neither grasps nor temporaries (e.g. a stray desktop.ini)."""
        return sorted(
            p
            for p in self.path.iterdir()
            if p.is_file() and not p.name.endswith(S.GRASP_SUFFIX) and not S.is_temp_name(p.name)
        )

    def find(self, key: str | os.PathLike) -> Path:
        """A grasp by file name, path, uuid, or unique uuid prefix."""
        key = os.fspath(key)
        p = Path(key)
        if p.is_file():
            return p
        if (self.path / key).is_file():
            return self.path / key
        hits = [
            g
            for g in self.grasp_paths()
            if (S.uuid_from_file_name(g.name) or "").startswith(key) or g.stem == key
        ]
        if len(hits) == 1:
            return hits[0]
        if not hits:
            raise DatasetError(
                f"no grasp {key!r} in {self.path}",
                hint="give a uuid, a unique uuid prefix, or a file name ('haptic info DATASET --grasps' lists them)",
            )
        raise DatasetError(
            f"{key!r} matches {len(hits)} grasps in {self.path}",
            hint="give more characters of the uuid",
        )

    def read(self, path_or_uuid: str | os.PathLike, *, raw: bool = True) -> Grasp:
        return read_grasp(self.find(path_or_uuid), raw=raw)

    def temp_leftovers(self) -> list[Path]:
        return sorted(p for p in self.path.iterdir() if S.is_temp_name(p.name))

    def removable_leftovers(self, *, include_live: bool = False) -> list[Path]:
        """The temporaries whose writer is gone (all of them with ``include_live``)."""
        return [p for p in self.temp_leftovers() if include_live or not _writer_alive(p.name)]

    def remove_leftovers(self, *, include_live: bool = False) -> list[Path]:
        """Delete temporary files of interrupted writes; those of a writer still running on
        this host (its pid in the name is alive) are kept unless ``include_live``."""
        removed = []
        for p in self.temp_leftovers():
            if not include_live and _writer_alive(p.name):
                continue
            try:
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p)  # an interrupted import's staging folder
                else:
                    p.unlink()
            except FileNotFoundError:
                continue
            except OSError as exc:
                raise DatasetError(f"cannot remove {p}: {exc.strerror}") from None
            removed.append(p)
        if removed:
            fsync_dir(self.path)
        return removed

"""Output files that appear whole or not at all, and failures that say so in one line.

Everything haptic writes for a person (packs, bundles, figures, reports) is written to a
temporary file in the same folder and renamed over the final name only when complete, so
a full disk, a quota or a read-only folder leaves the old file (or none) and no partial
one, and the error names the path. Temporary names carry the writer's pid and a tag of
its host, so ``haptic clean`` can tell a live writer's file from a leftover.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import secrets
import socket
from collections.abc import Iterator
from pathlib import Path

from .errors import HapticError

#: the same pattern as the dataset store's (haptic.dataset.schema.TEMP_PREFIX/SUFFIX)
TEMP_PREFIX = ".tmp-"
TEMP_SUFFIX = ".part"
#: tokens of the current pattern start with this letter, then 4 hex of the host, 4 random
_HOST_TOKEN = "h"


def host_tag() -> str:
    return hashlib.sha256(socket.gethostname().encode("utf-8", "replace")).hexdigest()[:4]


def temp_name(stem: str) -> str:
    """``.tmp-<stem>.<pid>.h<host><random>.part``."""
    return f"{TEMP_PREFIX}{stem}.{os.getpid()}.{_HOST_TOKEN}{host_tag()}{secrets.token_hex(2)}{TEMP_SUFFIX}"


def temp_writer(name: str) -> tuple[int | None, str | None]:
    """(pid, host tag) of the writer of a temporary file, None where the name does not say.

    Understands every pattern haptic has written: ``.tmp-<stem>.<pid>.h<host><rand>.part``,
    the store's ``.tmp-<uuid>.<pid>.<8 hex>.part`` and the old pack's ``.tmp-<name>.<pid>.part``.
    """
    if not (name.startswith(TEMP_PREFIX) and name.endswith(TEMP_SUFFIX)):
        return None, None
    parts = name[len(TEMP_PREFIX) : -len(TEMP_SUFFIX)].split(".")
    if len(parts) >= 3 and parts[-2].isdigit() and len(parts[-2]) < 10:
        token = parts[-1]
        host = token[1:5] if token.startswith(_HOST_TOKEN) and len(token) == 9 else None
        return int(parts[-2]), host
    if len(parts) >= 2 and parts[-1].isdigit() and len(parts[-1]) < 10:
        return int(parts[-1]), None
    return None, None


def describe_os_error(exc: OSError) -> str:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return "the disk is full (or the quota is used up)"
    if exc.errno == errno.EFBIG:
        return "the file is larger than this process may write (ulimit -f)"
    if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        return "the folder is read-only or not writable"
    return exc.strerror or str(exc).splitlines()[0][:120]


def write_error(
    path: str | os.PathLike, exc: OSError, cls: type[HapticError] = HapticError, what: str = ""
) -> HapticError:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        hint = "free some space or choose another folder"
    elif exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        hint = "choose a folder you can write to"
    else:
        hint = "check the output path"
    return cls(
        f"cannot write {what + ' ' if what else ''}{path}: {describe_os_error(exc)}; nothing was written",
        hint=hint,
    )


@contextlib.contextmanager
def output_path(
    final: str | os.PathLike, cls: type[HapticError] = HapticError, what: str = ""
) -> Iterator[Path]:
    """A temporary path next to ``final`` for the caller to write; renamed over ``final``
    when the block ends normally, removed on any error (an OSError becomes ``cls``)."""
    final = Path(final)
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise write_error(final, exc, cls, what) from None
    tmp = final.parent / temp_name(final.name)
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, final)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise write_error(final, exc, cls, what) from None
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)

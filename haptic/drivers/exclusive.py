"""One session per device: an exclusive lock on its descriptor, and a note naming the holder.

The serial drivers open their port with pyserial's ``exclusive=True``, which takes an
``flock(LOCK_EX | LOCK_NB)`` on the descriptor before the port is configured, so a second
opener fails before a byte reaches the device or its settings change. The lock is the
truth: the kernel drops it when the holder closes the port or dies, whatever the holder
left behind. What it cannot say is *who* holds it, so the holder also writes a small note
(:func:`hold`), keyed by the device's real path, in a per-user directory; a refused opener
reads it back (:func:`in_use_message`). A note is believed only while its process lives and
(where ``/proc/locks`` is readable) holds a lock on that very device; a stale one (a killed
session) is ignored, and without a note the holder is looked up in ``/proc/locks`` and
``/proc/PID/cmdline``.
"""

from __future__ import annotations

import errno
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

from ..procs import pid_alive

#: errno of a refused non-blocking flock
_LOCK_BUSY = (errno.EAGAIN, errno.EWOULDBLOCK, errno.EACCES)
PROC_LOCKS = Path("/proc/locks")


def lock_dir() -> Path:
    """Where this user's notes live: ``$XDG_RUNTIME_DIR/haptic-locks``, else under /tmp."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and os.path.isdir(runtime):
        return Path(runtime) / "haptic-locks"
    return Path(tempfile.gettempdir()) / f"haptic-locks-{os.getuid()}"


def note_path(port: str) -> Path:
    return lock_dir() / (quote(os.path.realpath(port), safe="") + ".json")


def command_name(argv: list[str]) -> str:
    """``haptic collect`` from ``[".../haptic", "collect", "--object", ...]`` (and from
    ``python -m haptic collect ...``): the program and its subcommand words."""
    if not argv:
        return "another program"
    name, args = os.path.basename(argv[0]), list(argv[1:])
    if name.startswith("python") and args[:1] == ["-m"] and len(args) > 1:
        name, args = args[1], args[2:]
    elif name == "__main__.py":
        name = os.path.basename(os.path.dirname(argv[0])) or name
    while args and args[0].startswith("-"):  # global options before the subcommand
        args.pop(0)
    words = []
    for a in args[:3]:
        if a.startswith("-") or "/" in a:
            break
        words.append(a)
    return " ".join([name, *words])


@dataclass(frozen=True)
class Holder:
    pid: int
    command: str
    since_s: float | None = None  #: epoch seconds, from the holder's note

    def describe(self) -> str:
        text = f"{self.command}, pid {self.pid}"
        if self.since_s is not None:
            then = time.localtime(self.since_s)
            fmt = "%H:%M" if then[:3] == time.localtime()[:3] else "%Y-%m-%d %H:%M"
            text += f", since {time.strftime(fmt, then)}"
        return text


class Hold:
    """This process's note for a device it holds; :meth:`release` when the port closes."""

    def __init__(self, port: str, command: str | None = None) -> None:
        self.path = note_path(port)
        self.pid = os.getpid()
        note = {
            "pid": self.pid,
            "command": command or command_name(sys.argv),
            "since_s": time.time(),
            "device": os.path.realpath(port),
        }
        try:
            self.path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
            tmp = self.path.with_name(f".{self.path.name}.{self.pid}")
            tmp.write_text(json.dumps(note), encoding="utf-8")
            os.replace(tmp, self.path)
        except OSError:
            pass  # the note only names the holder; the lock works without it

    def release(self) -> None:
        try:
            if json.loads(self.path.read_text(encoding="utf-8")).get("pid") == self.pid:
                self.path.unlink()
        except (OSError, ValueError, AttributeError):
            pass


def hold(port: str) -> Hold | None:
    """After the port was opened with its lock: the note naming this process (or None for a
    port that is not a local device, e.g. a pyserial ``socket://`` URL)."""
    if not _local_device(port):
        return None
    return Hold(port)


def _local_device(port: str) -> bool:
    return "://" not in port and os.path.exists(port)


def is_lock_refusal(exc: BaseException) -> bool:
    """True for pyserial's error when ``exclusive=True`` found the port locked."""
    return getattr(exc, "errno", None) in _LOCK_BUSY and "lock" in str(exc).lower()


def holder(port: str) -> Holder | None:
    """Who holds ``port``'s lock, as far as can be told (None: unknown)."""
    try:
        st = os.stat(os.path.realpath(port))
    except OSError:
        return None
    lockers = _flock_pids(st.st_dev, st.st_ino)
    note = _read_note(port)
    if note is not None and pid_alive(note.pid) and (lockers is None or note.pid in lockers):
        return note
    for pid in lockers or ():
        if pid_alive(pid):
            return Holder(pid, _command_of(pid))
    return None


def in_use_message(port: str) -> str:
    """``/dev/ttyUSB0 is in use by haptic collect, pid 4242, since 14:03``."""
    h = holder(port)
    return f"{port} is in use by {h.describe() if h else 'another program'}"


def _read_note(port: str) -> Holder | None:
    try:
        d = json.loads(note_path(port).read_text(encoding="utf-8"))
        return Holder(int(d["pid"]), str(d["command"]), float(d["since_s"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _flock_pids(dev: int, ino: int) -> set[int] | None:
    """Pids holding an flock on that inode, from /proc/locks; None when it cannot be read."""
    key = f"{os.major(dev):02x}:{os.minor(dev):02x}:{ino}"
    try:
        lines = PROC_LOCKS.read_text().splitlines()
    except OSError:
        return None
    pids = set()
    for line in lines:
        f = line.split()
        # "1: FLOCK  ADVISORY  WRITE 4242 00:19:5 0 EOF" (blocked waiters are "1: -> FLOCK ...")
        if len(f) >= 6 and f[1] == "FLOCK" and f[5] == key:
            try:
                pids.add(int(f[4]))
            except ValueError:
                pass
    return pids
    return True


def _command_of(pid: int) -> str:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return "another program"
    return command_name([a.decode("utf-8", "replace") for a in raw.split(b"\0") if a])

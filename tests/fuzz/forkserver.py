"""One pre-imported Python process that forks a real child per command.

Importing torch, h5py and matplotlib costs seconds; a fuzz case costs far less. So the
runner imports them once and forks: each child runs the click CLI exactly as
``python -m haptic ARGS`` would (an uncaught exception prints its traceback and exits 1),
with stdin from /dev/null, stdout and stderr to files, its own exit code or signal, and its
own peak resident memory and CPU time from ``os.wait4``. A child still running after the
hang limit is killed (SIGKILL) and reported as such.

The parent never runs torch code itself: a thread pool started before fork() would be
unusable in the children.
"""

from __future__ import annotations

import os
import resource
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

#: a child's address space is capped here, above what the imports already map, so a
#: runaway allocation ends in MemoryError (a finding) instead of taking the machine down
ADDRESS_SPACE_HEADROOM_BYTES = 4 * 2**30


def preimport() -> None:
    """Import what the commands import, so that a child starts warm."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    os.environ.setdefault("COLUMNS", "200")
    import h5py  # noqa: F401
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401
    import numpy  # noqa: F401
    import scipy.io  # noqa: F401
    import torch  # noqa: F401

    import haptic.classify.bundle  # noqa: F401
    import haptic.cli  # noqa: F401
    import haptic.dataset.pack  # noqa: F401


@dataclass
class ChildResult:
    exit_code: int | None  #: None when a signal ended it
    signal: int | None
    killed_after_hang: bool
    peak_rss_bytes: int
    cpu_s: float
    wall_s: float
    stdout: str
    stderr: str


def _vm_size_bytes() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


def _child_run_cli(args: list[str]) -> int:
    from haptic.cli import cli

    try:
        cli.main(args=args, prog_name="haptic", standalone_mode=True)
    except SystemExit as exc:
        code = exc.code
        if code is None:
            return 0
        if isinstance(code, int):
            return code
        print(code, file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BaseException:
        import traceback

        traceback.print_exc()
        return 1
    return 0


def run_child(
    fn,
    *,
    cwd: Path,
    out_path: Path,
    err_path: Path,
    hang_s: float,
    env: dict[str, str] | None = None,
    address_space_bytes: int | None = None,
    cpu_limit_s: float | None = None,
) -> ChildResult:
    """Run ``fn()`` (returning an exit code) in a forked child; wait at most ``hang_s``
    wall seconds; past ``cpu_limit_s`` CPU seconds the kernel ends it with SIGXCPU."""
    sys.stdout.flush()
    sys.stderr.flush()
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:  # the child: never returns
        code = 70
        try:
            os.setsid()
            os.chdir(cwd)
            for k, v in (env or {}).items():
                os.environ[k] = v
            fd_in = os.open(os.devnull, os.O_RDONLY)
            fd_out = os.open(out_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            fd_err = os.open(err_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(fd_in, 0)
            os.dup2(fd_out, 1)
            os.dup2(fd_err, 2)
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            limit = address_space_bytes
            if limit is None:
                limit = _vm_size_bytes() + ADDRESS_SPACE_HEADROOM_BYTES
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
            resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
            if cpu_limit_s is not None:
                soft = int(cpu_limit_s + 0.999)
                resource.setrlimit(resource.RLIMIT_CPU, (soft, soft + 5))
            code = fn()
        except BaseException:
            import traceback

            traceback.print_exc()
            code = 1
        finally:
            try:
                sys.stdout.flush()
                sys.stderr.flush()
            except BaseException:
                pass
            os._exit(code if isinstance(code, int) and 0 <= code < 256 else 1)
    killed = False
    try:
        while True:
            wpid, status, ru = os.wait4(pid, os.WNOHANG)
            if wpid == pid:
                break
            if time.monotonic() - t0 > hang_s:
                _kill_group(pid)
                killed = True
                wpid, status, ru = os.wait4(pid, 0)
                break
            time.sleep(0.02)
    except BaseException:
        # the runner itself stops (Ctrl-C, SIGTERM): no child may outlive it
        _kill_group(pid)
        os.wait4(pid, 0)
        raise
    wall = time.monotonic() - t0
    code = os.waitstatus_to_exitcode(status)
    return ChildResult(
        exit_code=code if code >= 0 else None,
        signal=-code if code < 0 else None,
        killed_after_hang=killed,
        peak_rss_bytes=ru.ru_maxrss * 1024,
        cpu_s=ru.ru_utime + ru.ru_stime,
        wall_s=wall,
        stdout=_read(out_path),
        stderr=_read(err_path),
    )


def _kill_group(pid: int) -> None:
    try:
        os.killpg(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _read(p: Path, limit: int = 1 << 20) -> str:
    with open(p, "rb") as fh:
        data = fh.read(limit)
    return data.decode("utf-8", "replace")


def run_cli(args: list[str], **kw) -> ChildResult:
    """``haptic ARGS`` in a forked child."""
    return run_child(lambda: _child_run_cli([str(a) for a in args]), **kw)

"""A real-time scheduling class for the threads that must keep time, where the system allows.

On a busy machine the servo loop is starved by the scheduler, not by its own work. On the
project's 2-core VM at load 10, with two CPU-bound processes in the same session, the EP
thread of ``haptic collect`` asked for 3-8 ms sleeps and woke 60-80 ms later, and once sat
199 ms between two packets while using no CPU: past the servos' 100 ms Bus Watchdog. Linux
shares the CPUs between sessions first (autogroups), so a lower nice value hardly helps a
thread whose session also runs the heavy work; the real-time class does: a 5 ms sleep beside
two burners overshot by 40 ms at the 99th percentile (88 ms at most) in the normal class and
by 0.1 ms (0.2 ms) in ``SCHED_FIFO`` (benchmarks/wakeup_latency.py, docs/benchmarks.md).

So the EP's control loop and the virtual servos' thread ask for ``SCHED_FIFO`` at a low
real-time priority (:data:`TIMING_RT_PRIORITY`; the kernel's own threads run at 50 and 99),
not inherited by children; failing that, nice :data:`TIMING_NICE`; failing that, nothing
changes and the log says so once. Both threads sleep most of every 10 ms step, and the
kernel keeps 5 % of each CPU for the normal class anyway (``sched_rt_runtime_us``). The real-
time class needs root, CAP_SYS_NICE or an ``rtprio`` allowance in /etc/security/limits.conf
(docs/acquisition.md).
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import threading
from collections.abc import Iterator

log = logging.getLogger(__name__)

TIMING_RT_PRIORITY = 10
TIMING_NICE = -10
_told = False


def _supported() -> bool:
    # per thread only on Linux; elsewhere these calls would change the whole process
    return sys.platform == "linux" and hasattr(os, "sched_setscheduler")


def raise_this_thread() -> str:
    """This thread to ``SCHED_FIFO``, else to nice :data:`TIMING_NICE`; what it got:
    "fifo", "nice" or "" (nothing allowed)."""
    global _told
    if not _supported():
        return ""
    if os.sched_getscheduler(0) == os.SCHED_FIFO:
        return "fifo"
    policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
    try:
        os.sched_setscheduler(0, policy, os.sched_param(TIMING_RT_PRIORITY))
        return "fifo"
    except OSError as fifo_exc:
        tid = threading.get_native_id()
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) > TIMING_NICE:
                os.setpriority(os.PRIO_PROCESS, tid, TIMING_NICE)
            return "nice"
        except OSError:
            if not _told:
                _told = True
                log.info(
                    "cannot raise the scheduling priority of %s (%s); on a busy machine its "
                    "timing may suffer",
                    threading.current_thread().name,
                    fifo_exc.strerror or fifo_exc,
                )
            return ""


@contextlib.contextmanager
def raised_priority() -> Iterator[str]:
    """This thread raised for the block (:func:`raise_this_thread`), as before after it."""
    if not _supported():
        yield ""
        return
    tid = threading.get_native_id()
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    nice = os.getpriority(os.PRIO_PROCESS, tid)
    got = raise_this_thread()
    try:
        yield got
    finally:
        with contextlib.suppress(OSError):  # going back down is always allowed
            if got == "fifo" and policy != os.SCHED_FIFO:
                os.sched_setscheduler(0, policy, param)
            if os.getpriority(os.PRIO_PROCESS, tid) != nice:
                os.setpriority(os.PRIO_PROCESS, tid, nice)

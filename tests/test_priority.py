"""The threads that keep time (the EP loop, the virtual servos) run in the real-time class
where the system allows it, and the EP thread is back in its own class after the EP."""

from __future__ import annotations

import os
import sys
import threading
from pathlib import Path

import pytest

from haptic.priority import TIMING_RT_PRIORITY, raised_priority

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="per-thread scheduling: Linux")


def _fifo_allowed() -> bool:
    out = []

    def probe():  # in a thread of its own: nothing of the test's thread changes
        with raised_priority() as got:
            out.append(got)

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    return out == ["fifo"]


def test_raised_for_the_block_and_as_before_after():
    policy, nice = os.sched_getscheduler(0), os.getpriority(os.PRIO_PROCESS, 0)
    with raised_priority() as got:
        if got == "fifo":
            assert os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0) == (
                os.SCHED_FIFO
            )
            assert os.sched_getparam(0).sched_priority == TIMING_RT_PRIORITY
        elif got == "nice":
            assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) < nice
    assert os.sched_getscheduler(0) == policy
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == nice


@pytest.mark.skipif(not _fifo_allowed(), reason="SCHED_FIFO is not allowed to this user")
def test_the_virtual_servo_thread_runs_in_the_real_time_class():
    from haptic.virtual.rig import VirtualRig

    def fifo_tasks(pid: int) -> list[int]:
        out = []
        for t in Path(f"/proc/{pid}/task").iterdir():
            try:
                policy = os.sched_getscheduler(int(t.name)) & ~os.SCHED_RESET_ON_FORK
            except ProcessLookupError:  # a thread that just ended
                continue
            if policy == os.SCHED_FIFO:
                out.append(int(t.name))
        return out

    with VirtualRig(plant="simple") as rig:
        # the servo thread raises itself as it starts serving: ask it once, then look
        from haptic.drivers.dynamixel import ServoBus

        cfg = rig.config().servos
        with ServoBus(cfg.port, baudrate=cfg.baudrate, ids=cfg.ids):
            pass
        assert len(fifo_tasks(rig.proc.pid)) == 1  # the servo bus's thread, none other

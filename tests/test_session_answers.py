"""The prompt takes only its answers, a reopened bridge must send a frame, the watchdog is
named as the cause past the planned end, and rig check says when a port is not a serial port.

Through the real drivers on the virtual rig; checks on what is written, printed and raised,
never on timings (time limits are generous hang detectors)."""

from __future__ import annotations

import io
import os
import pty
import subprocess
import sys
import time

import numpy as np
import pytest
from rich.console import Console

from haptic.config import RigConfig, with_overrides

HAPTIC = [sys.executable, "-m", "haptic"]
HANG_S = 180.0


@pytest.mark.parametrize("answer", ["quit", "no", "stop"])
def test_a_piped_answer_the_prompt_does_not_take_records_nothing(tmp_path, answer):
    out = tmp_path / "D"
    r = subprocess.run(
        HAPTIC
        + ["collect", "--object", "sponge", "--virtual", "--grasps", "1", "--ep-seconds", "1"]
        + ["--out", str(out)],
        input=answer + "\n",
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert r.returncode == 1, r.stdout + r.stderr
    assert "recording" not in r.stdout  # the EP never started
    assert not out.exists() or not list(out.glob("*.h5"))
    assert "Traceback" not in r.stderr
    (line,) = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert repr(answer) in line and "q stops" in line and "after writing 0 of 1" in line


class _KeysAfterPrompt(io.StringIO):
    def __init__(self, master: int, keys: bytes) -> None:
        super().__init__()
        self.master, self.keys = master, keys

    def write(self, s: str) -> int:
        n = super().write(s)
        if "q stops" in s and self.keys:
            os.write(self.master, self.keys)
            self.keys = b""
        return n


def test_an_unknown_key_on_a_terminal_is_answered_with_the_keys_there_are():
    from haptic.acquisition.prompt import read_key

    master, slave = pty.openpty()
    stream = os.fdopen(slave, "rb", buffering=0, closefd=False)
    try:
        shown = _KeysAfterPrompt(master, b"xy\r")
        assert read_key(Console(file=shown), "q stops: ", stream=stream) == ""
        assert shown.getvalue().count("press Enter, r or q") == 1
    finally:
        os.close(master)
        os.close(slave)


def test_rig_check_says_a_port_that_is_not_a_serial_port_is_not_one():
    from haptic.acquisition.rig_check import check_servos

    cfg = with_overrides(RigConfig(), "test", servos={"port": "/dev/null"})
    (res,) = check_servos(cfg)
    assert res.status == "fail"
    assert "/dev/null is not a serial port" in res.value
    assert "servo power" not in res.hint


# -- in-process sessions on the virtual rig ---------------------------------------------------


class _TactilePlant:
    def tactile(self) -> np.ndarray:
        return np.full((28, 50), 40, dtype=np.uint8)


def test_a_reopened_bridge_that_sends_no_frame_stops_the_session():
    """After a Tekscan failure a bridge that says HELLO and hangs up is not back."""
    from haptic.acquisition.recorder import GraspAborted
    from haptic.acquisition.session import _recover
    from haptic.drivers.tekscan_bridge import TekscanBridgeClient
    from haptic.virtual.faults import parse_fault
    from haptic.virtual.tekscan_bridge import VirtualTekscanBridge

    b = VirtualTekscanBridge(_TactilePlant(), [parse_fault("tekscan.hangup")], seed=1)
    b.start()
    try:
        cfg = with_overrides(
            RigConfig(), "test", tekscan={"host": "127.0.0.1", "port": b.port, "timeout_s": 2.0}
        )

        class Devices:
            tekscan = None

            def reopen_tekscan(self, cfg):
                c = TekscanBridgeClient("127.0.0.1", b.port, timeout_s=2.0, reconnect=False)
                c.open()
                self.tekscan = c

        devs = Devices()
        stop = _recover(
            devs, cfg, GraspAborted("lost", cause="tekscan"), Console(file=io.StringIO())
        )
        assert stop.startswith("the Tekscan bridge failed and cannot be reopened")
        assert "run collect again" in stop
    finally:
        b.stop()


@pytest.fixture(scope="module")
def rig_devices():
    from haptic.acquisition.recorder import RigDevices
    from haptic.virtual.rig import VirtualRig

    with VirtualRig(object_name="sponge", seed=3) as rig:
        cfg = rig.config()
        with RigDevices.open(cfg) as devices:
            yield cfg, devices


def test_a_host_frozen_past_the_planned_end_is_named_by_the_watchdog(rig_devices):
    from haptic.acquisition.profile import EpProfile
    from haptic.acquisition.recorder import GraspAborted, record_grasp

    cfg, devices = rig_devices
    profile = EpProfile.from_config(cfg.ep).scaled_to(2.0)
    frozen = []

    def freeze(live) -> None:
        # mid-squeeze the host stops (as SIGSTOP would) until after the planned end
        if not frozen and live.t_rel_s > 0.8:
            frozen.append(live.t_rel_s)
            time.sleep(profile.duration_s - live.t_rel_s + 0.5)

    with pytest.raises(GraspAborted) as err:
        record_grasp(devices, cfg, profile, label="sponge", source="virtual", on_live=freeze)
    assert frozen
    assert err.value.cause == "servos.watchdog", str(err.value)

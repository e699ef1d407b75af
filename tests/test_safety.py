"""Issue 9: the servos stop on every way out, and no device can stall an EP.

The signal tests run a real ``haptic collect --config`` subprocess against a standalone
``haptic rig virtual`` process (as a lab would), kill it mid-EP, and read the servos
afterwards with the bare dynamixel-sdk over the rig's pty. Checks are on what the devices
say (registers, counters), never on how fast anything ran; the only time limits are
generous ones that a hang alone would exceed.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

from haptic.config import RigConfig, dump_toml, with_overrides
from haptic.dataset.store import DatasetStore
from haptic.drivers import dxl_registers as reg
from haptic.virtual.rig import _endpoints_overrides

HAPTIC = [sys.executable, "-m", "haptic"]


def sdk_read(port_name: str, servo_id: int, r: reg.Register) -> int:
    """One register with the bare dynamixel-sdk: an independent witness of the servo."""
    port = PortHandler(port_name)
    assert port.openPort()
    try:
        ph = PacketHandler(2.0)
        fn = {1: ph.read1ByteTxRx, 2: ph.read2ByteTxRx}[r.size]
        for _ in range(5):  # a reply lost to a busy machine is not what is under test
            value, result, _ = fn(port, servo_id, r.address)
            if result == COMM_SUCCESS:
                return r.decode(value)
            port.is_using = False
        raise AssertionError(f"servo {servo_id} did not answer READ {r.name}: {result}")
    finally:
        port.closePort()


class StandaloneRig:
    """``haptic rig virtual`` in its own process, as a technician starts it."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(HAPTIC + ["rig", "virtual", *args], stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True, start_new_session=True)
        line = self.proc.stdout.readline()
        assert line, "haptic rig virtual printed no endpoints"
        self.endpoints = json.loads(line)
        self.config = with_overrides(RigConfig(), "virtual rig", **_endpoints_overrides(self.endpoints))

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        self.proc.stdout.close()


@pytest.fixture(scope="module")
def standalone(tmp_path_factory):
    rig = StandaloneRig("--object", "sponge", "--seed", "2")
    cfg_file = tmp_path_factory.mktemp("rig") / "rig.toml"
    cfg_file.write_text(dump_toml(rig.config))
    yield rig, cfg_file
    rig.close()


def _collect_until_mid_ep(cfg_file: Path, out: Path) -> subprocess.Popen:
    """``collect --grasps 1 --ep-seconds 30`` (the issue's command), returned mid-EP."""
    proc = subprocess.Popen(HAPTIC + ["collect", "--object", "sponge", "--config", str(cfg_file), "--grasps", "1",
                                      "--ep-seconds", "30", "--yes", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    while True:  # the line each grasp prints as it begins (no terminal: no live view)
        line = proc.stdout.readline()
        if not line:
            raise AssertionError(f"collect ended before its EP: {''.join(lines)}{proc.stderr.read()}")
        lines.append(line)
        if "recording (30 s EP)" in line:
            break
    # the limp fingers open first (at most OPEN_WAIT_S = 3 s), then the 30 s EP runs
    time.sleep(4.0)
    assert proc.poll() is None
    return proc


STOP_SIGNALS = [signal.SIGHUP, signal.SIGQUIT, signal.SIGUSR1, signal.SIGUSR2, signal.SIGTERM]


@pytest.mark.parametrize("sig", STOP_SIGNALS + [signal.SIGINT], ids=lambda s: signal.Signals(s).name)
def test_stop_signal_mid_ep_turns_torque_off_and_exits_clearly(standalone, tmp_path, sig):
    rig, cfg_file = standalone
    out = tmp_path / "D"
    proc = _collect_until_mid_ep(cfg_file, out)
    try:
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    name = signal.Signals(sig).name
    assert proc.returncode == 128 + sig, stderr
    assert "Traceback" not in stderr
    if sig == signal.SIGINT:
        assert "interrupted" in stderr
    else:
        assert f"terminated by {name}; the servos' torque is off" in stderr
        assert f"terminated by {name} (exit {128 + sig})" in stdout
    port = rig.config.servos.port
    for i in rig.config.servos.ids:
        assert sdk_read(port, i, reg.TORQUE_ENABLE) == 0
        assert sdk_read(port, i, reg.PRESENT_PWM) == 0
        assert sdk_read(port, i, reg.BUS_WATCHDOG) == 0  # disarmed after the EP
    assert not out.exists() or not DatasetStore(out, create=False).grasp_paths()


def test_sigkill_mid_ep_stops_the_servos_by_their_watchdog_alone(standalone, tmp_path):
    rig, cfg_file = standalone
    proc = _collect_until_mid_ep(cfg_file, tmp_path / "D")
    proc.kill()  # no handler runs: only the servos' own Bus Watchdog can stop them
    proc.wait()
    proc.stdout.close()
    proc.stderr.close()
    time.sleep(0.5)
    port = rig.config.servos.port
    for i in rig.config.servos.ids:
        # tripped (-1): the EP had armed it, and the silence since the kill stopped the servo
        assert sdk_read(port, i, reg.BUS_WATCHDOG) == -1
        assert sdk_read(port, i, reg.PRESENT_PWM) == 0
        assert sdk_read(port, i, reg.TORQUE_ENABLE) == 1  # the watchdog stops; torque stays on

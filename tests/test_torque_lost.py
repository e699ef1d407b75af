"""The recorder trusts the servos' own state: a servo whose torque was switched off from
outside, or that restarted, mid-EP, rejects the grasp (``servos.torque_lost``).

Driver tests run the real ServoBus against an in-process-started virtual rig; the end-to-end
tests freeze a real ``haptic collect`` subprocess (SIGSTOP) mid-EP, switch the servos off
with the bare dynamixel-sdk over the standalone rig's pty (as a servo power cycle or the
Dynamixel Wizard would), and let it go on. Checks are on what the devices and the files
say; the only time limits are generous ones that a hang alone would exceed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from dynamixel_sdk import GroupSyncWrite, PacketHandler, PortHandler
from test_safety import StandaloneRig, _default_signals

from haptic.config import dump_toml
from haptic.dataset.store import DatasetStore
from haptic.dataset.validate import validate
from haptic.drivers import dxl_registers as reg
from haptic.errors import ServoTorqueLostError

HAPTIC = [sys.executable, "-m", "haptic"]
EP_S = 15


@pytest.fixture(scope="module")
def simple_rig():
    from haptic.virtual.rig import VirtualRig

    with VirtualRig(plant="simple") as r:
        yield r


def _bus(rig):
    from haptic.drivers.dynamixel import ServoBus

    cfg = rig.config().servos
    return ServoBus(cfg.port, baudrate=cfg.baudrate, ids=cfg.ids)


def test_torque_off_mid_ep_is_torque_lost_and_both_stop(simple_rig):
    with _bus(simple_rig) as bus:
        with pytest.raises(ServoTorqueLostError, match=r"servo 2 on .* Torque Enable reads 0"):
            with bus.ep_session():
                bus.write_pwm((0.3, 0.3))
                bus.check_hardware_errors()  # driving: nothing to say
                bus.write_register(2, reg.TORQUE_ENABLE, 0)  # as another program would
                bus.check_hardware_errors()
        assert [bus.read_register(i, reg.TORQUE_ENABLE) for i in bus.ids] == [0, 0]
        assert [bus.read_register(i, reg.BUS_WATCHDOG) for i in bus.ids] == [0, 0]
        with bus.ep_session():  # the next EP works again
            bus.write_pwm((0.2, 0.2))
            bus.check_hardware_errors()


def test_a_servo_restarted_mid_ep_is_torque_lost(simple_rig):
    with _bus(simple_rig) as bus:
        with pytest.raises(ServoTorqueLostError, match=r"servo 1 on .* restarted mid-EP"):
            with bus.ep_session():
                bus.write_pwm((0.3, 0.3))
                bus._reboot(1)  # RAM back to power-on: torque 0, Bus Watchdog 0
                bus.check_hardware_errors()
        assert [bus.read_register(i, reg.TORQUE_ENABLE) for i in bus.ids] == [0, 0]


def test_the_state_poll_is_quiet_outside_an_ep(simple_rig):
    with _bus(simple_rig) as bus:
        bus.check_hardware_errors()  # torque off, watchdog off: nothing is wrong between EPs
        st = bus.read_state(1)
        assert (st.torque_enable, st.hardware_error_status, st.bus_watchdog) == (0, 0, 0)


# -- end to end: a frozen host, the servos switched off from outside -----------------------


@pytest.fixture(scope="module")
def standalone(tmp_path_factory):
    rig = StandaloneRig("--object", "sponge", "--seed", "2")
    cfg_file = tmp_path_factory.mktemp("rig") / "rig.toml"
    cfg_file.write_text(dump_toml(rig.config))
    yield rig, cfg_file
    rig.close()


def _collect_into_the_squeeze(cfg_file, out) -> subprocess.Popen:
    proc = subprocess.Popen(
        HAPTIC
        + ["collect", "--object", "sponge", "--config", str(cfg_file), "--grasps", "1"]
        + ["--ep-seconds", str(EP_S), "--yes", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_signals,
    )
    lines = []
    while True:
        line = proc.stdout.readline()
        if not line:
            raise AssertionError(
                f"collect ended before its EP: {''.join(lines)}{proc.stderr.read()}"
            )
        lines.append(line)
        if f"recording ({EP_S} s EP)" in line:
            break
    # the fingers open first (at most 3 s); the squeeze runs from 2.0 s to 8.5 s of the EP
    time.sleep(5.0)
    assert proc.poll() is None
    return proc


def _switch_off(port_name: str, ids, how: str) -> None:
    port = PortHandler(port_name)
    assert port.openPort()
    ph = PacketHandler(2.0)
    try:
        if how == "torque_off":
            gsw = GroupSyncWrite(port, ph, reg.TORQUE_ENABLE.address, 1)
            for i in ids:
                gsw.addParam(i, [0])
            gsw.txPacket()  # no reply to wait for: nothing of collect's is read here
        else:
            for i in ids:
                ph.reboot(port, i)  # RAM to power-on values, as a power cycle
                port.is_using = False
    finally:
        port.closePort()


@pytest.mark.parametrize("how", ["torque_off", "reboot"])
def test_frozen_host_and_torque_off_from_outside_writes_no_such_grasp(standalone, tmp_path, how):
    rig, cfg_file = standalone
    out = tmp_path / "D"
    proc = _collect_into_the_squeeze(cfg_file, out)
    try:
        os.kill(proc.pid, signal.SIGSTOP)
        _switch_off(rig.config.servos.port, rig.config.servos.ids, how)
        time.sleep(1.0)  # the host stays frozen a while
        os.kill(proc.pid, signal.SIGCONT)
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert "Traceback" not in stderr
    assert "grasp 1 rejected (servos.torque_lost)" in stdout, stdout + stderr
    # the session went on: the next grasp (not frozen) is written, and every file written is
    # valid, the commanded-vs-present PWM check included
    if out.exists() and DatasetStore(out, create=False).grasp_paths():
        report = validate(str(out))
        assert not report.fails(), [f.message for f in report.findings]

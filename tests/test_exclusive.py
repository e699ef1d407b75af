"""One session per device: a second opener is refused, names the holder, and sends nothing.

Through the real drivers on the virtual rig's ptys and the virtual (and reference Windows)
Tekscan bridge. The checks are on what the devices and the drivers report (exceptions,
counters, sequence numbers), never on timings; time limits are generous hang detectors.
"""

from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys
import threading

import numpy as np
import pytest

from haptic.drivers import exclusive
from haptic.drivers.dynamixel import ServoBus
from haptic.drivers.potentiometer import PotentiometerBoard
from haptic.drivers.tekscan_bridge import TekscanBridgeClient
from haptic.errors import DeviceInUseError

HANG_S = 60.0


@pytest.fixture(scope="module")
def rig():
    from haptic.virtual.rig import VirtualRig

    with VirtualRig(plant="simple") as r:
        yield r


def _bus(rig) -> ServoBus:
    s = rig.config().servos
    return ServoBus(s.port, baudrate=s.baudrate, ids=s.ids)


def test_a_second_servo_bus_is_refused_naming_this_process_and_the_first_goes_on(rig):
    with _bus(rig) as first:
        with pytest.raises(DeviceInUseError) as err:
            _bus(rig).open()
        msg = str(err.value)
        assert f"{first.port_name} is in use by" in msg and f"pid {os.getpid()}" in msg
        assert "since" in msg and "\n" not in msg
        first.write_pwm((0.0, 0.0))  # the first session's bus still answers
        assert first.read_sample().position_deg.shape == (2,)
    with _bus(rig) as again:  # closed: free again, for anyone
        assert len(again.infos) == 2


def test_a_second_adc_board_is_refused_before_it_sends_a_byte(rig):
    a = rig.config().adc
    with PotentiometerBoard(a.port, baudrate=a.baudrate, timeout_s=5.0) as first:
        first.start(200.0)
        first.read(5, timeout_s=HANG_S)
        with pytest.raises(DeviceInUseError, match=r"the ADC board on .* is in use by"):
            PotentiometerBoard(a.port, baudrate=a.baudrate).open()
        # a second opener that got through would have sent STOP (and IDENTIFY): the stream
        # would have stopped; it goes on without a gap
        before = first.stats.dropped
        samples = first.read(50, timeout_s=HANG_S)
        seqs = [s.seq for s in samples]
        assert seqs == list(range(seqs[0], seqs[0] + 50)) and first.stats.dropped == before


_HOLDER = """
import sys, time
from haptic.drivers.dynamixel import ServoBus
bus = ServoBus(sys.argv[1])
bus.open()
print("held", flush=True)
time.sleep(120)
"""


def test_the_holder_is_named_from_another_process_and_a_killed_one_leaves_no_lock(rig):
    port = rig.config().servos.port
    proc = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, port], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout.readline().strip() == "held"
        with pytest.raises(DeviceInUseError, match=rf"pid {proc.pid}\b"):
            _bus(rig).open()
        proc.kill()  # SIGKILL: no close, no note removed; the kernel drops the lock
        proc.wait(HANG_S)
        with _bus(rig) as bus:
            assert len(bus.infos) == 2
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()


def test_a_stale_note_is_not_believed(tmp_path):
    """The lock is the truth: a note left by a dead process does not name the holder."""
    dev = tmp_path / "ttyFAKE"
    dev.write_bytes(b"")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    note = exclusive.note_path(str(dev))
    note.parent.mkdir(parents=True, exist_ok=True)
    note.write_text(json.dumps({"pid": dead.pid, "command": "haptic ghost", "since_s": 0.0}))
    fd = os.open(dev, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        msg = exclusive.in_use_message(str(dev))
        assert "ghost" not in msg
        if exclusive._flock_pids(os.stat(dev).st_dev, os.stat(dev).st_ino) is not None:
            assert f"pid {os.getpid()}" in msg  # found in /proc/locks instead
    finally:
        os.close(fd)
        note.unlink(missing_ok=True)


def test_command_name_is_the_program_and_its_subcommand():
    assert exclusive.command_name(["/usr/bin/haptic", "collect", "--object", "x"]) == (
        "haptic collect"
    )
    assert exclusive.command_name(["/x/haptic/__main__.py", "rig", "check", "--virtual"]) == (
        "haptic rig check"
    )
    assert exclusive.command_name(["/usr/bin/haptic", "--debug", "calibrate"]) == (
        "haptic calibrate"
    )


# -- the Tekscan bridge: one client per sensor ---------------------------------------------


class _TactilePlant:
    def tactile(self) -> np.ndarray:
        return np.full((28, 50), 40, dtype=np.uint8)


def test_the_virtual_bridge_serves_one_client_and_tells_a_second_who_holds_it():
    from haptic.virtual.tekscan_bridge import VirtualTekscanBridge

    b = VirtualTekscanBridge(_TactilePlant(), frame_rate_hz=200.0, seed=1)
    b.start()
    try:
        with TekscanBridgeClient("127.0.0.1", b.port, timeout_s=10.0) as first:
            first.read(3)
            with pytest.raises(DeviceInUseError) as err:
                TekscanBridgeClient("127.0.0.1", b.port, timeout_s=10.0).open()
            msg = str(err.value)
            assert "is in use by" in msg and f"pid {os.getpid()}" in msg and "since" in msg
            before = first.stats.dropped
            frames = first.read(20)  # the first one is unaffected
            assert len(frames) == 20 and first.stats.dropped == before
        assert b.refused == 1
        # a client that closed and connects again at once (a reopen) is served
        for _ in range(3):
            with TekscanBridgeClient("127.0.0.1", b.port, timeout_s=10.0) as c:
                c.read(1)
    finally:
        b.stop()


def test_the_reference_windows_bridge_serves_one_client_too():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "firmware_notes/tekscan_bridge/bridge_windows.py"
    spec = importlib.util.spec_from_file_location("bridge_windows_one", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    bridge = mod.Bridge(mod.FakeSensor(28, 50), "6077", 200.0, "127.0.0.1", 0)
    t = threading.Thread(target=bridge.serve_forever, daemon=True)
    t.start()
    try:
        with TekscanBridgeClient("127.0.0.1", bridge.port, timeout_s=10.0) as first:
            first.read(3)
            with pytest.raises(DeviceInUseError, match=rf"pid {os.getpid()}\b"):
                TekscanBridgeClient("127.0.0.1", bridge.port, timeout_s=10.0).open()
            assert len(first.read(5)) == 5
    finally:
        bridge.stop.set()
        t.join(2.0)


def test_rig_check_takes_the_same_locks_and_says_in_use(rig):
    from haptic.acquisition.rig_check import check_adc, check_servos

    cfg = rig.config()
    a = cfg.adc
    with _bus(rig), PotentiometerBoard(a.port, baudrate=a.baudrate):
        (servos,) = check_servos(cfg)
        (adc,) = check_adc(cfg, stream_s=0.2)
    for res in (servos, adc):
        assert (res.check, res.status) == ("in use", "fail")
        assert f"pid {os.getpid()}" in res.value and "servo power" not in res.hint


def test_calibrate_on_a_rig_in_use_is_one_line(rig, tmp_path):
    from click.testing import CliRunner

    from haptic.cli import cli
    from haptic.config import dump_toml

    cfg_file = tmp_path / "rig.toml"
    cfg_file.write_text(dump_toml(rig.config()))
    with _bus(rig) as held:
        r = CliRunner().invoke(cli, ["calibrate", "--config", str(cfg_file), "--yes", "--dry-run"])
    assert r.exit_code == 1 and "Traceback" not in r.output, r.output
    lines = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and f"{held.port_name} is in use by" in lines[0], r.output

"""`haptic rig virtual` and the virtual rig contract, seen from outside the process."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import textwrap

import pytest

from haptic.config import RigConfig, parse_config
from haptic.errors import UsageError
from haptic.virtual.plant import Plant
from haptic.virtual.rig import DEVICE_FACTORIES, VirtualRig, make_plant
from haptic.virtual.simple_plant import SimpleMotorPlant


def _start(*args: str) -> tuple[subprocess.Popen, dict]:
    # no stray $HAPTIC_CONFIG of the developer's: the defaults, or --config, decide the ids
    env = {k: v for k, v in os.environ.items() if k != "HAPTIC_CONFIG"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "haptic", "rig", "virtual", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
    )
    r, _, _ = select.select(
        [proc.stdout], [], [], 120
    )  # a hang bound: a busy machine starts it slowly
    assert r, "no endpoints line within 120 s"
    line = proc.stdout.readline()
    assert line, proc.stderr.read().decode()
    return proc, json.loads(line)


# A program that knows nothing of haptic: only dynamixel_sdk, as a user's own script would be.
SDK_ONLY = textwrap.dedent("""
    import json, sys, time
    from dynamixel_sdk import PortHandler, PacketHandler, GroupSyncRead, GroupSyncWrite, COMM_SUCCESS
    from dynamixel_sdk import port_handler
    port_handler.LATENCY_TIMER = 250  # the emulator shares a busy machine: wait 0.5 s, not 34 ms
    ep = json.loads(sys.argv[1])["servos"]
    port, ph = PortHandler(ep["port"]), PacketHandler(2.0)
    assert port.openPort() and port.setBaudRate(ep["baudrate"])
    out = {}
    for i in ep["ids"]:
        model, res, err = ph.ping(port, i)
        assert res == COMM_SUCCESS and err == 0, (i, res, err)
        out[i] = model
        for addr, size, val in ((64, 1, 0), (11, 1, 16), (36, 2, 885), (100, 2, 0), (64, 1, 1)):
            w = ph.write1ByteTxRx if size == 1 else ph.write2ByteTxRx
            assert w(port, i, addr, val) == (COMM_SUCCESS, 0), (i, addr)
    gsw = GroupSyncWrite(port, ph, 100, 2)
    gsr = GroupSyncRead(port, ph, 124, 12)
    for i in ep["ids"]:
        gsw.addParam(i, [200, 0])
        gsr.addParam(i)
    assert gsw.txPacket() == COMM_SUCCESS
    time.sleep(0.1)
    assert gsr.txRxPacket() == COMM_SUCCESS
    pwm = [gsr.getData(i, 124, 2) for i in ep["ids"]]
    pos = [gsr.getData(i, 132, 4) for i in ep["ids"]]
    for i in ep["ids"]:
        ph.write1ByteTxRx(port, i, 64, 0)
    port.closePort()
    print(json.dumps({"models": out, "pwm": pwm, "pos": pos}))
""")


def test_sdk_only_program_pings_configures_and_sync_reads_the_virtual_rig():
    proc, endpoints = _start()
    try:
        assert endpoints["servos"]["ids"] == [1, 2] and endpoints["servos"]["baudrate"] == 1_000_000
        assert os.path.exists(endpoints["servos"]["port"])
        done = subprocess.run(
            [sys.executable, "-c", SDK_ONLY, json.dumps(endpoints)],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode == 0, done.stderr
        got = json.loads(done.stdout)
        assert got["models"] == {"1": 1060, "2": 1060}
        assert got["pwm"] == [200, 200]
        assert all(p > 0 for p in got["pos"])  # both fingers moved from 0 in 0.1 s
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_sigterm_stops_it_with_exit_0_and_ids_come_from_the_config(tmp_path):
    cfg = tmp_path / "haptic.toml"
    # 57600 baud carries at most 66 control steps a second (the config says so at load time)
    cfg.write_text("[servos]\nleft_id = 7\nright_id = 9\nbaudrate = 57600\n[ep]\ncontrol_hz = 50\n")
    proc, endpoints = _start("--config", str(cfg))
    try:
        assert endpoints["servos"]["ids"] == [7, 9] and endpoints["servos"]["baudrate"] == 57600
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_simple_plant_option():
    proc, endpoints = _start("--plant", "simple", "--seed", "4")
    try:
        assert "servos" in endpoints
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_bad_fault_spec_is_a_one_line_usage_error():
    done = subprocess.run(
        [sys.executable, "-m", "haptic", "rig", "virtual", "--fault", "servos.melt=1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert (
        len(lines) == 1
        and "unknown fault servos.melt" in lines[0]
        and "servos.drop_reply" in lines[0]
    )


def test_virtual_rig_config_points_at_the_endpoints():
    base = parse_config('[servos]\nport = "/dev/ttyUSB0"\npwm_limit = 800\n', "base.toml")
    with VirtualRig(seed=3) as rig:
        cfg = rig.config(base)
        assert cfg.servos.port == rig.endpoints["servos"]["port"] != "/dev/ttyUSB0"
        assert cfg.servos.pwm_limit == 800 and cfg.origins["servos.pwm_limit"] == "base.toml"
        assert cfg.origins["servos.port"] == "virtual rig"
        assert rig.config().servos.port == cfg.servos.port
        pid = rig.proc.pid
    assert rig.proc.returncode == 0
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_virtual_rig_start_errors_are_haptic_errors():
    with pytest.raises(UsageError, match="malformed"):
        VirtualRig(faults=["not a fault"])
    with pytest.raises(UsageError, match="unknown fault servos.melt"):
        with VirtualRig(faults=["servos.melt"]):
            pass
    with pytest.raises(UsageError, match="probability"):
        with VirtualRig(faults=["servos.drop_reply=1.5"]):
            pass
    with pytest.raises(UsageError, match="servo ids 1, 2"):
        with VirtualRig(faults=["servos.overload=3@1"]):
            pass
    with pytest.raises(UsageError, match="names no virtual device"):
        with VirtualRig(faults=["toaster.fire"]):
            pass


def test_contract_servos_registered_and_plant_protocol():
    assert "servos" in DEVICE_FACTORIES
    rig_plant = make_plant(None, seed=1)  # whatever physics the rig uses: the Plant protocol
    assert isinstance(rig_plant, Plant)
    assert rig_plant.tactile().shape == (28, 50) and rig_plant.tactile().dtype.name == "uint8"
    plant = SimpleMotorPlant(seed=1)
    assert isinstance(plant, Plant)
    img = plant.tactile()
    assert img.shape == (28, 50) and img.dtype.name == "uint8" and 0 < img.max() < 10  # noise only
    assert plant.distal_deg() == plant.distal_deg()  # the distal joints do not move
    plant.command(0, 0.5, True)
    assert plant.servo_state(0).pwm_frac == 0.5
    assert plant.servo_state(1).pwm_frac == 0.0  # the other finger is untouched
    assert len(plant.distal_deg()) == 2
    dev = DEVICE_FACTORIES["servos"](plant, [], RigConfig())
    ep = dev.start()
    try:
        assert set(ep) == {"port", "baudrate", "ids"}
    finally:
        dev.stop()


def test_rig_faults_lists_every_device_fault_verbatim():
    from click.testing import CliRunner

    from haptic.cli import cli
    from haptic.virtual.rig import known_faults

    r = CliRunner().invoke(cli, ["rig", "faults", "--json"])
    assert r.exit_code == 0
    listed = json.loads(r.output)
    assert listed == known_faults() and set(listed) == {"servos", "adc", "tekscan"}
    r = CliRunner().invoke(cli, ["rig", "faults"], terminal_width=200)
    assert r.exit_code == 0
    for device, entries in listed.items():
        for name in entries:
            assert f"{device}.{name}" in r.output
    assert "[@T]" in r.output  # rich must not eat the spec syntax as markup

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
        self.proc = subprocess.Popen(
            HAPTIC + ["rig", "virtual", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            start_new_session=True,
        )
        line = self.proc.stdout.readline()
        assert line, "haptic rig virtual printed no endpoints"
        self.endpoints = json.loads(line)
        self.config = with_overrides(
            RigConfig(), "virtual rig", **_endpoints_overrides(self.endpoints)
        )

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


def _default_signals() -> None:
    """A shell starts a background job with SIGINT and SIGQUIT ignored, and an ignored signal
    survives exec: collect runs here as a technician's foreground command would."""
    for s in (signal.SIGINT, signal.SIGQUIT):
        signal.signal(s, signal.SIG_DFL)


def _collect_until_mid_ep(cfg_file: Path, out: Path) -> subprocess.Popen:
    """``collect --grasps 1 --ep-seconds 30`` (the issue's command), returned mid-EP."""
    proc = subprocess.Popen(
        HAPTIC
        + [
            "collect",
            "--object",
            "sponge",
            "--config",
            str(cfg_file),
            "--grasps",
            "1",
            "--ep-seconds",
            "30",
            "--yes",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_signals,
    )
    lines = []
    while True:  # the line each grasp prints as it begins (no terminal: no live view)
        line = proc.stdout.readline()
        if not line:
            raise AssertionError(
                f"collect ended before its EP: {''.join(lines)}{proc.stderr.read()}"
            )
        lines.append(line)
        if "recording (30 s EP)" in line:
            break
    # the limp fingers open first (at most OPEN_WAIT_S = 3 s), then the 30 s EP runs
    time.sleep(4.0)
    assert proc.poll() is None
    return proc


STOP_SIGNALS = [signal.SIGHUP, signal.SIGQUIT, signal.SIGUSR1, signal.SIGUSR2, signal.SIGTERM]


@pytest.mark.parametrize(
    "sig", STOP_SIGNALS + [signal.SIGINT], ids=lambda s: signal.Signals(s).name
)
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


# -- no device can stall an EP ------------------------------------------------------------------

import numpy as np  # noqa: E402

from haptic.drivers import adc_protocol as proto  # noqa: E402
from haptic.drivers import tekscan_bridge as tb  # noqa: E402
from haptic.drivers.potentiometer import PotentiometerBoard  # noqa: E402
from haptic.errors import AdcError, TekscanError  # noqa: E402
from haptic.virtual.adc_board import VirtualAdcBoard  # noqa: E402
from haptic.virtual.faults import parse_fault  # noqa: E402
from haptic.virtual.tekscan_bridge import MAX_CLIENTS, VirtualTekscanBridge  # noqa: E402

#: a bound that only a hang exceeds (the operations below take well under a second)
HANG_S = 60.0


class _TactilePlant:
    def tactile(self) -> np.ndarray:
        return np.full((28, 50), 40, dtype=np.uint8)


class _DistalPlant:
    def distal_deg(self) -> tuple[float, float]:
        return (30.0, 50.0)


@pytest.fixture
def bridge():
    made = []

    def make(*faults: str) -> VirtualTekscanBridge:
        b = VirtualTekscanBridge(
            _TactilePlant(), [parse_fault(f) for f in faults], frame_rate_hz=200.0, seed=7
        )
        b.start()
        made.append(b)
        return b

    yield make
    for b in made:
        b.stop()


def _in_thread(fn):
    """Run ``fn`` in a thread; (returned, raised). Fails the test if it hangs."""
    box: dict = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            box["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(HANG_S)
    assert not t.is_alive(), f"{fn} still running after {HANG_S} s: it hangs"
    return box.get("value"), box.get("error")


def test_bridge_client_times_out_under_a_flood_of_bad_crc_frames():
    from haptic.virtual.rig import VirtualRig

    # the bridge in its own process, as on the Tekscan PC: it out-sends a Python client
    with VirtualRig(plant="simple", faults=["tekscan.flood@0.2"]) as rig:
        e = rig.endpoints["tekscan"]
        c = tb.TekscanBridgeClient(e["host"], e["port"], timeout_s=0.5, reconnect=False)
        c.open()
        try:
            _, err = _in_thread(lambda: c.read(10**9))  # frames for 0.2 s, then garbage forever
        finally:
            c.close()
    assert isinstance(err, TekscanError) and "no frame" in str(err), err
    assert c.stats.corrupt > 100  # it was a flood, not a silence


def test_read_available_takes_a_bounded_drain_per_call(bridge):
    b = bridge("tekscan.flood@0")
    with tb.TekscanBridgeClient("127.0.0.1", b.port, timeout_s=1.0, reconnect=False) as c:
        while b.flooded_bytes < 4 * tb.DRAIN_MAX_BYTES:
            time.sleep(0.01)
        seen = []
        for _ in range(20):
            before = c.stats.garbage_bytes
            assert c.read_available() == []
            seen.append(c.stats.garbage_bytes - before)
    frame = tb.HEADER_SIZE + tb.FRAME_HEAD.size + 28 * 50 + tb.CRC_SIZE
    assert max(seen) <= tb.DRAIN_MAX_BYTES + frame  # plus what one partial message held back
    assert sum(seen) > 0


def test_reconnects_back_off_against_a_bridge_that_hangs_up(bridge):
    b = bridge("tekscan.hangup")
    timeout_s = 1.5
    c = tb.TekscanBridgeClient("127.0.0.1", b.port, timeout_s=timeout_s, reconnect=True)

    def run():
        c.open()
        c.read(1)

    _, err = _in_thread(run)
    c.close()
    assert isinstance(err, TekscanError), err
    # attempts k = 1, 2, ... start no earlier than MIN * (2**k - 1) after the drop
    bound = 1
    while tb.RECONNECT_BACKOFF_MIN_S * (2**bound - 1) <= timeout_s + tb.RECONNECT_BACKOFF_MAX_S:
        bound += 1
    assert c.stats.reconnect_attempts <= bound
    assert b.accepted <= bound + 1
    if c.stats.reconnect_attempts:  # (a very loaded machine may give up before the first)
        assert "reconnect attempts" in str(err) or "no frame" in str(err)


def test_virtual_bridge_serves_a_bounded_number_of_connections(bridge):
    b = bridge()
    extra = 3
    socks = [socket_connect(b.port) for _ in range(MAX_CLIENTS + extra)]
    try:
        deadline = time.monotonic() + HANG_S
        while b.accepted + b.refused < len(socks) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert b.accepted == MAX_CLIENTS and b.refused == extra
        assert b.clients <= MAX_CLIENTS
        # the turned-away ones are told who holds the sensor, then closed
        dec = tb.BridgeDecoder()
        refused = socks[-1]
        refused.settimeout(HANG_S)
        data = b""
        while chunk := refused.recv(4096):
            data += chunk
        (msg,) = dec.feed(data)
        assert msg.type == tb.MSG_BUSY and b"127.0.0.1:" in msg.payload
    finally:
        for s in socks:
            s.close()


def socket_connect(port: int):
    import socket

    return socket.create_connection(("127.0.0.1", port), timeout=HANG_S)


def test_adc_ack_flood_keeps_a_bounded_queue_and_the_stream_times_out():
    vb = VirtualAdcBoard(_DistalPlant(), faults=[parse_fault("adc.ack_flood@0.1")], seed=7)
    vb.start()
    try:
        drv = PotentiometerBoard(vb.port, rate_hz=200.0, timeout_s=0.5)
        drv.open()
        try:
            drv.start()
            _, err = _in_thread(lambda: drv.read(10**9))
            assert isinstance(err, AdcError) and "no valid frame" in str(err), err
            assert vb.acks_flooded > 10 * proto.MAX_QUEUED_MESSAGES
            assert len(drv._decoder.messages) <= proto.MAX_QUEUED_MESSAGES
            assert drv.stats.messages_dropped > 0
        finally:
            drv.close()
    finally:
        vb.stop()


@pytest.mark.parametrize("timeout_s", [0.5, 30.0], ids=["stream-timeout", "planned-end"])
def test_a_flooding_bridge_cannot_hold_the_ep_past_its_end(timeout_s):
    """valid frames, then bad-CRC frames forever: with a short stream timeout the silence of
    VALID frames aborts the grasp; with one longer than the EP the EP still ends on plan."""
    from haptic.acquisition.profile import EpProfile
    from haptic.acquisition.recorder import EP_END_MARGIN_S, GraspAborted, RigDevices, run_ep
    from haptic.virtual.rig import VirtualRig

    with VirtualRig(object_name="sponge", seed=2, faults=["tekscan.flood@0.5"]) as rig:
        cfg = with_overrides(rig.config(), "test", tekscan={"timeout_s": timeout_s})
        profile = EpProfile.from_config(cfg.ep).scaled_to(2.0)
        with RigDevices.open(cfg) as dev:
            result, err = _in_thread(lambda: run_ep(dev, cfg, profile))
            torque = [dev.servos.read_register(i, reg.TORQUE_ENABLE) for i in cfg.servos.ids]
            corrupt = dev.tekscan.stats.corrupt
    assert torque == [0, 0]
    assert corrupt > 100  # the flood reached the client
    if timeout_s < profile.duration_s:
        assert (
            isinstance(err, GraspAborted) and err.cause == "tekscan" and "no frame" in str(err)
        ), err
    else:
        assert err is None or (isinstance(err, GraspAborted) and err.cause != "tekscan"), err
        if err is None:
            _, stats = result
            assert stats["control_steps"] >= 1 and "ep_overrun_s" in stats
            assert EP_END_MARGIN_S > 0


# -- the Bus Watchdog through the driver -------------------------------------------------------


@pytest.fixture(scope="module")
def simple_rig():
    from haptic.virtual.rig import VirtualRig

    with VirtualRig(plant="simple") as r:
        yield r


def _servo_bus(rig):
    from haptic.drivers.dynamixel import ServoBus

    cfg = rig.config().servos
    return ServoBus(cfg.port, baudrate=cfg.baudrate, ids=cfg.ids)


def test_ep_session_arms_the_bus_watchdog_and_disarms_it_after(simple_rig):
    from haptic.drivers.dynamixel import EP_BUS_WATCHDOG

    with _servo_bus(simple_rig) as bus:
        with bus.ep_session():
            assert [bus.read_register(i, reg.BUS_WATCHDOG) for i in bus.ids] == [
                EP_BUS_WATCHDOG
            ] * 2
            assert [bus.read_register(i, reg.TORQUE_ENABLE) for i in bus.ids] == [1, 1]
        assert [bus.read_register(i, reg.BUS_WATCHDOG) for i in bus.ids] == [0, 0]
        assert [bus.read_register(i, reg.TORQUE_ENABLE) for i in bus.ids] == [0, 0]


def test_a_host_stall_mid_ep_trips_the_watchdog_and_the_driver_says_so(simple_rig):
    from haptic.errors import ServoWatchdogError

    with _servo_bus(simple_rig) as bus:
        with pytest.raises(
            ServoWatchdogError, match=r"Bus Watchdog saw no instruction for more than 100 ms"
        ):
            with bus.ep_session():
                bus.write_pwm((0.3, 0.3))
                time.sleep(0.5)  # the host sends nothing: as a stalled loop would
                bus.check_hardware_errors()
        assert [bus.read_register(i, reg.BUS_WATCHDOG) for i in bus.ids] == [0, 0]  # cleared
        assert [bus.read_register(i, reg.TORQUE_ENABLE) for i in bus.ids] == [0, 0]
        with bus.ep_session():  # the next EP works again
            bus.write_pwm((0.2, 0.2))
            assert bus.read_sample().pwm_frac[0] == pytest.approx(0.2, abs=0.01)


def test_noise_on_the_bus_does_not_feed_the_watchdog(simple_rig):
    """Only instruction packets count (e-manual): bytes that are not a packet do not."""
    port = PortHandler(simple_rig.config().servos.port)
    assert port.openPort()
    ph = PacketHandler(2.0)
    try:
        assert (
            ph.write1ByteTxRx(port, 1, reg.OPERATING_MODE.address, reg.OPERATING_MODE_PWM)[1] == 0
        )
        assert ph.write1ByteTxRx(port, 1, reg.BUS_WATCHDOG.address, 0)[1] == 0
        assert ph.write2ByteTxRx(port, 1, reg.GOAL_PWM.address, 100)[1] == 0
        assert ph.write1ByteTxRx(port, 1, reg.BUS_WATCHDOG.address, 5)[1] == 0
        assert ph.write1ByteTxRx(port, 1, reg.TORQUE_ENABLE.address, 1)[1] == 0
        for _ in range(40):  # 0.4 s of line noise every 10 ms
            port.writePort([0x55, 0x00, 0x13])
            time.sleep(0.01)
        time.sleep(0.2)
        value, result, _ = ph.read1ByteTxRx(port, 1, reg.BUS_WATCHDOG.address)
        assert result == COMM_SUCCESS and reg.BUS_WATCHDOG.decode(value) == -1
        assert ph.read2ByteTxRx(port, 1, reg.PRESENT_PWM.address)[0] == 0
    finally:
        ph.write1ByteTxRx(port, 1, reg.TORQUE_ENABLE.address, 0)
        ph.write1ByteTxRx(port, 1, reg.BUS_WATCHDOG.address, 0)
        port.closePort()

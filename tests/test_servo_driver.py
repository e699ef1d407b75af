"""ServoBus against the virtual bus: connect, EP set-up, sync I/O, every injected fault, torque off."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

from haptic.config import ServoConfig
from haptic.drivers import dxl_registers as reg
from haptic.drivers import dynamixel
from haptic.drivers.dynamixel import LatencyTimerWarning, ServoBus
from haptic.errors import ConfigError, ServoCommunicationError, ServoError, ServoHardwareError
from haptic.virtual.rig import VirtualRig


def _bus(rig: VirtualRig, **kw) -> ServoBus:
    cfg = rig.config().servos
    return ServoBus(cfg.port, baudrate=cfg.baudrate, ids=cfg.ids, **kw)


def _sdk_read(port_name: str, servo_id: int, r: reg.Register) -> int:
    """Read a register with the bare SDK, as an independent witness of the servo's state."""
    port = PortHandler(port_name)
    assert port.openPort()
    try:
        ph = PacketHandler(2.0)
        fn = {1: ph.read1ByteTxRx, 2: ph.read2ByteTxRx}[r.size]
        value, result, _ = fn(port, servo_id, r.address)
        assert result == COMM_SUCCESS
        return r.decode(value)
    finally:
        port.closePort()


@pytest.fixture(scope="module")
def rig():
    with VirtualRig(plant="simple") as r:
        yield r


def test_open_identifies_both_servos(rig):
    with _bus(rig) as bus:
        infos = bus.infos
        assert [i.servo_id for i in infos] == [1, 2]
        assert all(i.model_number == 1060 and i.firmware_version == 46 for i in infos)
        assert infos[0].input_voltage_v == pytest.approx(11.1)
        assert infos[0].hardware_error_status == 0
        assert bus.latency_timer_ms() is None  # a pty has no latency timer
        assert bus.warnings == []


def test_from_config_needs_a_port():
    with pytest.raises(ConfigError, match="servos.port"):
        ServoBus.from_config(ServoConfig())
    bus = ServoBus.from_config(
        ServoConfig(port="/dev/ttyUSB7", left_id=3, right_id=4, pwm_limit=500)
    )
    assert (bus.port_name, bus.ids, bus.pwm_limit) == ("/dev/ttyUSB7", (3, 4), 500)


def test_missing_port_and_permission_denied(tmp_path):
    with pytest.raises(ServoCommunicationError, match="no serial port"):
        ServoBus(str(tmp_path / "ttyUSB9")).open()
    if os.geteuid() == 0:
        pytest.skip("root ignores file permissions")
    locked = tmp_path / "ttyLOCKED"
    locked.write_bytes(b"")
    locked.chmod(0)
    with pytest.raises(ServoCommunicationError, match="permission denied") as exc:
        ServoBus(str(locked)).open()
    assert "dialout" in str(exc.value)


def test_open_error_mapping_of_pyserial_exceptions():
    # what pyserial raises for a port without rw permission (root never sees it, so check the
    # mapping itself too)
    import serial

    bus = ServoBus("/dev/ttyUSB0")
    err = bus._open_error(
        serial.SerialException(
            13, "could not open port /dev/ttyUSB0: [Errno 13] Permission denied: '/dev/ttyUSB0'"
        )
    )
    assert "permission denied opening /dev/ttyUSB0" in str(err) and "dialout" in str(err)
    err = bus._open_error(
        serial.SerialException(
            16, "could not open port /dev/ttyUSB0: [Errno 16] Device or resource busy"
        )
    )
    assert "in use" in str(err)


def test_unknown_id_is_no_reply_naming_port_id_and_baud(rig):
    port = rig.endpoints["servos"]["port"]
    # virtual=False: the advice a real bus gets (the pty would be recognised as virtual)
    bus = ServoBus(port, ids=(1, 5), retries=1, virtual=False)
    with pytest.raises(ServoCommunicationError) as exc:
        bus.open()
    assert str(exc.value).startswith(
        f"no reply from servo 5 on {port}: check power, baud rate (1000000) and id"
    )
    assert exc.value.servo_id == 5
    assert bus.stats.rx_timeouts == 2 and bus.stats.retries == 1


def test_a_virtual_bus_is_recognised_and_its_failure_says_so(rig):
    port = rig.endpoints["servos"]["port"]
    assert dynamixel.is_pseudo_terminal(port) and not dynamixel.is_pseudo_terminal("/dev/null")
    bus = ServoBus(port, ids=(1, 5), retries=1)
    with pytest.raises(ServoCommunicationError) as exc:
        bus.open()
    msg = str(exc.value)
    assert bus.virtual and msg.startswith(
        f"no reply in time from virtual servo 5 on {port} (the virtual rig"
    )
    assert "overloaded" in msg and "servos.retries" in msg and "check power" not in msg
    # each try waited the virtual floor, not the SDK's 34 ms
    assert f"2 tries of {dynamixel.VIRTUAL_PACKET_TIMEOUT_MS:g} ms at least" in msg
    assert bus.stats.rx_timeouts == 2 and exc.value.servo_id == 5


def test_ep_session_sets_up_pwm_mode_and_turns_torque_off(rig):
    port = rig.endpoints["servos"]["port"]
    with _bus(rig, pwm_limit=600) as bus:
        with bus.ep_session():
            for i in (1, 2):
                assert bus.read_register(i, reg.OPERATING_MODE) == reg.OPERATING_MODE_PWM
                assert bus.read_register(i, reg.PWM_LIMIT) == 600
                assert bus.read_register(i, reg.GOAL_PWM) == 0  # written after the mode reset it
                assert bus.read_register(i, reg.TORQUE_ENABLE) == 1
                assert bus.read_register(i, reg.RETURN_DELAY_TIME) == 0
            bus.write_pwm((1.0, -1.0))  # clipped to the limit
            assert bus.read_register(1, reg.GOAL_PWM) == 600
            assert bus.read_register(2, reg.GOAL_PWM) == -600
            bus.write_pwm((float("nan"), 0.25))
            assert bus.read_register(1, reg.GOAL_PWM) == 0
            assert bus.read_register(2, reg.GOAL_PWM) == round(0.25 * 885)
        assert [bus.read_register(i, reg.TORQUE_ENABLE) for i in (1, 2)] == [0, 0]
        assert [bus.read_register(i, reg.GOAL_PWM) for i in (1, 2)] == [0, 0]
    assert _sdk_read(port, 1, reg.TORQUE_ENABLE) == 0


def test_read_sample_units_signs_and_zero_offsets(rig):
    with _bus(rig, zero_deg=(10.0, -5.0)) as bus, bus.ep_session():
        # the fingers keep where earlier tests drove them (perhaps an end stop): open them first
        bus.write_pwm((-1.0, -1.0))
        for _ in range(1000):
            if np.all(bus.read_sample().position_deg <= (-10.0 + 0.5, 5.0 + 0.5)):
                break
        s0 = bus.read_sample()
        bus.write_pwm((0.4, -0.3))
        until = time.monotonic() + 0.2
        while time.monotonic() < until:  # keep talking: 100 ms of silence trips the Bus Watchdog
            bus.read_sample()
            time.sleep(0.01)
        s1 = bus.read_sample()
    assert s1.position_deg.shape == s1.pwm_frac.shape == s1.load_frac.shape == (2,)
    assert s1.t_s > s0.t_s
    assert s1.pwm_frac == pytest.approx([round(0.4 * 885) / 885, round(-0.3 * 885) / 885])
    assert s1.position_deg[0] > s0.position_deg[0] + 5  # the left finger closed
    assert s1.load_frac[1] < 0  # the right one pushes against its open stop: negative load
    raw_right = (s1.position_deg[1] + (-5.0)) / reg.DEG_PER_PULSE
    assert raw_right == pytest.approx(round(raw_right), abs=1e-6)  # whole pulses, offset removed
    assert np.all(np.abs(s1.load_frac) <= 1.0)


def test_torque_off_after_an_exception_and_keyboard_interrupt(rig):
    for exc_type in (RuntimeError, KeyboardInterrupt):
        with _bus(rig) as bus:
            with pytest.raises(exc_type):
                with bus.ep_session():
                    bus.write_pwm((0.5, 0.5))
                    bus._port.is_using = True  # as if interrupted inside an SDK call
                    raise exc_type("boom")
            assert [bus.read_register(i, reg.TORQUE_ENABLE) for i in (1, 2)] == [0, 0]
            assert [bus.read_register(i, reg.GOAL_PWM) for i in (1, 2)] == [0, 0]


def test_previous_sigterm_handler_is_restored(rig):
    def mine(signum, frame):
        pass

    old = signal.signal(signal.SIGTERM, mine)
    try:
        with _bus(rig) as bus:
            with bus.ep_session():
                assert signal.getsignal(signal.SIGTERM) is not mine
            assert signal.getsignal(signal.SIGTERM) is mine
    finally:
        signal.signal(signal.SIGTERM, old)


def test_sigterm_inside_ep_session_leaves_torque_off(rig):
    port = rig.endpoints["servos"]["port"]
    script = textwrap.dedent(f"""
        import sys
        from haptic.drivers.dynamixel import ServoBus
        with ServoBus({port!r}) as bus, bus.ep_session():
            print("running", flush=True)
            while True:
                bus.write_pwm((0.6, 0.6))
                bus.read_sample()
    """)
    proc = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        assert proc.stdout.readline().strip() == b"running", proc.stderr.read().decode()
        time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 143, proc.stderr.read().decode()
    for i in (1, 2):
        assert _sdk_read(port, i, reg.TORQUE_ENABLE) == 0
        assert _sdk_read(port, i, reg.GOAL_PWM) == 0


def test_latency_timer_above_1ms_warns_how_to_fix(rig, tmp_path, monkeypatch):
    port = rig.endpoints["servos"]["port"]
    tty = os.path.basename(os.path.realpath(port))
    (tmp_path / tty).mkdir()
    (tmp_path / tty / "latency_timer").write_text("16\n")
    monkeypatch.setattr(dynamixel, "SYSFS_USB_SERIAL", tmp_path)
    bus = ServoBus(port)
    with pytest.warns(LatencyTimerWarning, match=r"latency timer is 16 ms.*echo 1"):
        bus.open()
    bus.close()
    assert bus.latency_timer_ms() == 16 and "latency_timer" in bus.warnings[0]


# -- injected faults: each one starts its own virtual rig ---------------------------------------


def test_wrong_model_is_refused():
    with VirtualRig(faults=["servos.model=1200"], plant="simple") as rig:
        with pytest.raises(
            ServoError, match=r"servo 1 .* model number 1200, not an XL430-W250 \(1060\)"
        ):
            _bus(rig).open()


def test_dropped_replies_are_retried_and_counted():
    with VirtualRig(faults=["servos.drop_reply=0.2"], plant="simple") as rig:
        with _bus(rig, retries=6) as bus, bus.ep_session():
            for _ in range(30):
                bus.write_pwm((0.1, 0.1))
                bus.read_sample()
            bus.check_hardware_errors()
        assert bus.stats.rx_timeouts > 0
        assert bus.stats.retries >= bus.stats.rx_timeouts
        assert bus.stats.corrupt_packets == 0


def test_every_reply_dropped_is_a_communication_error():
    with VirtualRig(faults=["servos.drop_reply=1"], plant="simple") as rig:
        bus = _bus(rig, retries=2)
        with pytest.raises(ServoCommunicationError, match="no reply in time from virtual servo 1"):
            bus.open()
        assert bus.stats.rx_timeouts == 3 and bus.stats.retries == 2


def test_corrupt_replies_are_retried_and_counted():
    with VirtualRig(faults=["servos.corrupt_crc=0.2"], plant="simple") as rig:
        with _bus(rig, retries=6) as bus, bus.ep_session():
            for _ in range(30):
                bus.write_pwm((0.1, 0.1))
                bus.read_sample()
        assert bus.stats.corrupt_packets > 0 and bus.stats.retries > 0


def test_always_corrupt_is_a_communication_error():
    with VirtualRig(faults=["servos.corrupt_crc=1"], plant="simple") as rig:
        bus = _bus(rig, retries=1)
        with pytest.raises(ServoCommunicationError, match="corrupt replies from virtual servo 1"):
            bus.open()
        assert bus.stats.corrupt_packets == 2


def test_overload_gives_torque_off_reboot_and_a_hardware_error():
    with VirtualRig(faults=["servos.overload=2@0.2"], plant="simple") as rig:
        with _bus(rig) as bus:
            with pytest.raises(ServoHardwareError) as exc:
                with bus.ep_session():
                    deadline = (
                        time.monotonic() + 60
                    )  # until the fault hits; a bound for a hang only
                    while time.monotonic() < deadline:
                        bus.write_pwm((0.2, 0.2))
                        bus.read_sample()
                        bus.check_hardware_errors()
            err = exc.value
            assert err.servo_id == 2 and err.status & reg.HW_OVERLOAD
            assert "servo 2" in str(err) and "overload" in str(err)
            assert bus.stats.hardware_errors == 1 and bus.stats.reboots == 1
            for i in (1, 2):
                assert bus.read_register(i, reg.TORQUE_ENABLE) == 0
                assert bus.read_register(i, reg.HARDWARE_ERROR_STATUS) == 0  # cleared by the reboot
                assert bus.read_register(i, reg.OPERATING_MODE) == reg.OPERATING_MODE_PWM
                assert bus.read_register(i, reg.GOAL_PWM) == 0
            # the overload was one-shot: a new session runs
            with bus.ep_session():
                bus.write_pwm((0.1, 0.1))
                bus.check_hardware_errors()


def test_stalled_bus_is_a_communication_error_and_close_never_raises():
    with VirtualRig(faults=["servos.stall@0.2"], plant="simple") as rig:
        bus = _bus(rig, retries=1)
        bus.open()
        with pytest.raises(ServoCommunicationError, match="no reply in time from virtual servo"):
            with bus.ep_session():
                deadline = time.monotonic() + 60  # until the fault hits; a bound for a hang only
                while time.monotonic() < deadline:
                    bus.write_pwm((0.1, 0.1))
                    bus.read_sample()
        bus.close()  # torque off cannot be confirmed: best effort, no exception
        assert bus.stats.rx_timeouts >= 2


def test_one_stalled_servo_is_named():
    with VirtualRig(faults=["servos.stall=2@0.2"], plant="simple") as rig:
        with _bus(rig, retries=1) as bus:
            with pytest.raises(
                ServoCommunicationError, match="no reply in time from virtual servo 2"
            ) as exc:
                with bus.ep_session():
                    deadline = (
                        time.monotonic() + 60
                    )  # until the fault hits; a bound for a hang only
                    while time.monotonic() < deadline:
                        bus.write_pwm((0.1, 0.1))
                        bus.read_sample()
            assert exc.value.servo_id == 2
            assert bus.read_register(1, reg.TORQUE_ENABLE) == 0  # the healthy finger was stopped


# -- late replies: a status packet that missed the timeout and lands in a later transaction ------


def test_late_replies_at_open_are_never_taken_for_another_register():
    # servos.late_reply=3: the first three status packets each come one instruction late. The
    # first PING times out; its retry gets the first PING's reply; the retry's own reply lands
    # in READ Firmware Version (whose reply lands in READ Present Input Voltage). Taken as
    # data, that read firmware 36 (the model number's low byte) and 4689.4 V (a status
    # packet's CRC), the reading seen on a loaded machine.
    with VirtualRig(faults=["servos.late_reply=3"], plant="simple") as rig:
        # each late reply costs the fixed driver one try (a timeout, then a resync): room
        # for them and for a loaded machine's own late replies
        with _bus(rig, retries=8) as bus:
            infos = bus.infos
        assert [(i.model_number, i.firmware_version) for i in infos] == [(1060, 46)] * 2
        assert [i.input_voltage_v for i in infos] == [pytest.approx(11.1)] * 2
        assert [i.temperature_c for i in infos] == [pytest.approx(31.0)] * 2
        # every late reply was recognised and thrown away, none was data
        assert bus.stats.stale_replies >= 1 and bus.stats.resyncs >= 1
        assert bus.stats.rx_timeouts >= 1


def test_late_replies_in_an_ep_are_never_taken_for_another_register():
    # from the first Torque Enable: servo 2's torque-on ack comes late, its retry's ack lands
    # in the next READ, whose reply lands in the one after: a voltage read as the ack's CRC
    # and a temperature read as the voltage's low byte, unless the driver resynchronises
    with VirtualRig(faults=["servos.late_reply=3@0"], plant="simple") as rig:
        port = rig.endpoints["servos"]["port"]
        with _bus(rig, retries=8) as bus:
            with bus.ep_session():
                volts = bus.read_register(2, reg.PRESENT_INPUT_VOLTAGE)
                temp_c = bus.read_register(2, reg.PRESENT_TEMPERATURE)
                hw = bus.read_register(2, reg.HARDWARE_ERROR_STATUS)
                wd = bus.read_register(2, reg.BUS_WATCHDOG)
                bus.check_hardware_errors()
        assert (volts, hw, wd) == (111, 0, dynamixel.EP_BUS_WATCHDOG)
        assert temp_c == _sdk_read(port, 2, reg.PRESENT_TEMPERATURE)
        assert bus.stats.stale_replies >= 1 and bus.stats.resyncs >= 1
        for i in (1, 2):  # the safety paths ran through the same checks: torque off, disarmed
            assert _sdk_read(port, i, reg.TORQUE_ENABLE) == 0
            assert _sdk_read(port, i, reg.BUS_WATCHDOG) == 0


def test_late_replies_in_the_control_loop_are_retried_not_data():
    # N late replies from 0.1 s into the EP hit whatever the loop is doing (a sync read, the
    # hardware/watchdog poll, a sync write): each is caught and counted, the samples stay
    # the servos' own, and the session ends with torque off
    with VirtualRig(faults=["servos.late_reply=4@0.1"], plant="simple") as rig:
        port = rig.endpoints["servos"]["port"]
        with _bus(rig, retries=8) as bus:
            with bus.ep_session():
                deadline = time.monotonic() + 60  # until the fault hits; a bound for a hang only
                samples = []
                while bus.stats.stale_replies == 0 and time.monotonic() < deadline:
                    bus.write_pwm((0.1, 0.1))
                    samples.append(bus.read_sample())
                    bus.check_hardware_errors()
                for _ in range(5):
                    bus.write_pwm((0.1, 0.1))
                    samples.append(bus.read_sample())
                    bus.check_hardware_errors()
            assert bus.stats.stale_replies >= 1 and bus.stats.resyncs >= 1
        pwm = round(0.1 * 885) / 885
        # Present PWM follows Goal PWM in the simple plant: a sample made of another
        # register's bytes would not read 88/885
        assert all(s.pwm_frac == pytest.approx([pwm, pwm]) for s in samples[1:])
        for i in (1, 2):
            assert _sdk_read(port, i, reg.TORQUE_ENABLE) == 0


def test_a_wait_cut_short_leaves_the_servo_resynchronised_before_its_next_transaction(rig):
    # Ctrl-C (or a stop signal) inside the SDK's wait: the reply is still in flight, so the
    # torque-off that follows must not take it for its acknowledgement
    with _bus(rig) as bus:
        ph = bus._ph
        real = ph.rxPacket
        calls = []

        def interrupted(port, fast_option):
            calls.append(1)
            if len(calls) == 1:
                raise KeyboardInterrupt
            return real(port, fast_option)

        resyncs = bus.stats.resyncs
        ph.rxPacket = interrupted
        try:
            with pytest.raises(KeyboardInterrupt):
                bus.read_register(2, reg.PRESENT_INPUT_VOLTAGE)
            assert 2 in bus._unsynced
            assert bus.read_register(2, reg.MODEL_NUMBER) == 1060
        finally:
            ph.rxPacket = real
        assert bus.stats.resyncs == resyncs + 1 and 2 not in bus._unsynced
        with pytest.raises(KeyboardInterrupt):
            ph.rxPacket = interrupted
            calls.clear()
            try:
                bus.read_sample()
            finally:
                ph.rxPacket = real
        assert bus._unsynced == {1, 2}
        assert bus.read_register(1, reg.MODEL_NUMBER) == 1060

"""The unmodified dynamixel-sdk against the virtual XL430-W250 bus (emulator in its own process)."""

from __future__ import annotations

import time

import pytest
import serial
from dynamixel_sdk import (
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)

from haptic.config import RigConfig
from haptic.drivers import dxl_registers as reg
from haptic.errors import UsageError
from haptic.virtual import dxl_packet as dp
from haptic.virtual.faults import parse_fault
from haptic.virtual.rig import VirtualRig
from haptic.virtual.servo_emulator import ServoBusEmulator, Xl430
from haptic.virtual.simple_plant import SimpleMotorPlant


@pytest.fixture(scope="module")
def rig():
    with VirtualRig(plant="simple") as r:
        yield r


def _wait_booted(port, ph, servo_id: int) -> None:
    """Ping until the servo answers again after REBOOT (it is deaf while it boots), as the
    driver does: a fixed sleep races the emulator's own clock on a loaded machine."""
    for _ in range(50):
        if ph.ping(port, servo_id)[1] == COMM_SUCCESS:
            return
    raise AssertionError(f"servo {servo_id} did not answer after REBOOT")


@pytest.fixture
def sdk(rig):
    """(port, packet handler) on the rig's bus, both servos rebooted to factory RAM values."""
    port = PortHandler(rig.endpoints["servos"]["port"])
    assert port.openPort()
    ph = PacketHandler(2.0)
    for i in (1, 2):
        assert ph.reboot(port, i)[0] == COMM_SUCCESS
    for i in (1, 2):
        _wait_booted(port, ph, i)
    for i in (1, 2):
        # EEPROM survives REBOOT: put back what other tests changed
        assert ph.write1ByteTxRx(
            port, i, reg.OPERATING_MODE.address, reg.OPERATING_MODE_POSITION
        ) == (0, 0)
        assert ph.write2ByteTxRx(port, i, reg.PWM_LIMIT.address, 885) == (0, 0)
        assert ph.write1ByteTxRx(port, i, reg.RETURN_DELAY_TIME.address, 250) == (0, 0)
    yield port, ph
    for i in (1, 2):
        ph.write1ByteTxRx(port, i, reg.TORQUE_ENABLE.address, 0)
    port.closePort()


def test_ping_reports_xl430_model_and_firmware(sdk):
    port, ph = sdk
    for i in (1, 2):
        model, result, error = ph.ping(port, i)
        assert (model, result, error) == (reg.MODEL_NUMBER_XL430_W250, COMM_SUCCESS, 0)
        assert ph.read2ByteTxRx(port, i, reg.MODEL_NUMBER.address) == (1060, COMM_SUCCESS, 0)
        assert ph.read1ByteTxRx(port, i, reg.FIRMWARE_VERSION.address)[0] == 46
    _, result, _ = ph.ping(port, 7)
    assert result == COMM_RX_TIMEOUT  # no servo 7 on the bus


def test_broadcast_ping_finds_both(sdk):
    port, ph = sdk
    found, result = ph.broadcastPing(port)
    assert result == COMM_SUCCESS
    assert found == {1: [1060, 46], 2: [1060, 46]}


def test_pwm_set_up_and_sync_write_read_move_the_fingers(sdk):
    port, ph = sdk
    for i in (1, 2):
        assert ph.write1ByteTxRx(port, i, reg.OPERATING_MODE.address, reg.OPERATING_MODE_PWM) == (
            0,
            0,
        )
        # the mode write reset Goal PWM to the PWM Limit: it must go to 0 before torque on
        assert ph.read2ByteTxRx(port, i, reg.GOAL_PWM.address)[0] == 885
        assert ph.write2ByteTxRx(port, i, reg.GOAL_PWM.address, 0) == (0, 0)
        assert ph.write1ByteTxRx(port, i, reg.TORQUE_ENABLE.address, 1) == (0, 0)
    gsw = GroupSyncWrite(port, ph, reg.GOAL_PWM.address, 2)
    gsr = GroupSyncRead(port, ph, reg.SAMPLE_START, reg.SAMPLE_LENGTH)
    neg = (-200) & 0xFFFF
    # slow (40/885: ~15 deg/s): the plant runs on the wall clock, and a fast finger reaches its
    # end stop (velocity 0) within the reads when a busy machine stretches them to a second
    gsw.addParam(1, [40, 0])
    gsw.addParam(2, [neg & 0xFF, neg >> 8])
    for i in (1, 2):
        gsr.addParam(i)
    assert gsw.txPacket() == COMM_SUCCESS
    positions = []
    for _ in range(20):
        assert gsr.txRxPacket() == COMM_SUCCESS
        positions.append(
            reg.PRESENT_POSITION.decode(gsr.getData(1, reg.PRESENT_POSITION.address, 4))
        )
        time.sleep(0.01)
    assert reg.PRESENT_PWM.decode(gsr.getData(1, reg.PRESENT_PWM.address, 2)) == 40
    assert reg.PRESENT_PWM.decode(gsr.getData(2, reg.PRESENT_PWM.address, 2)) == -200  # signed
    assert positions[-1] > positions[0] > -1  # left closes; right is pushed against its open stop
    assert reg.PRESENT_VELOCITY.decode(gsr.getData(1, reg.PRESENT_VELOCITY.address, 4)) > 0
    assert reg.PRESENT_LOAD.decode(gsr.getData(2, reg.PRESENT_LOAD.address, 2)) < 0


def test_eeprom_write_with_torque_on_is_an_access_error(sdk):
    port, ph = sdk
    assert ph.write1ByteTxRx(port, 1, reg.TORQUE_ENABLE.address, 1) == (0, 0)
    result, error = ph.write1ByteTxRx(port, 1, reg.OPERATING_MODE.address, reg.OPERATING_MODE_PWM)
    assert (result, error) == (COMM_SUCCESS, reg.ERR_ACCESS)
    assert ph.read1ByteTxRx(port, 1, reg.OPERATING_MODE.address)[0] == reg.OPERATING_MODE_POSITION
    # RAM is writable with torque on; read-only registers never are
    assert ph.write1ByteTxRx(port, 1, reg.LED.address, 1) == (0, 0)
    assert ph.write4ByteTxRx(port, 1, reg.PRESENT_POSITION.address, 5)[1] == reg.ERR_ACCESS
    assert ph.write1ByteTxRx(port, 1, reg.TORQUE_ENABLE.address, 0) == (0, 0)
    assert ph.write1ByteTxRx(port, 1, reg.OPERATING_MODE.address, reg.OPERATING_MODE_PWM) == (0, 0)


def test_goal_pwm_above_the_limit_is_a_data_limit_error(sdk):
    port, ph = sdk
    assert ph.write2ByteTxRx(port, 2, reg.PWM_LIMIT.address, 400) == (0, 0)
    assert ph.write2ByteTxRx(port, 2, reg.GOAL_PWM.address, 401)[1] == reg.ERR_DATA_LIMIT
    assert (
        ph.write2ByteTxRx(port, 2, reg.GOAL_PWM.address, (-401) & 0xFFFF)[1] == reg.ERR_DATA_LIMIT
    )
    assert ph.write2ByteTxRx(port, 2, reg.GOAL_PWM.address, 400) == (0, 0)
    assert ph.write1ByteTxRx(port, 2, reg.OPERATING_MODE.address, 7)[1] == reg.ERR_DATA_RANGE
    assert (
        ph.write1ByteTxRx(port, 2, reg.GOAL_PWM.address, 7)[1] == reg.ERR_DATA_LENGTH
    )  # half a register


def test_crc_error_and_instruction_error(sdk, rig):
    port, ph = sdk
    # an undefined instruction: the servo answers with an instruction error
    txpacket = [0] * 10
    txpacket[4], txpacket[5], txpacket[7] = 1, 3, 0x7F
    _, result, error = ph.txRxPacket(port, txpacket)
    assert (result, error) == (COMM_SUCCESS, reg.ERR_INSTRUCTION)
    port.closePort()
    # a garbled instruction packet: the addressed servo answers with a CRC error
    with serial.Serial(rig.endpoints["servos"]["port"], 1_000_000, timeout=30) as s:
        bad = bytearray(dp.encode_instruction(2, dp.INST_PING))
        bad[-1] ^= 0xFF
        s.write(bytes(bad))
        reply = s.read(11)
    parser = dp.PacketParser()
    parser.feed(reply)
    status = parser.next_packet()
    assert (status.servo_id, status.error) == (2, reg.ERR_CRC)
    port.openPort()


def test_reboot_resets_ram_keeps_eeprom(sdk):
    port, ph = sdk
    assert ph.write2ByteTxRx(port, 1, reg.PWM_LIMIT.address, 500) == (0, 0)
    assert ph.write1ByteTxRx(port, 1, reg.TORQUE_ENABLE.address, 1) == (0, 0)
    assert ph.reboot(port, 1) == (COMM_SUCCESS, 0)
    _wait_booted(port, ph, 1)
    assert ph.read1ByteTxRx(port, 1, reg.TORQUE_ENABLE.address)[0] == 0
    assert ph.read2ByteTxRx(port, 1, reg.PWM_LIMIT.address)[0] == 500
    assert ph.read2ByteTxRx(port, 1, reg.GOAL_PWM.address)[0] == 500


def test_bus_watchdog_stops_the_motor_and_locks_goals(sdk):
    port, ph = sdk
    assert ph.write1ByteTxRx(port, 1, reg.OPERATING_MODE.address, reg.OPERATING_MODE_PWM) == (0, 0)
    assert ph.write2ByteTxRx(port, 1, reg.GOAL_PWM.address, 200) == (0, 0)
    assert ph.write1ByteTxRx(port, 1, reg.TORQUE_ENABLE.address, 1) == (0, 0)
    assert ph.write1ByteTxRx(port, 1, reg.BUS_WATCHDOG.address, 3) == (0, 0)  # 60 ms
    time.sleep(0.3)
    assert ph.read1ByteTxRx(port, 1, reg.BUS_WATCHDOG.address)[0] == 0xFF  # -1: tripped
    assert ph.read2ByteTxRx(port, 1, reg.PRESENT_PWM.address)[0] == 0  # the motor stopped
    assert ph.read2ByteTxRx(port, 1, reg.GOAL_PWM.address)[0] == 200  # kept, but read-only
    assert ph.write2ByteTxRx(port, 1, reg.GOAL_PWM.address, 100)[1] == reg.ERR_DATA_RANGE
    assert ph.write1ByteTxRx(port, 1, reg.BUS_WATCHDOG.address, 0) == (0, 0)
    assert ph.write2ByteTxRx(port, 1, reg.GOAL_PWM.address, 100) == (0, 0)


def test_status_return_level_silences_write_replies(sdk):
    port, ph = sdk
    assert ph.write1ByteTxRx(port, 2, reg.STATUS_RETURN_LEVEL.address, 1) == (0, 0)
    assert ph.write1ByteTxRx(port, 2, reg.LED.address, 1)[0] == COMM_RX_TIMEOUT
    assert ph.read1ByteTxRx(port, 2, reg.LED.address) == (1, COMM_SUCCESS, 0)


# -- in-process unit tests of the emulator's firmware rules ---------------------------------


class _Recorder:
    def __init__(self):
        self.sent: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.sent.append(data)


def _bus(faults=()):
    bus = ServoBusEmulator(SimpleMotorPlant(seed=0), [parse_fault(f) for f in faults], RigConfig())
    bus._pty = _Recorder()
    return bus


def test_return_delay_time_is_honoured(monkeypatch):
    import haptic.virtual.servo_emulator as emu

    slept = []
    monkeypatch.setattr(emu.time, "sleep", slept.append)
    bus = _bus()
    bus._handle(dp.Packet(1, dp.INST_PING, b""), time.monotonic())
    assert slept == [pytest.approx(250 * 2e-6)]
    bus.servos[0].set(reg.RETURN_DELAY_TIME, 0)
    bus._handle(dp.Packet(1, dp.INST_PING, b""), time.monotonic())
    assert len(slept) == 1 and len(bus._pty.sent) == 2


def test_sync_read_answers_in_request_order_and_skips_absent_ids():
    bus = _bus()
    for sv in bus.servos:
        sv.set(reg.RETURN_DELAY_TIME, 0)
    bus._handle(
        dp.Packet(dp.BROADCAST_ID, dp.INST_SYNC_READ, bytes([64, 0, 1, 0, 2, 9, 1])),
        time.monotonic(),
    )
    ids = [pkt[4] for pkt in bus._pty.sent]
    assert ids == [2, 1]


def test_late_reply_fault_sends_each_reply_one_instruction_late():
    bus = _bus(["servos.late_reply=2"])
    for sv in bus.servos:
        sv.set(reg.RETURN_DELAY_TIME, 0)
    ping = dp.Packet(1, dp.INST_PING, b"")
    read_fw = dp.Packet(1, dp.INST_READ, bytes([reg.FIRMWARE_VERSION.address, 0, 1, 0]))
    pong = dp.encode_status(1, 0, bytes([1060 & 0xFF, 1060 >> 8, 46]))
    bus._on_packet(ping, time.monotonic())
    assert bus._pty.sent == []  # held: the host times out
    bus._on_packet(ping, time.monotonic())
    assert bus._pty.sent == [pong]  # the first reply, in the retry; the retry's own is held
    bus._on_packet(read_fw, time.monotonic())
    # the retry's PONG lands in the READ, ahead of the READ's own reply, in one write
    assert bus._pty.sent[1:] == [pong + dp.encode_status(1, 0, bytes([46]))]
    bus._on_packet(ping, time.monotonic())  # two were late: the bus is healthy again
    assert bus._pty.sent[2:] == [pong] and bus.late_replies == 2
    with pytest.raises(UsageError, match="count of replies"):
        _bus(["servos.late_reply=0.5"])


def test_overload_fault_latches_until_reboot():
    bus = _bus(["servos.overload=2"])
    sv1, sv2 = bus.servos
    for sv in bus.servos:
        assert sv.write(reg.TORQUE_ENABLE.address, b"\x01") == 0
    now = time.monotonic()
    bus._tick(now, now)  # torque went on: the clock of the faults starts
    bus._tick(now + 0.01, now)
    assert sv2.hardware_error == reg.HW_OVERLOAD and not sv2.torque_on and sv1.torque_on
    assert sv2.status_error() == reg.ERR_ALERT and sv1.status_error() == 0
    assert sv2.write(reg.TORQUE_ENABLE.address, b"\x01") == reg.ERR_RESULT_FAIL
    sv2.reboot()
    assert sv2.hardware_error == 0
    assert sv2.write(reg.TORQUE_ENABLE.address, b"\x01") == 0


def test_xl430_mode_write_resets_goal_pwm():
    sv = Xl430(1, 0, SimpleMotorPlant(seed=0))
    assert sv.write(reg.PWM_LIMIT.address, (300).to_bytes(2, "little")) == 0
    assert sv.write(reg.GOAL_PWM.address, (10).to_bytes(2, "little")) == 0
    assert sv.write(reg.OPERATING_MODE.address, bytes([reg.OPERATING_MODE_PWM])) == 0
    assert sv.get(reg.GOAL_PWM) == 300


class _Pty(_Recorder):
    """The emulator's pty as its watchdog sees it: whether host bytes wait unread."""

    def __init__(self, waiting: bool = False):
        super().__init__()
        self.waiting = waiting

    def has_input(self) -> bool:
        return self.waiting


def _armed(units: int = 5, goal: int = 200) -> tuple[Xl430, SimpleMotorPlant]:
    plant = SimpleMotorPlant(seed=0)
    sv = Xl430(1, 0, plant)
    assert sv.write(reg.OPERATING_MODE.address, bytes([reg.OPERATING_MODE_PWM])) == 0
    assert sv.write(reg.GOAL_PWM.address, goal.to_bytes(2, "little")) == 0
    assert sv.write(reg.BUS_WATCHDOG.address, bytes([units])) == 0
    assert sv.write(reg.TORQUE_ENABLE.address, b"\x01") == 0
    return sv, plant


def test_bus_watchdog_follows_the_e_manual():
    """ROBOTIS e-manual, Bus Watchdog (98): 0 off and clears the error, 1..127 armed in 20 ms
    units, -1 the error state; goal values read-only (range error) while it is -1."""
    sv, plant = _armed(units=5)  # 100 ms
    assert not sv.watchdog_expired(0.09) and sv.get(reg.BUS_WATCHDOG) == 5
    assert plant.servo_state(0).pwm_frac > 0
    assert sv.watchdog_expired(0.11)
    assert sv.get(reg.BUS_WATCHDOG) == -1 and sv.torque_on  # it stops, torque stays on
    assert plant.servo_state(0).pwm_frac == 0.0
    assert sv.get(reg.GOAL_PWM) == 200
    assert sv.write(reg.GOAL_PWM.address, (50).to_bytes(2, "little")) == reg.ERR_DATA_RANGE
    assert sv.write(reg.BUS_WATCHDOG.address, bytes([5])) == reg.ERR_DATA_RANGE  # only 0 clears
    assert sv.write(reg.BUS_WATCHDOG.address, b"\xff") == reg.ERR_DATA_RANGE  # -1 is the servo's
    assert sv.write(reg.TORQUE_ENABLE.address, b"\x00") == 0
    assert sv.get(reg.BUS_WATCHDOG) == -1  # torque off does not clear it
    assert sv.write(reg.BUS_WATCHDOG.address, b"\x00") == 0
    assert sv.write(reg.GOAL_PWM.address, (0).to_bytes(2, "little")) == 0
    # torque off: the watchdog does not watch
    assert sv.write(reg.BUS_WATCHDOG.address, bytes([1])) == 0
    assert not sv.watchdog_expired(10.0) and sv.get(reg.BUS_WATCHDOG) == 1


def test_watchdog_silence_is_packets_not_the_emulators_own_wakeups():
    """A starved emulator thread that wakes late must not trip while host bytes wait unread."""
    bus = _bus()
    bus._pty = _Pty(waiting=True)
    for sv in bus.servos:
        assert sv.write(reg.BUS_WATCHDOG.address, bytes([5])) == 0
        assert sv.write(reg.TORQUE_ENABLE.address, b"\x01") == 0
    now = time.monotonic()
    bus._tick(now, now - 1.0)  # a second since the last packet it parsed, but bytes wait
    assert all(sv.get(reg.BUS_WATCHDOG) == 5 for sv in bus.servos) and bus.watchdog_trips == 0
    bus._pty.waiting = False  # nothing waiting: the host really went quiet
    bus._tick(now, now - 1.0)
    assert all(sv.get(reg.BUS_WATCHDOG) == -1 for sv in bus.servos) and bus.watchdog_trips == 2

"""The twin as any Dynamixel client sees it: the unmodified dynamixel-sdk over the pty, doing
what ROBOTIS's protocol 2.0 example programs do (written here, not copied), on a bench rig
(servos without end stops). A wait is bounded by the servo's own clock (its Realtime Tick),
never by the host's clock or a count of reads: a quiet host reads thousands of times before
a move of three turns is done, a loaded one may see the servo's time pass in big steps."""

from __future__ import annotations

import pytest
from dynamixel_sdk import (
    COMM_SUCCESS,
    GroupBulkRead,
    GroupBulkWrite,
    GroupSyncRead,
    PacketHandler,
    PortHandler,
)

from haptic.drivers import dxl_registers as reg
from haptic.virtual import xl430_table as tbl
from haptic.virtual.rig import VirtualRig

BAUD = 1_000_000
#: a move not done after this much of the servo's own time (ms) is a hang; the longest move
#: here (three turns) takes a few seconds of it
MAX_DEVICE_MS = 60_000


@pytest.fixture(scope="module")
def bus():
    with VirtualRig(plant="bench", seed=3) as rig:
        port = PortHandler(rig.endpoints["servos"]["port"])
        assert port.openPort() and port.setBaudRate(BAUD)
        ph = PacketHandler(2.0)
        yield port, ph
        for i in (1, 2):
            ph.write1ByteTxRx(port, i, reg.TORQUE_ENABLE.address, 0)
        port.closePort()


def _ok(result) -> None:
    comm, err = result[-2:] if len(result) == 3 else result
    assert (comm, err) == (COMM_SUCCESS, 0), result


def _read4(port, ph, sid, address) -> int:
    value, comm, err = ph.read4ByteTxRx(port, sid, address)
    assert comm == COMM_SUCCESS and err == 0
    return value - (1 << 32) if value >= 1 << 31 else value


def _tick_ms(port, ph, sid) -> int:
    value, comm, err = ph.read2ByteTxRx(port, sid, tbl.REALTIME_TICK.address)
    assert comm == COMM_SUCCESS and err == 0
    return value


def _wait(port, ph, sid, done, what: str) -> None:
    """Poll ``done()`` until it holds; fail once MAX_DEVICE_MS of servo ``sid``'s own clock
    (Realtime Tick, ms, wrapping at 32768) has passed without it."""
    last, elapsed = _tick_ms(port, ph, sid), 0
    while not done():
        now = _tick_ms(port, ph, sid)
        elapsed += (now - last) % 32768
        last = now
        if elapsed > MAX_DEVICE_MS:
            raise AssertionError(f"servo {sid}: {what} (after {elapsed} ms of its own clock)")


def _move(port, ph, sid, goal: int) -> None:
    """Goal Position, then read until within 20 pulses (the vendor programs' threshold)."""
    _ok(ph.write4ByteTxRx(port, sid, reg.GOAL_POSITION.address, goal & 0xFFFFFFFF))
    _wait(
        port,
        ph,
        sid,
        lambda: abs(_read4(port, ph, sid, reg.PRESENT_POSITION.address) - goal) <= 20,
        f"never reached {goal}",
    )


def _mode(port, ph, sid, mode: int) -> None:
    _ok(ph.write1ByteTxRx(port, sid, reg.TORQUE_ENABLE.address, 0))
    _ok(ph.write1ByteTxRx(port, sid, reg.OPERATING_MODE.address, mode))
    _ok(ph.write1ByteTxRx(port, sid, reg.TORQUE_ENABLE.address, 1))


def test_position_mode_reaches_goals_and_settles(bus):
    port, ph = bus
    _mode(port, ph, 1, reg.OPERATING_MODE_POSITION)
    for goal in (4095, 0, 2048):
        _move(port, ph, 1, goal)

    def at_rest() -> bool:  # it stops: Moving 0, In-Position in Moving Status
        moving, _, _ = ph.read1ByteTxRx(port, 1, tbl.MOVING.address)
        status, _, _ = ph.read1ByteTxRx(port, 1, tbl.MOVING_STATUS.address)
        return moving == 0 and bool(status & 0x01)

    _wait(port, ph, 1, at_rest, "never came to rest in position")
    assert ph.write4ByteTxRx(port, 1, reg.GOAL_POSITION.address, 5000)[1] == reg.ERR_DATA_LIMIT


def test_extended_position_goes_multi_turn_and_clear_brings_it_back(bus):
    port, ph = bus
    _mode(port, ph, 2, reg.OPERATING_MODE_EXTENDED_POSITION)
    _move(port, ph, 2, 3 * 4096 + 100)
    _wait(
        port, ph, 2, lambda: ph.read1ByteTxRx(port, 2, tbl.MOVING.address)[0] == 0, "never stopped"
    )
    _ok(ph.clearMultiTurn(port, 2))
    assert 0 <= _read4(port, ph, 2, reg.PRESENT_POSITION.address) < 4096


def test_velocity_mode_follows_goal_velocity(bus):
    port, ph = bus
    _mode(port, ph, 1, reg.OPERATING_MODE_VELOCITY)
    _ok(ph.write4ByteTxRx(port, 1, tbl.GOAL_VELOCITY.address, 120))
    _wait(
        port,
        ph,
        1,
        lambda: abs(_read4(port, ph, 1, reg.PRESENT_VELOCITY.address) - 120) <= 6,
        "never reached the goal velocity",
    )
    assert ph.write4ByteTxRx(port, 1, tbl.GOAL_VELOCITY.address, 300)[1] == reg.ERR_DATA_LIMIT
    _ok(ph.write4ByteTxRx(port, 1, tbl.GOAL_VELOCITY.address, 0))
    _mode(port, ph, 1, reg.OPERATING_MODE_POSITION)


def test_bulk_and_fast_reads_agree_with_plain_reads(bus):
    port, ph = bus
    bw = GroupBulkWrite(port, ph)
    assert bw.addParam(1, reg.LED.address, 1, [1]) and bw.addParam(2, reg.LED.address, 1, [0])
    assert bw.txPacket() == COMM_SUCCESS
    assert ph.read1ByteTxRx(port, 1, reg.LED.address)[0] == 1
    assert ph.read1ByteTxRx(port, 2, reg.LED.address)[0] == 0
    br = GroupBulkRead(port, ph)
    assert br.addParam(1, reg.MODEL_NUMBER.address, 2) and br.addParam(2, reg.ID.address, 1)
    for call in (br.txRxPacket, br.fastBulkRead):
        assert call() == COMM_SUCCESS
        assert br.getData(1, reg.MODEL_NUMBER.address, 2) == reg.MODEL_NUMBER_XL430_W250
        assert br.getData(2, reg.ID.address, 1) == 2
    sr = GroupSyncRead(port, ph, reg.LED.address, 1)
    assert sr.addParam(1) and sr.addParam(2)
    assert sr.fastSyncRead() == COMM_SUCCESS
    assert (sr.getData(1, reg.LED.address, 1), sr.getData(2, reg.LED.address, 1)) == (1, 0)


def test_reg_write_waits_for_action(bus):
    port, ph = bus
    _ok(ph.write1ByteTxRx(port, 2, reg.LED.address, 0))
    _ok(ph.regWriteTxRx(port, 2, reg.LED.address, 1, [1]))
    assert ph.read1ByteTxRx(port, 2, reg.LED.address)[0] == 0
    assert ph.read1ByteTxRx(port, 2, tbl.REGISTERED_INSTRUCTION.address)[0] == 1
    ph.action(port, 2)
    assert ph.read1ByteTxRx(port, 2, reg.LED.address)[0] == 1
    assert ph.read1ByteTxRx(port, 2, tbl.REGISTERED_INSTRUCTION.address)[0] == 0


def test_indirect_address_maps_reads_and_writes(bus):
    port, ph = bus
    _ok(ph.write1ByteTxRx(port, 1, reg.TORQUE_ENABLE.address, 0))
    _ok(ph.write2ByteTxRx(port, 1, 168, reg.LED.address))  # Indirect Address 1 -> LED
    _ok(ph.write1ByteTxRx(port, 1, 224, 0))  # Indirect Data 1
    assert ph.read1ByteTxRx(port, 1, reg.LED.address)[0] == 0
    _ok(ph.write1ByteTxRx(port, 1, 224, 1))
    assert ph.read1ByteTxRx(port, 1, reg.LED.address)[0] == 1
    assert ph.write2ByteTxRx(port, 1, 170, 10)[1] == reg.ERR_DATA_RANGE  # EEPROM: not mappable


def test_factory_reset_and_a_new_baud_rate_take_effect(bus):
    port, ph = bus
    _ok(ph.write1ByteTxRx(port, 2, reg.TORQUE_ENABLE.address, 0))
    _ok(ph.write1ByteTxRx(port, 2, reg.RETURN_DELAY_TIME.address, 0))
    _ok(ph.factoryReset(port, 2, tbl.RESET_KEEP_ID_BAUD))
    for _ in range(200):  # deaf while it restarts
        if ph.ping(port, 2)[1] == COMM_SUCCESS:
            break
    assert ph.read1ByteTxRx(port, 2, reg.RETURN_DELAY_TIME.address)[:2] == (250, COMM_SUCCESS)
    assert ph.factoryReset(port, 2, 0x07)[1] == reg.ERR_DATA_RANGE
    # a new baud rate: answered at the old speed, then only at the new one
    _ok(ph.write1ByteTxRx(port, 2, reg.BAUD_RATE.address, 1))
    assert ph.ping(port, 2)[1] != COMM_SUCCESS
    assert port.setBaudRate(57600)
    assert ph.ping(port, 2)[1] == COMM_SUCCESS
    _ok(ph.write1ByteTxRx(port, 2, reg.BAUD_RATE.address, 3))
    assert port.setBaudRate(BAUD)
    assert ph.ping(port, 2)[1] == COMM_SUCCESS

"""The twin's servo model in-process, on a simulated clock (no wall-clock timing): profiles,
Drive Mode, Homing Offset, CLEAR, FACTORY RESET, Status Return Level, the FAST answer."""

from __future__ import annotations

import time

from haptic.drivers import dxl_registers as reg
from haptic.virtual import dxl_group
from haptic.virtual import dxl_packet as dp
from haptic.virtual import xl430_table as tbl
from haptic.virtual.simple_plant import SimpleMotorPlant
from haptic.virtual.xl430 import Xl430


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _servo() -> tuple[Xl430, Clock]:
    clock = Clock()
    plant = SimpleMotorPlant(seed=0, travel_deg=(-1e9, 1e9), clock=clock)
    return Xl430(1, 0, plant, clock=clock), clock


def _w(sv: Xl430, r: reg.Register, value: int) -> None:
    assert sv.write(r.address, r.encode(value)) == 0, r.name


def _run(sv: Xl430, clock: Clock, seconds: float, tick: float = 0.01) -> None:
    for _ in range(int(round(seconds / tick))):
        clock.t += tick
        sv.step()


def _ticks_to_reach(sv: Xl430, clock: Clock, goal: int, limit_s: float = 10.0) -> float:
    t0 = clock.t
    while clock.t - t0 < limit_s:
        _run(sv, clock, 0.01)
        sv.read(0, 1)
        if abs(sv.get(reg.PRESENT_POSITION) - goal) <= 20:
            return clock.t - t0
    raise AssertionError(f"never reached {goal}: at {sv.get(reg.PRESENT_POSITION)}")


def test_time_based_profile_takes_the_time_it_is_given():
    sv, clock = _servo()
    _w(sv, reg.DRIVE_MODE, tbl.DRIVE_TIME_BASED)
    _w(sv, tbl.PROFILE_VELOCITY, 1500)  # the whole move: 1.5 s
    _w(sv, tbl.PROFILE_ACCELERATION, 300)
    _w(sv, reg.TORQUE_ENABLE, 1)
    _w(sv, reg.GOAL_POSITION, 2000)
    took = _ticks_to_reach(sv, clock, 2000)
    assert 1.3 <= took <= 1.7, took
    sv.read(0, 1)
    assert sv.mem[tbl.MOVING_STATUS.address] >> 4 == 3  # trapezoidal


def test_profile_velocity_limits_the_speed_and_moving_follows_the_profile():
    sv, clock = _servo()
    _w(sv, tbl.PROFILE_VELOCITY, 50)  # 11.45 rpm: 782 pulses/s
    _w(sv, reg.TORQUE_ENABLE, 1)
    _w(sv, reg.GOAL_POSITION, 1564)
    _run(sv, clock, 0.5)
    sv.read(0, 1)
    assert sv.mem[tbl.MOVING.address] == 1 and sv.mem[tbl.MOVING_STATUS.address] & 0x02
    assert abs(sv.get(reg.PRESENT_VELOCITY) - 50) <= 5
    took = _ticks_to_reach(sv, clock, 1564)
    assert 1.3 <= took + 0.5 <= 2.3
    _run(sv, clock, 0.5)
    sv.read(0, 1)
    assert sv.mem[tbl.MOVING.address] == 0 and sv.mem[tbl.MOVING_STATUS.address] & 0x01


def test_reverse_drive_mode_and_homing_offset_shape_the_position():
    sv, clock = _servo()
    _w(sv, reg.OPERATING_MODE, reg.OPERATING_MODE_PWM)
    _w(sv, reg.DRIVE_MODE, tbl.DRIVE_REVERSE)
    _w(sv, tbl.HOMING_OFFSET, 1000)
    sv.read(0, 1)
    assert sv.get(reg.PRESENT_POSITION) == 1000
    _w(sv, reg.TORQUE_ENABLE, 1)
    _w(sv, reg.GOAL_PWM, 300)
    _run(sv, clock, 0.3)
    sv.read(0, 1)
    # a positive PWM turns the shaft the other way, and the position reads it so
    assert sv.get(reg.PRESENT_POSITION) > 1100 and sv.get(reg.PRESENT_VELOCITY) > 0
    assert sv.plant.servo_state(0).velocity_dps < 0


def test_clear_is_refused_while_moving_and_brings_extended_position_back_within_a_turn():
    sv, clock = _servo()
    _w(sv, reg.OPERATING_MODE, reg.OPERATING_MODE_EXTENDED_POSITION)
    _w(sv, reg.TORQUE_ENABLE, 1)
    _w(sv, reg.GOAL_POSITION, 3 * 4096 + 500)
    _run(sv, clock, 0.5)
    assert sv.clear_multi_turn() == reg.ERR_RESULT_FAIL
    _ticks_to_reach(sv, clock, 3 * 4096 + 500)
    _run(sv, clock, 0.5)
    assert sv.clear_multi_turn() == 0
    sv.read(0, 1)
    assert abs(sv.get(reg.PRESENT_POSITION) - 500) <= 20
    assert sv.get(reg.GOAL_POSITION) == sv.get(reg.PRESENT_POSITION)  # it stays put


def test_factory_reset_options_and_status_return_level():
    from haptic.config import RigConfig
    from haptic.virtual.servo_emulator import ServoBusEmulator

    bus = ServoBusEmulator(SimpleMotorPlant(seed=0), [], RigConfig())

    class Line:
        sent: list[bytes] = []

        def write(self, data: bytes) -> None:
            self.sent.append(data)

    bus._pty = Line()
    left, right = bus.servos
    for sv in bus.servos:
        sv.set(reg.RETURN_DELAY_TIME, 0)
    now = time.monotonic()
    # a broadcast reset-all is ignored; a broadcast reset keeping the ID is not
    bus._handle(dp.Packet(dp.BROADCAST_ID, dp.INST_FACTORY_RESET, b"\xff"), now)
    assert (left.servo_id, left.get(reg.RETURN_DELAY_TIME)) == (1, 0)
    bus._handle(dp.Packet(dp.BROADCAST_ID, dp.INST_FACTORY_RESET, b"\x01"), now)
    assert (left.servo_id, right.servo_id) == (1, 2) and left.get(reg.RETURN_DELAY_TIME) == 250
    assert left.get(reg.BAUD_RATE) == 1  # back at 57600: the host must follow
    for sv in bus.servos:
        sv.set(reg.RETURN_DELAY_TIME, 0)
    right.set(reg.STATUS_RETURN_LEVEL, 0)
    n = len(Line.sent)
    bus._handle(dp.Packet(2, dp.INST_WRITE, bytes([reg.LED.address, 0, 1])), now)
    assert len(Line.sent) == n and right.get(reg.LED) == 1  # done, unanswered
    bus._handle(dp.Packet(2, dp.INST_PING, b""), now)
    assert len(Line.sent) == n + 1  # PING always answers


def test_fast_answer_is_one_packet_whose_crc_covers_every_block():
    pkt = dxl_group.fast_reply([(1, 0, b"\x10\x20"), (2, 0x80, b"\x30\x40")])
    assert pkt[:4] == dp.HEADER and pkt[4] == dp.BROADCAST_ID and pkt[7] == dp.INST_STATUS
    assert (pkt[5] | pkt[6] << 8) == len(pkt) - 7
    assert dp.crc16(pkt[:-2]) == pkt[-2] | pkt[-1] << 8
    assert pkt[8:10] == b"\x00\x01" and pkt[14:16] == b"\x80\x02"

"""Differential check: haptic's driver register table and the twin's control table against
the XL430-W250 e-manual's control table, transcribed here by hand from the e-manual
(emanual.robotis.com/docs/en/dxl/x/xl430-w250/, "Control Table"); and the twin's behaviour
(initial values read back, read-only registers refused) against the same transcription."""

from __future__ import annotations

import pytest

from haptic.drivers import dxl_registers as reg
from haptic.virtual import xl430_table as tbl
from haptic.virtual.simple_plant import SimpleMotorPlant
from haptic.virtual.xl430 import Xl430

# address, size, name, access, initial value (None where the e-manual gives "-")
E_MANUAL = [
    (0, 2, "Model Number", "R", 1060),
    (2, 4, "Model Information", "R", None),
    (6, 1, "Firmware Version", "R", None),
    (7, 1, "ID", "RW", 1),
    (8, 1, "Baud Rate", "RW", 1),
    (9, 1, "Return Delay Time", "RW", 250),
    (10, 1, "Drive Mode", "RW", 0),
    (11, 1, "Operating Mode", "RW", 3),
    (12, 1, "Secondary(Shadow) ID", "RW", 255),
    (13, 1, "Protocol Type", "RW", 2),
    (20, 4, "Homing Offset", "RW", 0),
    (24, 4, "Moving Threshold", "RW", 10),
    (31, 1, "Temperature Limit", "RW", 72),
    (32, 2, "Max Voltage Limit", "RW", 140),
    (34, 2, "Min Voltage Limit", "RW", 60),
    (36, 2, "PWM Limit", "RW", 885),
    (44, 4, "Velocity Limit", "RW", 265),
    (48, 4, "Max Position Limit", "RW", 4095),
    (52, 4, "Min Position Limit", "RW", 0),
    (60, 1, "Startup Configuration", "RW", 0),
    (63, 1, "Shutdown", "RW", 52),
    (64, 1, "Torque Enable", "RW", 0),
    (65, 1, "LED", "RW", 0),
    (68, 1, "Status Return Level", "RW", 2),
    (69, 1, "Registered Instruction", "R", 0),
    (70, 1, "Hardware Error Status", "R", 0),
    (76, 2, "Velocity I Gain", "RW", 1000),
    (78, 2, "Velocity P Gain", "RW", 100),
    (80, 2, "Position D Gain", "RW", 4000),
    (82, 2, "Position I Gain", "RW", 0),
    (84, 2, "Position P Gain", "RW", 640),
    (88, 2, "Feedforward 2nd Gain", "RW", 0),
    (90, 2, "Feedforward 1st Gain", "RW", 0),
    (98, 1, "Bus Watchdog", "RW", 0),
    (100, 2, "Goal PWM", "RW", None),
    (104, 4, "Goal Velocity", "RW", None),
    (108, 4, "Profile Acceleration", "RW", 0),
    (112, 4, "Profile Velocity", "RW", 0),
    (116, 4, "Goal Position", "RW", None),
    (120, 2, "Realtime Tick", "R", None),
    (122, 1, "Moving", "R", 0),
    (123, 1, "Moving Status", "R", 0),
    (124, 2, "Present PWM", "R", None),
    (126, 2, "Present Load", "R", None),
    (128, 4, "Present Velocity", "R", None),
    (132, 4, "Present Position", "R", None),
    (136, 4, "Velocity Trajectory", "R", None),
    (140, 4, "Position Trajectory", "R", None),
    (144, 2, "Present Input Voltage", "R", None),
    (146, 1, "Present Temperature", "R", None),
    (147, 1, "Backup Ready", "R", None),
]
# Indirect Address 1..28 at 168 (initial 224..251), Data 1..28 at 224; 29..56 at 578 / 634
for _n in range(28):
    E_MANUAL += [
        (168 + 2 * _n, 2, f"Indirect Address {_n + 1}", "RW", 224 + _n),
        (224 + _n, 1, f"Indirect Data {_n + 1}", "RW", 0),
        (578 + 2 * _n, 2, f"Indirect Address {_n + 29}", "RW", 634 + _n),
        (634 + _n, 1, f"Indirect Data {_n + 29}", "RW", 0),
    ]
BY_ADDRESS = {row[0]: row for row in E_MANUAL}


def _agree(r: reg.Register) -> None:
    assert r.address in BY_ADDRESS, f"{r.name} ({r.address}) is not in the e-manual's table"
    address, size, name, access, initial = BY_ADDRESS[r.address]
    assert (r.name, r.size, r.writable) == (name, size, access == "RW"), r
    if initial is not None:
        assert r.default == initial, r


@pytest.mark.parametrize("r", reg.REGISTERS, ids=lambda r: r.name)
def test_driver_table_matches_the_e_manual(r):
    _agree(r)


def test_twin_table_is_the_e_manuals_whole_table():
    assert sorted(r.address for r in tbl.TABLE) == sorted(BY_ADDRESS)
    for r in tbl.TABLE:
        _agree(r)


def test_twin_answers_the_e_manuals_initial_values_and_refuses_read_only_registers():
    sv = Xl430(1, 0, SimpleMotorPlant(seed=0))
    for address, size, name, access, initial in E_MANUAL:
        err, data = sv.read(address, size)
        assert err == 0, name
        if initial is not None and name not in ("Moving", "Moving Status"):
            assert int.from_bytes(data, "little") == initial, name
        if access == "R":
            assert sv.write(address, bytes(size)) == reg.ERR_ACCESS, name
    # EEPROM refuses writes with torque on; RAM takes them
    assert sv.write(reg.TORQUE_ENABLE.address, b"\x01") == 0
    assert sv.write(reg.ID.address, b"\x05") == reg.ERR_ACCESS
    assert sv.write(reg.LED.address, b"\x01") == 0

"""`haptic rig setup` end to end on servos as they leave the factory, and the twin's rules
that make it a test: a shared ID collides, a new baud rate is heard only at that speed."""

from __future__ import annotations

import json
import signal
import time

import pytest
from click.testing import CliRunner

from haptic.acquisition.rig_check import FAIL, check_rig
from haptic.cli import cli
from haptic.config import RigConfig, with_overrides
from haptic.drivers import dxl_registers as reg
from haptic.virtual import dxl_packet as dp
from haptic.virtual.rig import VirtualRig
from haptic.virtual.servo_emulator import ServoBusEmulator
from haptic.virtual.simple_plant import SimpleMotorPlant


def _setup(port: str, *extra: str) -> dict:
    # two speeds, not eight: the factory's and the rig's are where these servos can be
    args = ["rig", "setup", "--port", port, "--json", "--baud", "57600", "--baud", "1000000"]
    res = CliRunner().invoke(cli, [*args, *extra])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_two_factory_servos_one_at_a_time_then_rig_check_passes():
    with VirtualRig(plant="simple", servos="factory", seed=1) as rig:
        port = rig.endpoints["servos"]["port"]
        dry = _setup(port, "--dry-run")
        assert not dry["applied"] and [f["servo_id"] for f in dry["found"]] == [1]
        first = _setup(port, "--yes")
        assert first["applied"] and first["plans"][0]["finger"] == "left"
        rig.proc.send_signal(signal.SIGUSR1)  # plug in the second servo
        for _ in range(100):  # the rig handles the signal on its own time
            second = _setup(port, "--yes")
            if len(second["found"]) == 2:
                break
            time.sleep(0.05)
        plans = {p["finger"]: p for p in second["plans"]}
        assert plans["left"]["changes"] == []
        assert {c["register"]: c["new"] for c in plans["right"]["changes"]}["ID"] == 2
        again = _setup(port, "--yes")
        assert not again["applied"] and all(p["changes"] == [] for p in again["plans"])
        cfg = with_overrides(rig.config(), "test", servos={"baudrate": 1_000_000})
        results = check_rig(cfg, stream_s=0.3)
        assert not [r for r in results if r.status == FAIL], results


def _bus(factory: bool) -> ServoBusEmulator:
    bus = ServoBusEmulator(SimpleMotorPlant(seed=0), [], RigConfig(), factory=factory)

    class Line:
        baud = 57600
        sent: list[bytes] = []

        def write(self, data: bytes) -> None:
            self.sent.append(data)

        def baudrate(self) -> int:
            return self.baud

    bus._pty = Line()
    for sv in bus.servos + bus._unplugged:
        sv.set(reg.RETURN_DELAY_TIME, 0)
    return bus


def test_servos_sharing_an_id_collide_and_both_act():
    bus = _bus(factory=True)
    assert bus.connect_next() and not bus.connect_next()
    read = dp.Packet(1, dp.INST_READ, bytes([reg.MODEL_NUMBER.address, 0, 2, 0]))
    bus._handle(read, time.monotonic())
    (reply,) = bus._pty.sent
    with pytest.raises(dp.PacketError):  # garbled: the host sees a corrupt packet
        p = dp.PacketParser()
        p.feed(reply)
        p.next_packet()
    write_led = dp.Packet(1, dp.INST_WRITE, bytes([reg.LED.address, 0, 1]))
    bus._handle(write_led, time.monotonic())
    assert [sv.get(reg.LED) for sv in bus.servos] == [1, 1]


def test_a_servo_hears_only_its_own_baud_rate():
    bus = _bus(factory=True)
    ping = dp.Packet(1, dp.INST_PING, b"")
    bus._pty.baud = 1_000_000
    bus._handle(ping, time.monotonic())
    assert bus._pty.sent == []
    bus._pty.baud = 57600
    bus._handle(ping, time.monotonic())
    assert len(bus._pty.sent) == 1
    # the new rate after the status packet: that packet still goes out at the old one
    bus._handle(dp.Packet(1, dp.INST_WRITE, bytes([reg.BAUD_RATE.address, 0, 3])), time.monotonic())
    assert len(bus._pty.sent) == 2
    bus._handle(ping, time.monotonic())
    assert len(bus._pty.sent) == 2
    bus._pty.baud = 1_000_000
    bus._handle(ping, time.monotonic())
    assert len(bus._pty.sent) == 3
    # a new ID answers its own write from the old one
    bus._handle(dp.Packet(1, dp.INST_WRITE, bytes([reg.ID.address, 0, 7])), time.monotonic())
    assert bus._pty.sent[-1][4] == 1 and bus.servos[0].servo_id == 7


def test_setup_refuses_a_foreign_model_and_old_firmware():
    from haptic.acquisition import servo_setup as ss
    from haptic.errors import ServoError

    class Bus:
        port_name = "/dev/null"

    with pytest.raises(ServoError, match="model 1200"):
        ss.plan(Bus(), [ss.Found(57600, 1, 1200, 46)], RigConfig())
    with pytest.raises(ServoError, match="firmware v37"):
        ss.plan(Bus(), [ss.Found(57600, 1, 1060, 37)], RigConfig())
    with pytest.raises(ServoError, match="two fingers"):
        ss.plan(Bus(), [ss.Found(57600, i, 1060, 46) for i in (3, 4, 5)], RigConfig())

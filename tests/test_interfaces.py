"""Every real driver and its virtual twin satisfy the device interface of their kind, and work.

Per pair: a runtime isinstance check against ``haptic.drivers.interfaces``, then a real round
trip (open, the stream methods the recorder uses, stats, close): the real driver against the
device emulator, and the twin that ``haptic.devices.make`` builds from a ``virtual://`` URL.
"""

from __future__ import annotations

import pytest

from haptic import devices
from haptic.config import AdcConfig, RigConfig, ServoConfig, TekscanConfig
from haptic.drivers import interfaces as itf
from haptic.drivers.dynamixel import ServoBus
from haptic.drivers.potentiometer import PotentiometerBoard
from haptic.drivers.tekscan_bridge import TekscanBridgeClient
from haptic.virtual.adc_board import VirtualAdcBoard
from haptic.virtual.rig import VirtualRig
from haptic.virtual.tekscan_bridge import VirtualTekscanBridge
from haptic.virtual.twin import VirtualPotentiometerBoard, VirtualServoBus, VirtualTekscanClient


def _servo_round_trip(bus) -> None:
    assert isinstance(bus, itf.ServoBus) and isinstance(bus, itf.Device)
    assert not isinstance(bus, itf.JointAngleSensor)
    with bus:
        s = bus.read_sample()
        assert len(s.position_deg) == 2 and len(s.load_frac) == 2
        with bus.ep_session():
            bus.write_pwm((0.1, 0.1))
            bus.read_sample()
            bus.check_hardware_errors()
        assert bus.stats.transactions > 0
        assert bus.where.startswith("/dev/")


def _adc_round_trip(board) -> None:
    assert isinstance(board, itf.JointAngleSensor) and not isinstance(board, itf.ServoBus)
    with board:
        assert board.is_open
        board.start(200.0)
        got = board.read(5, timeout_s=5.0)
        assert len(got) >= 5 and len(got[0].angle_deg) == 2
        board.read_available()
        board.stop()
        assert board.stats.frames >= 5
    assert not board.is_open


def _tekscan_round_trip(client) -> None:
    assert isinstance(client, itf.TactileSource) and not isinstance(client, itf.JointAngleSensor)
    with client:
        frames = client.read(2, timeout_s=5.0)
        assert frames[0].raw.shape == (28, 50)
        client.read_available()
        assert client.stats.frames >= 2


def test_servo_bus_real_driver():
    with VirtualRig(plant="simple") as rig:
        cfg = rig.config()
        _servo_round_trip(ServoBus.from_config(cfg.servos))


def test_servo_bus_virtual_twin():
    twin = devices.make("servos", RigConfig(servos=ServoConfig(port="virtual://?plant=simple")))
    assert isinstance(twin, VirtualServoBus)
    _servo_round_trip(twin)
    assert twin._rig is None  # its rig went with it


def test_joint_angle_sensor_real_driver(still_plant):
    with VirtualAdcBoard(still_plant, seed=1) as vb:
        _adc_round_trip(PotentiometerBoard.from_config(AdcConfig(port=vb.port)))


def test_joint_angle_sensor_virtual_twin():
    twin = devices.make("adc", RigConfig(adc=AdcConfig(port="virtual://sponge?seed=4")))
    assert isinstance(twin, VirtualPotentiometerBoard)
    _adc_round_trip(twin)


def test_tactile_source_real_driver(still_plant):
    bridge = VirtualTekscanBridge(still_plant, [], seed=1)
    ep = bridge.start()
    try:
        cfg = RigConfig(tekscan=TekscanConfig(host=f"tcp://{ep['host']}:{ep['port']}"))
        client = devices.make("tekscan", cfg)
        assert type(client) is TekscanBridgeClient and client.port == ep["port"]
        _tekscan_round_trip(client)
    finally:
        bridge.stop()


def test_tactile_source_virtual_twin():
    twin = devices.make(
        "tekscan", RigConfig(tekscan=TekscanConfig(host="virtual://")), reconnect=False
    )
    assert isinstance(twin, VirtualTekscanClient) and twin.reconnect is False
    _tekscan_round_trip(twin)


def test_a_twin_that_fails_to_open_leaves_no_rig(monkeypatch):
    twin = devices.make(
        "adc", RigConfig(adc=AdcConfig(port="virtual://?fault=adc.mute", timeout_s=0.3))
    )
    from haptic.errors import AdcError

    with pytest.raises(AdcError, match="no reply"):
        twin.open()
    assert twin._rig is None

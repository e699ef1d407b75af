"""URLs choose the device: the scheme registry, virtual:// parameters, ``served``, plugins,
and ``haptic rig check`` over ``spy://`` and ``virtual://`` URLs."""

from __future__ import annotations

import json
import sys

import pytest
from click.testing import CliRunner

from haptic import devices
from haptic.cli import cli
from haptic.config import AdcConfig, RigConfig, ServoConfig, TekscanConfig
from haptic.drivers.potentiometer import PotentiometerBoard
from haptic.errors import ConfigError, UsageError
from haptic.virtual.adc_board import VirtualAdcBoard


def test_virtual_url_round_trips():
    p = devices.VirtualParams(
        object_name="sponge", seed=3, faults=("servos.drop_reply=0.2", "adc.stall@3")
    )
    assert devices.parse_virtual(p.url()) == p
    assert devices.parse_virtual("virtual://") == devices.VirtualParams()
    assert devices.parse_virtual("virtual://?object=cube&plant=simple") == devices.VirtualParams(
        "cube", plant="simple"
    )
    assert devices.parse_virtual("virtual://?adc=firmware").adc == "firmware"
    assert devices.parse_virtual(devices.VirtualParams(adc="firmware").url()).adc == "firmware"


@pytest.mark.parametrize(
    "url, words",
    [
        ("virtual://?colour=red", "unknown parameter 'colour'"),
        ("virtual://?seed=x", "seed must be an integer"),
    ],
)
def test_bad_virtual_urls_say_what_is_allowed(url, words):
    with pytest.raises(ConfigError, match=words):
        devices.parse_virtual(url)


def test_scheme_errors_name_the_key_and_what_fits():
    with pytest.raises(ConfigError, match=r"servos.port = 'spy:///dev/x'.*ADC board only"):
        devices.make("servos", RigConfig(servos=ServoConfig(port="spy:///dev/x")))
    with pytest.raises(ConfigError, match=r"no device is registered for ftp://") as e:
        devices.make("adc", RigConfig(adc=AdcConfig(port="ftp://x")))
    assert "spy://" in e.value.hint and devices.ENTRY_POINT_GROUP in e.value.hint
    with pytest.raises(ConfigError, match="tcp:// is for the Tekscan bridge"):
        devices.make("adc", RigConfig(adc=AdcConfig(port="tcp://h:1")))
    with pytest.raises(ConfigError, match="port is not a number"):
        devices.make("tekscan", RigConfig(tekscan=TekscanConfig(host="tcp://h:x")))
    with pytest.raises(ConfigError, match="adc.port is not set"):
        devices.make("adc", RigConfig())


def test_tcp_url_and_plain_host_give_the_same_client():
    a = devices.make("tekscan", RigConfig(tekscan=TekscanConfig(host="tcp://10.0.0.5:4000")))
    b = devices.make("tekscan", RigConfig(tekscan=TekscanConfig(host="10.0.0.5", port=4000)))
    assert (a.host, a.port) == (b.host, b.port) == ("10.0.0.5", 4000)


def test_virtual_flag_and_fault_rules():
    cfg = devices.select(
        RigConfig(), virtual=True, object_name="cube", seed=1, faults=("adc.stuck=1",)
    )
    for k in devices.KINDS:
        assert devices.parse_virtual(devices.url_of(cfg, k)) == devices.VirtualParams(
            "cube", 1, ("adc.stuck=1",)
        )
    with pytest.raises(UsageError, match="--fault only applies to a virtual rig"):
        devices.select(
            RigConfig(servos=ServoConfig(port="/dev/ttyUSB0")), virtual=False, faults=("adc.mute",)
        )
    # faults join the config's own virtual:// devices
    cfg = devices.select(
        RigConfig(adc=AdcConfig(port="virtual://?fault=adc.mute")),
        virtual=False,
        faults=("adc.stuck=1",),
    )
    assert devices.parse_virtual(cfg.adc.port).faults == ("adc.mute", "adc.stuck=1")


def test_virtual_devices_share_one_rig_and_must_agree():
    cfg = RigConfig(
        servos=ServoConfig(port="virtual://cube"), adc=AdcConfig(port="virtual://sponge")
    )
    with pytest.raises(ConfigError, match="disagree on the object: cube, sponge"):
        with devices.served(cfg):
            pass


def test_served_names_no_rig_when_nothing_is_described():
    with pytest.raises(ConfigError, match="no rig is described") as e:
        with devices.served(RigConfig(), what="haptic collect"):
            pass
    assert "haptic collect --virtual" in e.value.hint


def test_served_points_virtual_devices_at_one_rig_and_leaves_the_rest():
    cfg = RigConfig(
        servos=ServoConfig(port="virtual://?seed=2"),
        adc=AdcConfig(port="virtual://"),
        tekscan=TekscanConfig(host="tcp://10.1.2.3:5000"),
    )
    with devices.served(cfg) as rig:
        assert rig.source == "virtual" and rig.notes["virtual_seed"] == 2
        assert rig.config.servos.port.startswith("/dev/") and rig.config.adc.port.startswith(
            "/dev/"
        )
        assert rig.config.servos.port != rig.config.adc.port
        assert rig.config.tekscan.host == "tcp://10.1.2.3:5000"  # a real device stays as it was
        assert rig.available == {"servos", "adc", "tekscan"}


# -- a plugin scheme through the entry point group ---------------------------------------------

PLUGIN = """
from haptic.drivers.potentiometer import PotentiometerBoard

def make(kind, value, section, **options):
    # "labboard://PTY": the lab's own board name service, here just the pty behind it
    return PotentiometerBoard(value.split("://", 1)[1], rate_hz=section.rate_hz)
"""


def test_a_plugin_adds_a_scheme_through_its_entry_point(still_plant, tmp_path, monkeypatch):
    (tmp_path / "labboard_plugin.py").write_text(PLUGIN)
    dist = tmp_path / "labboard_plugin-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: labboard-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(
        f"[{devices.ENTRY_POINT_GROUP}]\nlabboard = labboard_plugin:make\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(devices, "_registry", None)
    try:
        assert "labboard" in devices.registry()
        with VirtualAdcBoard(still_plant, seed=1) as vb:
            board = devices.make("adc", RigConfig(adc=AdcConfig(port=f"labboard://{vb.port}")))
            assert type(board) is PotentiometerBoard
            with board:
                board.start(100.0)
                assert len(board.read(3, timeout_s=5.0)) >= 3
                board.stop()
    finally:
        sys.modules.pop("labboard_plugin", None)
        devices._registry = None


# -- haptic rig check over URLs ----------------------------------------------------------------


def _write(tmp_path, text: str):
    p = tmp_path / "haptic.toml"
    p.write_text(text)
    return p


def test_rig_check_with_virtual_urls_for_every_device(no_config):
    cfg = _write(
        no_config,
        '[servos]\nport = "virtual://sponge?seed=1"\n[adc]\nport = "virtual://"\n'
        '[tekscan]\nhost = "virtual://"\n',
    )
    res = CliRunner().invoke(
        cli, ["rig", "check", "--config", str(cfg), "--json", "--seconds", "0.5"]
    )
    out = json.loads(res.output)
    assert res.exit_code == 0, res.output
    assert out["ok"] and out["virtual"] is True
    assert {c["device"].split()[0] for c in out["checks"]} >= {"servo", "adc", "tekscan"}
    assert all(c["status"] != "fail" for c in out["checks"])


def test_rig_check_fault_in_a_virtual_url_fails_that_check(no_config):
    cfg = _write(
        no_config,
        '[servos]\nport = "virtual://"\n[adc]\nport = "virtual://?fault=adc.stuck=1"\n'
        "[tekscan]\nenabled = false\n",
    )
    res = CliRunner().invoke(
        cli, ["rig", "check", "--config", str(cfg), "--json", "--seconds", "0.5"]
    )
    out = json.loads(res.output)
    assert res.exit_code == 1 and out["faults"] == ["adc.stuck=1"]
    failed = [(c["device"], c["check"]) for c in out["checks"] if c["status"] == "fail"]
    assert failed == [("adc", "theta_2r (A1)")]


def test_rig_check_over_spy_shows_the_adc_traffic(still_plant, no_config):
    dump = no_config / "adc-traffic.txt"
    with VirtualAdcBoard(still_plant, seed=2) as vb:
        cfg = _write(
            no_config,
            f'[servos]\nport = "virtual://"\n[adc]\nport = "spy://{vb.port}?file={dump}"\n'
            "[tekscan]\nenabled = false\n",
        )
        res = CliRunner().invoke(
            cli, ["rig", "check", "--config", str(cfg), "--seconds", "0.5", "--json"]
        )
    adc = [c for c in json.loads(res.output)["checks"] if c["device"] == "adc"]
    # the subject is the ADC board behind spy:// (the servo rows are the virtual rig's)
    assert len(adc) == 5 and all(c["status"] == "pass" for c in adc), adc
    text = dump.read_text()
    # pyserial's hexdump: TX lines for the commands sent, RX lines for the frames received
    assert "TX" in text and "RX" in text
    assert text.count("RX") > 10


def test_rig_check_over_spy_dumps_to_stderr_without_a_file(still_plant, no_config, capfd):
    from haptic.acquisition.rig_check import check_adc

    with VirtualAdcBoard(still_plant, seed=2) as vb:
        results = check_adc(RigConfig(adc=AdcConfig(port=f"spy://{vb.port}")), stream_s=0.3)
    assert all(r.status != "fail" for r in results)
    err = capfd.readouterr().err
    assert "TX" in err and "RX" in err


def test_device_option_overrides_one_device_of_the_config():
    base = RigConfig(servos=ServoConfig(port="/dev/ttyUSB0"), adc=AdcConfig(port="/dev/ttyACM0"))
    cfg = devices.select(
        base, virtual=False, urls=("adc=spy:///dev/ttyACM0", "tekscan=tcp://10.0.0.5:47001")
    )
    assert (cfg.servos.port, cfg.adc.port, cfg.tekscan.host) == (
        "/dev/ttyUSB0",
        "spy:///dev/ttyACM0",
        "tcp://10.0.0.5:47001",
    )
    assert cfg.origins["adc.port"] == "--device"
    # after --virtual: the named device leaves the virtual rig, the others stay in it
    cfg = devices.select(base, virtual=True, urls=("servos=/dev/ttyUSB1",))
    assert cfg.servos.port == "/dev/ttyUSB1" and devices.scheme_of(cfg.adc.port) == "virtual"
    for bad in ("adc", "gps=/dev/x", "adc="):
        with pytest.raises(UsageError, match="expected KIND=URL"):
            devices.select(base, virtual=False, urls=(bad,))


def test_rig_check_device_option_over_spy(still_plant, no_config):
    dump = no_config / "traffic.txt"
    with VirtualAdcBoard(still_plant, seed=2) as vb:
        res = CliRunner().invoke(
            cli,
            [
                "rig",
                "check",
                "--virtual",
                "--device",
                f"adc=spy://{vb.port}?file={dump}",
                "--json",
                "--seconds",
                "0.4",
            ],
        )
    out = json.loads(res.output)
    assert res.exit_code == 0, res.output
    assert [c for c in out["checks"] if c["device"] == "adc" and c["status"] == "fail"] == []
    assert "TX" in dump.read_text() and "RX" in dump.read_text()

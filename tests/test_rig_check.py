"""``haptic rig check``: the ADC checks against the virtual board, thresholds, the command."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from haptic.acquisition import rig_check as rc
from haptic.cli import cli
from haptic.config import AdcConfig, RigConfig, TekscanConfig
from haptic.drivers.dynamixel import ServoInfo
from haptic.drivers.tekscan import Frame
from haptic.virtual.adc_board import VirtualAdcBoard
from haptic.virtual.faults import parse_fault


class FixedPlant:
    def distal_deg(self) -> tuple[float, float]:
        return (20.0, 35.0)


def adc_results(
    *faults: str, stream_s: float = 0.4, timeout_s: float = 5.0
) -> list[rc.CheckResult]:
    # timeout_s: long, so that a board thread descheduled on a busy machine is not a stall;
    # the stall test sets its own
    with VirtualAdcBoard(FixedPlant(), faults=[parse_fault(f) for f in faults], seed=3) as vb:
        cfg = RigConfig(adc=AdcConfig(port=vb.port, timeout_s=timeout_s))
        return rc.check_adc(cfg, stream_s=stream_s)


def by_check(results: list[rc.CheckResult]) -> dict[str, rc.CheckResult]:
    return {r.check: r for r in results}


def test_healthy_adc_passes_every_check():
    results = adc_results()
    assert rc.passed(results)
    checks = by_check(results)
    assert set(checks) == {"identify", "rate", "link", "theta_2l (A0)", "theta_2r (A1)"}
    assert all(r.status == rc.PASS and r.hint == "" for r in results)
    assert checks["identify"].value == "firmware 1.0.0, 2 channels, 12 bit"
    # the last sample's angle, with the board's noise of 1 count (~0.03 deg): which sample is
    # last depends on how many the machine's speed let in, so allow a few counts
    assert float(checks["theta_2l (A0)"].value.split(" deg")[0]) == pytest.approx(20.0, abs=0.2)
    assert float(checks["theta_2r (A1)"].value.split(" deg")[0]) == pytest.approx(35.0, abs=0.2)


def test_stuck_channel_fails_naming_the_joint():
    results = adc_results("adc.stuck=1")
    assert not rc.passed(results)
    failed = [r for r in results if r.status == rc.FAIL]
    assert [(r.device, r.check) for r in failed] == [("adc", "theta_2r (A1)")]
    assert "stuck at the rail" in failed[0].value
    assert "wire" in failed[0].hint


def test_mute_board_fails_identify_with_the_port():
    results = adc_results("adc.mute")
    assert len(results) == 1
    r = results[0]
    assert (r.check, r.status) == ("identify", rc.FAIL)
    assert "no reply from the ADC board on /dev/" in r.value and r.hint


def test_lost_frames_fail_the_link():
    checks = by_check(adc_results("adc.gap=0.3"))
    assert checks["link"].status == rc.FAIL
    assert "lost without corruption" in checks["link"].hint
    assert checks["rate"].status in (rc.WARN, rc.FAIL)


def test_line_noise_warns_but_passes():
    checks = by_check(adc_results("adc.garbage=0.2"))
    assert checks["link"].status == rc.WARN
    assert "noise" in checks["link"].hint
    assert checks["rate"].status == rc.PASS


def test_stall_fails_the_stream_and_keeps_what_came():
    results = adc_results("adc.stall@0.1", stream_s=0.5, timeout_s=0.2)
    checks = by_check(results)
    assert checks["stream"].status == rc.FAIL
    assert "stopped streaming" in checks["stream"].value
    assert checks["theta_2l (A0)"].status == rc.PASS  # the frames before the stall were judged


def test_unconfigured_devices_fail_with_what_to_set():
    cfg = RigConfig()
    (adc,) = rc.check_adc(cfg)
    assert (adc.status, adc.value) == (rc.FAIL, "adc.port is not set")
    (servos,) = rc.check_servos(cfg)
    assert "servos.port" in servos.value and "haptic.toml" in servos.hint
    (tek,) = rc.check_tekscan(cfg)
    assert "tekscan.host" in tek.value


def test_not_served_devices_are_warned_not_checked():
    results = rc.check_rig(RigConfig(), stream_s=0.2, not_served={"tekscan"})
    tek = [r for r in results if r.device == "tekscan"]
    assert [(r.check, r.status) for r in tek] == [("served", rc.WARN)]


@pytest.mark.parametrize(
    "volts,temp,hw,expect",
    [
        (11.1, 31.0, 0, {"input voltage": "pass", "temperature": "pass", "hardware error": "pass"}),
        (8.0, 65.0, 0, {"input voltage": "warn", "temperature": "warn"}),
        (
            5.9,
            71.0,
            0x20,
            {"input voltage": "fail", "temperature": "fail", "hardware error": "fail"},
        ),
    ],
)
def test_servo_thresholds(volts, temp, hw, expect):
    from haptic.drivers import dxl_registers as reg

    results = by_check(rc._servo_results(ServoInfo(1, 1060, 46, volts, temp, hw), reg))
    for check, status in expect.items():
        assert results[check].status == status, check
        assert (results[check].hint == "") == (status == "pass")
    if hw:
        assert "overload" in results["hardware error"].value


def test_result_json_shape():
    r = rc.CheckResult("adc", "rate", rc.WARN, "150 Hz", "do this")
    assert r.to_dict() == {
        "device": "adc",
        "check": "rate",
        "status": "warn",
        "value": "150 Hz",
        "hint": "do this",
    }


# -- the command -----------------------------------------------------------------------------


def test_no_rig_described_says_how(no_config):
    res = CliRunner().invoke(cli, ["rig", "check"])
    assert res.exit_code == 1
    assert "haptic config init" in res.output and "--virtual" in res.output


def test_fault_needs_virtual(no_config):
    res = CliRunner().invoke(cli, ["rig", "check", "--fault", "adc.stuck=1"])
    assert res.exit_code == 2
    assert "--virtual" in res.output


def test_virtual_rig_passes(no_config):
    res = CliRunner().invoke(cli, ["rig", "check", "--virtual", "--json", "--seconds", "0.5"])
    out = json.loads(res.output)
    assert res.exit_code == 0, res.output
    assert out["ok"] is True
    devices = {c["device"] for c in out["checks"]}
    assert {"servo 1", "servo 2", "adc"} <= devices
    assert all(set(c) == {"device", "check", "status", "value", "hint"} for c in out["checks"])


@pytest.mark.parametrize(
    "fault,device,check,words",
    [
        ("adc.stuck=1", "adc", "theta_2r (A1)", "stuck at the rail"),
        ("servos.stall", "servo 1", "ping", "no reply in time from virtual servo 1"),
    ],
)
def test_virtual_rig_with_a_fault_fails_naming_it(no_config, fault, device, check, words):
    res = CliRunner().invoke(
        cli, ["rig", "check", "--virtual", "--fault", fault, "--seconds", "0.5"]
    )
    assert res.exit_code == 1
    assert words in res.output
    res = CliRunner().invoke(
        cli, ["rig", "check", "--virtual", "--fault", fault, "--json", "--seconds", "0.5"]
    )
    out = json.loads(res.output)
    assert out["ok"] is False and out["faults"] == [fault]
    failed = [(c["device"], c["check"]) for c in out["checks"] if c["status"] == "fail"]
    assert failed == [(device, check)]


def test_unknown_fault_is_a_usage_error(no_config):
    res = CliRunner().invoke(cli, ["rig", "check", "--virtual", "--fault", "adc.explode"])
    assert res.exit_code == 2
    assert "unknown fault adc.explode" in res.output


# -- Tekscan (engineer C's virtual bridge, in this process) ------------------------------------


class PressedPlant:
    """A contact patch of 120 raw with one dead column in it, and optional saturated sensels."""

    def __init__(self, dead_col: int | None = None, saturated: int = 0) -> None:
        img = np.zeros((28, 50), dtype=np.uint8)
        img[5:16, 10:31] = 120
        if dead_col is not None:
            img[:, dead_col] = 0
        if saturated:
            img.flat[-saturated:] = 255  # the last row, outside the contact
        self.img = img

    def distal_deg(self) -> tuple[float, float]:
        return (0.0, 0.0)

    def tactile(self) -> np.ndarray:
        return self.img.copy()


def tekscan_results(plant, *faults: str) -> list[rc.CheckResult]:
    from haptic.virtual.tekscan_bridge import VirtualTekscanBridge

    bridge = VirtualTekscanBridge(plant, [parse_fault(f) for f in faults], seed=1)
    ep = bridge.start()
    try:
        cfg = RigConfig(tekscan=TekscanConfig(host=ep["host"], port=ep["port"], timeout_s=5.0))
        return rc.check_tekscan(cfg, stream_s=0.4)
    finally:
        bridge.stop()


def test_tekscan_dead_column_in_a_contact_is_found():
    checks = by_check(tekscan_results(PressedPlant(dead_col=20)))
    assert checks["connect"].status == rc.PASS
    assert checks["dead sensels"].status == rc.WARN
    assert checks["dead sensels"].value.startswith(
        "11 at 0 inside a contact"
    )  # rows 5..15 of column 20
    assert checks["saturated sensels"].status == rc.PASS


def test_tekscan_saturated_sensels_fail():
    checks = by_check(tekscan_results(PressedPlant(saturated=12)))
    assert checks["saturated sensels"].status == rc.FAIL
    assert checks["saturated sensels"].value.startswith("12 at 255")
    assert checks["dead sensels"].status == rc.PASS


def test_tekscan_resting_noise_is_not_judged_dead():
    rng = np.random.default_rng(0)
    frames = [
        Frame(
            i,
            i * 0.01,
            np.where(rng.random((28, 50)) < 0.2, rng.integers(4, 30, (28, 50)), 0).astype(float),
            np.ones((28, 50), bool),
        )
        for i in range(50)
    ]
    assert rc._dead_in_contact(frames) == (0, 0)


# Seeds whose unloaded virtual sensor once gave "dead sensels: 1 at 0 inside a contact": two
# hot sensels of its fixed pattern either side of a quiet one looked like a contact.
SPECKLE_SEEDS = (0, 16, 28, 29, 38)


def test_an_unloaded_sensors_fixed_pattern_is_no_contact_for_any_seed():
    from haptic.virtual.gripper import VirtualGripper

    for seed in range(120):
        plant = VirtualGripper("sponge", seed=seed)
        frames = [
            Frame(i, i * 0.01, plant.tactile().astype(float), np.ones((28, 50), bool))
            for i in range(10)
        ]
        assert rc._dead_in_contact(frames) == (0, 0), seed


@pytest.mark.parametrize("seed", SPECKLE_SEEDS[:3])
def test_rig_check_tekscan_is_not_spurious_on_the_virtual_rig(seed):
    from haptic.virtual.gripper import VirtualGripper

    checks = by_check(tekscan_results(VirtualGripper("sponge", seed=seed)))
    assert checks["dead sensels"].status == rc.PASS and checks["dead sensels"].value.startswith(
        "not judged"
    )


def test_rig_check_with_adc_stuck_warns_of_nothing_on_the_tekscan():
    for seed in SPECKLE_SEEDS[:2]:
        res = CliRunner().invoke(
            cli,
            [
                "rig",
                "check",
                "--virtual",
                "--fault",
                "adc.stuck=1",
                "--seed",
                str(seed),
                "--seconds",
                "0.5",
                "--json",
            ],
        )
        out = json.loads(res.stdout)
        assert res.exit_code == 1 and out["seed"] == seed  # the stuck channel fails the check ...
        tek = {c["check"]: c["status"] for c in out["checks"] if c["device"] == "tekscan"}
        assert tek["dead sensels"] == "pass" and "warn" not in tek.values(), (
            seed,
            tek,
        )  # ... and only it
        assert any(c["device"] == "adc" and c["status"] == "fail" for c in out["checks"])


def test_seed_needs_virtual():
    res = CliRunner().invoke(cli, ["rig", "check", "--seed", "3"])
    assert res.exit_code == 2 and "--seed only applies to a virtual rig" in res.output

"""The virtual rig with the ADC board's real firmware (``--adc firmware``): rig check, collect.

Skips, naming the Debian packages, where the AVR toolchain or simavr is absent.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from haptic.cli import cli
from haptic.dataset.store import DatasetStore
from haptic.virtual import adc_firmware

HAPTIC = [sys.executable, "-m", "haptic"]


@pytest.fixture(scope="module", autouse=True)
def firmware_built():
    missing = adc_firmware.missing_packages()
    if missing:
        pytest.skip("the simulated ADC firmware needs the Debian packages " + " ".join(missing))
    adc_firmware.build()


@pytest.fixture
def no_config(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("HAPTIC_CONFIG", raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))


def test_rig_check_passes_against_the_firmware(no_config):
    res = CliRunner().invoke(
        cli, ["rig", "check", "--virtual", "--adc", "firmware", "--json", "--seconds", "0.5"]
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["ok"] is True and out["adc"] == "firmware"
    adc = {c["check"]: c["value"] for c in out["checks"] if c["device"] == "adc"}
    assert "10 bit" in adc["identify"]  # the Uno's ADC, not the twin's 12 bits


def test_a_wire_off_fails_the_joint_on_the_firmware(no_config):
    res = CliRunner().invoke(
        cli,
        [
            "rig",
            "check",
            "--virtual",
            "--adc",
            "firmware",
            "--fault",
            "adc.stuck=0",
            "--json",
            "--seconds",
            "0.5",
        ],
    )
    out = json.loads(res.output)
    failed = [(c["device"], c["check"]) for c in out["checks"] if c["status"] == "fail"]
    assert res.exit_code == 1 and failed == [("adc", "theta_2l (A0)")]


def test_a_twin_only_fault_is_a_usage_error(no_config):
    res = CliRunner().invoke(
        cli, ["rig", "check", "--virtual", "--adc", "firmware", "--fault", "adc.gap=0.1"]
    )
    assert res.exit_code == 2 and "unknown fault adc.gap" in res.output


def test_adc_needs_virtual(no_config):
    res = CliRunner().invoke(cli, ["rig", "check", "--adc", "firmware"])
    assert res.exit_code == 2 and "--virtual" in res.output


def _collect(d, adc: str) -> np.ndarray:
    r = subprocess.run(
        HAPTIC
        + [
            "collect",
            "--object",
            "sponge",
            "--virtual",
            "--adc",
            adc,
            "--grasps",
            "1",
            "--ep-seconds",
            "2",
            "--yes",
            "--out",
            str(d),
            "--seed",
            "3",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    store = DatasetStore(d, create=False)
    (path,) = store.grasp_paths()
    g = store.read(path)
    assert g.notes["virtual_adc"] == adc
    return g.kinesthetic


def test_collect_records_the_plant_through_the_firmware(tmp_path):
    fw = _collect(tmp_path / "fw", "firmware")
    distal = fw[:, :2]
    # The fingers close on the sponge: the distal joints start open and bend as the plant
    # says, inside the pots' range (a voltage mapping off by the 12/10-bit factor would read
    # 4x too much or clip at the rail). No comparison with a twin run: two runs differ in
    # where the contact falls, by wall-clock timing (up to 4 deg seen on a loaded machine).
    assert np.all(np.abs(distal[0]) < 2.0)
    assert np.all(distal[-1] > 10.0) and np.all(distal < 90.0)
    assert np.all(np.diff(distal[len(distal) // 2 :], axis=0) > -1.0)  # closing, not jumping about


def test_a_lone_virtual_url_asking_for_the_firmware_serves_it():
    from haptic import devices
    from haptic.config import AdcConfig, RigConfig

    board = devices.make("adc", RigConfig(adc=AdcConfig(port="virtual://sponge?adc=firmware")))
    try:
        info = board.open()
    finally:
        board.close()
    assert info.resolution_bits == 10  # the Uno's ADC; the Python twin has 12 bits

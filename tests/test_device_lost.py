"""A device that vanishes mid-session, and a second session on a rig in use, as a lab meets them.

A real ``haptic collect --config`` subprocess against a standalone ``haptic rig virtual``
process: killing the rig (SIGKILL) closes its ptys and sockets, as an unplugged U2D2 does
the servo adapter's. Checks are on exit codes, the lines printed and the files written,
never on timings; time limits are generous hang detectors.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest
from test_safety import HAPTIC, StandaloneRig

from haptic.config import dump_toml

HANG_S = 180.0


@pytest.fixture
def rig_and_config(tmp_path):
    rig = StandaloneRig("--object", "sponge", "--seed", "2")
    cfg_file = tmp_path / "rig.toml"
    cfg_file.write_text(dump_toml(rig.config))
    yield rig, cfg_file
    rig.close()


def _collect(cfg_file, out, *, grasps: int, ep_seconds: float, extra=()) -> subprocess.Popen:
    return subprocess.Popen(
        HAPTIC
        + ["collect", "--object", "sponge", "--config", str(cfg_file), "--grasps", str(grasps)]
        + ["--ep-seconds", str(ep_seconds), "--yes", "--out", str(out), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for(proc: subprocess.Popen, needle: str) -> list[str]:
    lines = []
    deadline = time.monotonic() + HANG_S
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            raise AssertionError(f"collect ended first: {''.join(lines)}{proc.stderr.read()}")
        lines.append(line)
        if needle in line:
            return lines
    raise AssertionError(f"no {needle!r} within {HANG_S} s")


def _grasp_files(out) -> list:
    return sorted(p for p in out.glob("*.h5")) if out.exists() else []


def _validate(out) -> subprocess.CompletedProcess:
    return subprocess.run(
        HAPTIC + ["validate", str(out)], capture_output=True, text=True, timeout=HANG_S
    )


def _one_error_line(stderr: str) -> str:
    assert "Traceback" not in stderr, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    return lines[0]


@pytest.mark.parametrize("when", ["mid-EP", "between grasps"])
def test_the_rig_killed_is_one_line_naming_the_servo_bus_and_nothing_half_written(
    rig_and_config, tmp_path, when
):
    rig, cfg_file = rig_and_config
    out = tmp_path / "out"
    if when == "mid-EP":
        proc = _collect(cfg_file, out, grasps=2, ep_seconds=30)
        _wait_for(proc, "recording (30 s EP)")
        time.sleep(5.0)  # the fingers open (at most 3 s), then the EP is under way
    else:
        proc = _collect(cfg_file, out, grasps=3, ep_seconds=2)
        _wait_for(proc, "grasp 1/3 written")
    os.killpg(rig.proc.pid, signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=HANG_S)
    assert proc.returncode == 1, stdout + stderr
    line = _one_error_line(stderr)
    servo_port = rig.config.servos.port
    assert f"servo bus on {servo_port} disappeared" in line
    assert "run collect again" in line
    written = 0 if when == "mid-EP" else 1
    assert f"after writing {written} of" in line
    assert len(_grasp_files(out)) == written  # the grasp in flight is not written
    assert not list(out.glob("**/*.tmp*")) if out.exists() else True
    v = _validate(out)
    assert v.returncode == 0, v.stdout + v.stderr


def test_a_second_collect_on_a_rig_in_use_is_one_line_and_the_first_grasp_is_good(
    rig_and_config, tmp_path
):
    rig, cfg_file = rig_and_config
    first_out, second_out = tmp_path / "first", tmp_path / "second"
    first = _collect(cfg_file, first_out, grasps=1, ep_seconds=20)
    _wait_for(first, "recording (20 s EP)")
    second = subprocess.run(
        HAPTIC
        + ["collect", "--object", "sponge", "--config", str(cfg_file), "--grasps", "1"]
        + ["--yes", "--out", str(second_out)],
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert second.returncode == 1
    line = _one_error_line(second.stderr)
    assert f"{rig.config.servos.port} is in use by haptic collect, pid {first.pid}" in line
    assert "since" in line and "nothing was recorded" in line
    assert _grasp_files(second_out) == []
    stdout, stderr = first.communicate(timeout=HANG_S)
    assert first.returncode == 0, stdout + stderr
    assert len(_grasp_files(first_out)) == 1
    v = _validate(first_out)
    assert v.returncode == 0, v.stdout + v.stderr


@pytest.mark.parametrize("when", ["mid-EP", "between grasps"])
@pytest.mark.parametrize("device", ["adc", "tekscan"])
def test_a_stream_device_that_vanishes_stops_the_session_with_one_line(tmp_path, device, when):
    """The ADC board (its pty closed) or the Tekscan bridge (its socket reset) alone: served
    by a second rig process, which is killed; the servos of the first stay and end limp."""
    from test_safety import sdk_read

    from haptic.config import RigConfig, with_overrides
    from haptic.drivers import dxl_registers as reg
    from haptic.virtual.rig import _endpoints_overrides

    main_rig = StandaloneRig("--object", "sponge", "--seed", "2")
    other = StandaloneRig("--object", "sponge", "--seed", "2")
    try:
        ends = _endpoints_overrides(main_rig.endpoints)
        ends[device] = _endpoints_overrides(other.endpoints)[device]
        cfg = with_overrides(RigConfig(), "two rigs", **ends)
        cfg_file = tmp_path / "rig.toml"
        cfg_file.write_text(dump_toml(cfg))
        out = tmp_path / "out"
        if when == "mid-EP":
            proc = _collect(cfg_file, out, grasps=2, ep_seconds=30)
            _wait_for(proc, "recording (30 s EP)")
            time.sleep(5.0)
        else:
            proc = _collect(cfg_file, out, grasps=3, ep_seconds=2)
            _wait_for(proc, "grasp 1/3 written")
        os.killpg(other.proc.pid, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=HANG_S)
        assert proc.returncode == 1, stdout + stderr
        line = _one_error_line(stderr)
        name = {"adc": "the ADC board", "tekscan": "the Tekscan bridge"}[device]
        assert f"{name} failed and cannot be reopened" in line and "run collect again" in line
        written = 0 if when == "mid-EP" else 1
        assert f"after writing {written} of" in line
        assert len(_grasp_files(out)) == written
        v = _validate(out)
        assert v.returncode == 0, v.stdout + v.stderr
        servo_port = cfg.servos.port
        for i in cfg.servos.ids:
            assert sdk_read(servo_port, i, reg.TORQUE_ENABLE) == 0
    finally:
        other.close()
        main_rig.close()

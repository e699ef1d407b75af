"""``haptic collect`` end to end on the virtual rig: real drivers, real wire protocols.

Each test runs the command in a subprocess (the signal tests need one anyway), with ~2 s
EPs. Kept few: every run costs a few seconds of two shared cores.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from haptic.config import dump_toml
from haptic.dataset.store import DatasetStore
from haptic.drivers import dxl_registers as reg
from haptic.drivers.dynamixel import ServoBus
from haptic.virtual.rig import VirtualRig

HAPTIC = [sys.executable, "-m", "haptic"]
#: a hang detector, not a speed check: the machine running the tests may be very busy
HANG_S = 180.0


def _run(args, timeout=HANG_S, **kw):
    return subprocess.run(HAPTIC + args, capture_output=True, text=True, timeout=timeout, **kw)


def _validate(d: Path) -> dict:
    """What ``haptic validate D`` reports (in process: the same function, no interpreter start)."""
    from haptic.dataset.validate import validate

    report = validate(str(d))
    assert not report.fails("error"), report.to_dict()
    return report.to_dict()


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(x) for x in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _default_signals() -> None:
    """In the child before exec: the default action for the signals the test sends. A shell
    starts a background job (``pytest &``, nohup, some CI runners) with SIGINT ignored, which
    its children inherit, and Python then never raises KeyboardInterrupt at all."""
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT):
        signal.signal(s, signal.SIG_DFL)


def _wait_for_ep(proc: subprocess.Popen, n: int) -> None:
    """Until the n-th EP is under way. The devices cannot tell (each is held by collect
    alone), so from collect's own line as the EP begins: then the fingers open (at most
    OPEN_WAIT_S = 3 s) and the EP runs, far longer than what is waited here."""
    deadline = time.monotonic() + HANG_S
    seen = 0
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            raise AssertionError(f"collect ended early: {proc.communicate()}")
        seen += "recording (" in line
        if seen == n:
            time.sleep(4.0)
            assert proc.poll() is None
            return
    raise AssertionError(f"no EP {n} within {HANG_S:g} s")


def _wait_for_grasps(d: Path, n: int, proc: subprocess.Popen, timeout: float = HANG_S) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if d.exists() and len(DatasetStore(d, create=False).grasp_paths()) >= n:
            return
        if proc.poll() is not None:
            raise AssertionError(f"collect ended early: {proc.communicate()}")
        time.sleep(0.05)
    raise AssertionError(f"no {n} grasps within {timeout} s")


def test_done_when_two_virtual_grasps_validate(tmp_path):
    d = tmp_path / "D"
    r = _run(
        [
            "collect",
            "--object",
            "sponge",
            "--virtual",
            "--grasps",
            "2",
            "--ep-seconds",
            "2",
            "--yes",
            "--out",
            str(d),
            "--seed",
            "3",
            "--json",
        ]
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert len(summary["written"]) == 2 and not summary["rejected"] and summary["ok"]
    v = _run(["validate", str(d)])  # the command itself, as the "done when" says
    assert v.returncode == 0, v.stdout + v.stderr
    assert (
        "0 error(s)" in v.stdout
    )  # (a loaded machine may stall a stream: a gap warning, not an error)
    store = DatasetStore(d, create=False)
    for p in store.grasp_paths():
        g = store.read(p)
        assert g.source == "virtual" and g.label == "sponge"
        assert g.kinesthetic.shape == (41, 4) and g.tactile.shape == (21, 28, 50)
        # the squeeze closes the fingers: the actuated joints end further closed than they start
        assert np.all(g.kinesthetic[-1, 2:] > g.kinesthetic[0, 2:])
        assert g.resample["window"] == "squeeze"
        assert g.ep["duration_s"] == pytest.approx(2.0)


def test_unknown_object_and_no_rig_are_clear_errors(tmp_path):
    r = _run(["collect", "--object", "spnge", "--virtual", "--yes", "--out", str(tmp_path / "D")])
    assert r.returncode == 2 and "sponge_tube" in r.stderr and "Traceback" not in r.stderr
    from haptic.errors import UsageError

    with pytest.raises(UsageError, match="nut_m6"):  # haptic rig virtual --object spnge
        with VirtualRig(object_name="spnge"):
            pass
    env = {**os.environ, "XDG_CONFIG_HOME": str(tmp_path)}
    env.pop("HAPTIC_CONFIG", None)
    r = _run(
        ["collect", "--object", "sponge", "--yes", "--out", str(tmp_path / "D")],
        cwd=tmp_path,
        env=env,
    )
    assert r.returncode == 1 and "haptic config init" in r.stderr and "--virtual" in r.stderr


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"
    except (FileNotFoundError, IndexError):
        return False


def test_sigkill_leaves_every_finished_grasp_valid(tmp_path):
    d = tmp_path / "D"
    proc = subprocess.Popen(
        HAPTIC
        + [
            "collect",
            "--object",
            "nut_m6",
            "--virtual",
            "--grasps",
            "20",
            "--ep-seconds",
            "1",
            "--yes",
            "--out",
            str(d),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        _wait_for_grasps(d, 2, proc)
        kids = _children(proc.pid)
        proc.kill()
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    # the virtual rig notices its parent is gone and stops by itself (polled every 0.2 s; the
    # bound only catches a rig that never stops)
    deadline = time.monotonic() + 60
    alive = list(kids)
    while alive and time.monotonic() < deadline:
        alive = [pid for pid in alive if _alive(pid)]
        time.sleep(0.1)
    for pid in alive:  # cleanup only; the assertion below fails the test
        try:
            os.killpg(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    assert not alive, f"virtual rig processes {alive} outlived the SIGKILLed collect"
    n = len(DatasetStore(d, create=False).grasp_paths())
    assert 2 <= n < 20
    report = _validate(d)
    assert report.get("ok", True)


@pytest.mark.parametrize("sig, codes", [(signal.SIGTERM, (143,)), (signal.SIGINT, (130,))])
def test_signal_mid_ep_turns_torque_off_and_keeps_earlier_grasps(tmp_path, sig, codes):
    d = tmp_path / "D"
    with VirtualRig(object_name="sponge", seed=2) as rig:
        cfg = rig.config()
        cfg_file = tmp_path / "haptic.toml"
        cfg_file.write_text(dump_toml(cfg))
        proc = subprocess.Popen(
            HAPTIC
            + [
                "collect",
                "--object",
                "sponge",
                "--config",
                str(cfg_file),
                "--grasps",
                "5",
                "--ep-seconds",
                "8",
                "--yes",
                "--out",
                str(d),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=_default_signals,
        )
        try:
            _wait_for_grasps(d, 1, proc)
            _wait_for_ep(proc, 2)  # inside the second EP
            proc.send_signal(sig)
            _, err = proc.communicate(timeout=HANG_S)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode in codes, err
        assert "Traceback" not in err
        # torque is off, as the emulated servos themselves say
        bus = ServoBus(cfg.servos.port, baudrate=cfg.servos.baudrate, ids=cfg.servos.ids)
        bus.open()
        try:
            assert [bus.read_register(i, reg.TORQUE_ENABLE) for i in cfg.servos.ids] == [0, 0]
        finally:
            bus.close()
    paths = DatasetStore(d, create=False).grasp_paths()
    assert len(paths) == 1  # the first grasp; the one in flight was not written
    assert _validate(d).get("ok", True)
    assert (
        DatasetStore(d).read(paths[0]).source == "real"
    )  # a described rig, as far as collect knows


@pytest.mark.parametrize(
    "fault, cause",
    [
        ("servos.overload@0.5", "servos.hardware"),
        ("adc.stall@1.5", "adc"),
        ("tekscan.disconnect@1.5", "tekscan"),
    ],
)
def test_each_device_fault_aborts_the_grasp_cleanly(tmp_path, fault, cause):
    d = tmp_path / "D"
    r = _run(
        [
            "collect",
            "--object",
            "tennis_ball",
            "--virtual",
            "--grasps",
            "2",
            "--ep-seconds",
            "1.2",
            "--yes",
            "--out",
            str(d),
            "--fault",
            fault,
            "--json",
        ]
    )
    assert "Traceback" not in r.stderr, r.stderr
    summary = json.loads(r.stdout)
    causes = [x["cause"] for x in summary["rejected"]]
    assert cause in causes, summary
    # no rejected grasp was written; whatever was written is valid
    written = DatasetStore(d).grasp_paths()
    assert len(written) == len(summary["written"]) <= 2
    if written:
        assert _validate(d).get("ok", True)
    # exit 0 only for a session that ended as planned: one stopped on an error says so (1)
    assert r.returncode == (0 if written and not summary["error"] else 1)


def test_prompts_rerecord_and_quit(tmp_path):
    d = tmp_path / "D"
    # Enter: grasp 1; r: grasp 1 again (the first file moves to rerecorded/); q: stop
    r = _run(
        [
            "collect",
            "--object",
            "sponge",
            "--virtual",
            "--grasps",
            "3",
            "--ep-seconds",
            "1",
            "--out",
            str(d),
            "--json",
        ],
        input="\nr\nq\n",
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert len(summary["written"]) == 1 and len(summary["rerecorded"]) == 1
    assert summary["stopped"] == "stopped by the operator"
    assert len(DatasetStore(d).grasp_paths()) == 1
    assert len(list((d / "rerecorded").glob("*.h5"))) == 1
    assert _validate(d).get("ok", True)


def test_calibrate_virtual_writes_the_config(tmp_path):
    target = tmp_path / "haptic.toml"
    r = _run(["calibrate", "--virtual", "--yes", "--write", str(target), "--json"])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["written"] == str(target)
    from haptic.config import load_config

    cfg = load_config(target)
    # the virtual board follows the default calibration; the gauge holds 45 deg exactly
    assert cfg.adc.left.deg_b == 45.0 and cfg.adc.right.deg_b == 45.0
    assert cfg.adc.left.counts_a == pytest.approx(512, abs=3)
    assert cfg.adc.left.counts_b == pytest.approx(512 + (3584 - 512) / 2, abs=3)
    assert abs(cfg.servos.left_zero_deg) < 1.0
    keys = {c["key"] for c in out["changes"]}
    assert {"servos.left_zero_deg", "adc.right.counts_b"} <= keys


def test_live_view_renders():
    import io

    from rich.console import Console

    from haptic.acquisition.live import LiveView
    from haptic.acquisition.profile import EpProfile
    from haptic.acquisition.recorder import Live
    from haptic.config import EpConfig

    console = Console(file=io.StringIO(), width=110)
    view = LiveView(
        console,
        EpProfile.from_config(EpConfig()),
        "sponge: grasp 1/2",
        rates_hz={"control": 100, "adc": 200},
    )
    view.update(
        Live(
            t_rel_s=15,
            duration_s=46,
            phase="up",
            pwm_frac=0.4,
            position_deg=(60.0, 61.0),
            distal_deg=(10.0, 12.0),
            load_frac=(0.3, 0.31),
            tactile_sum=5000,
            tactile_peak=80,
            control_hz=99.8,
            servo_hz=99.8,
            adc_hz=200.0,
            tekscan_hz=100.0,
        )
    )
    console.print(view)
    text = console.file.getvalue()
    assert "PWM  40.0 %" in text and "L   60.0" in text and "peak  80" in text

"""``collect --model M --stop-when-sure P`` on the virtual rig: real drivers, real wire
protocols, the bundled model's prefix scorer; and the dataset side of a grasp stopped early.

The mechanism is checked deterministically: the fused posterior's top probability is at
least 1/C for C classes (36 for lhf), so P = 0.02 stops at the first scoring, whatever the
physics makes of the object, and P = 1 never stops.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from haptic.config import dump_toml
from haptic.dataset import schema as S
from haptic.dataset.store import DatasetStore
from haptic.drivers import dxl_registers as reg
from haptic.drivers.dynamixel import ServoBus

HAPTIC = [sys.executable, "-m", "haptic"]
#: a hang detector, not a speed check: the machine running the tests may be very busy
HANG_S = 240.0
SURE_OF_ANYTHING = "0.02"  # below 1/36: the first posterior of the squeeze reaches it


def _run(args, timeout=HANG_S):
    return subprocess.run(HAPTIC + args, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def stopped(tmp_path_factory):
    """A grasp recorded with --stop-when-sure on a virtual rig this test holds (so the
    servos' torque can be read after collect has gone), and what the servos said."""
    from haptic.virtual.rig import VirtualRig

    tmp = tmp_path_factory.mktemp("stop")
    d = tmp / "D"
    with VirtualRig(object_name="sponge_smooth", seed=4) as rig:
        cfg = rig.config()
        cfg_file = tmp / "haptic.toml"
        cfg_file.write_text(dump_toml(cfg))
        r = _run(
            [
                "collect",
                "--object",
                "sponge_smooth",
                "--config",
                str(cfg_file),
                "--model",
                "lhf",
                "--stop-when-sure",
                SURE_OF_ANYTHING,
                "--grasps",
                "1",
                "--ep-seconds",
                "8",
                "--yes",
                "--out",
                str(d),
                "--json",
            ]
        )
        bus = ServoBus(cfg.servos.port, baudrate=cfg.servos.baudrate, ids=cfg.servos.ids)
        bus.open()
        try:
            torque = [bus.read_register(i, reg.TORQUE_ENABLE) for i in cfg.servos.ids]
        finally:
            bus.close()
    return d, r, torque


def test_collect_stops_when_sure_and_the_grasps_validate(stopped):
    d, r, torque = stopped
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    summary = json.loads(r.stdout)
    assert len(summary["written"]) == 1 and not summary["rejected"]
    assert torque == [0, 0]  # as the emulated servos themselves say
    store = DatasetStore(d, create=False)
    for p in store.grasp_paths():
        g = store.read(p)
        stop = g.early_stop
        assert stop is not None and stop.threshold == pytest.approx(0.02)
        assert 0.0 <= stop.fraction < 1.0
        assert len(stop.classes) == len(stop.posterior) == 36
        assert max(stop.posterior) >= 0.02 and abs(sum(stop.posterior) - 1) < 1e-3
        k, j = stop.kinesthetic_steps, stop.tactile_steps
        assert 1 <= k < S.KINESTHETIC_STEPS and 1 <= j < S.TACTILE_STEPS
        # the recorded steps, then NaN: nothing resampled from samples that do not exist
        assert g.kinesthetic.shape == S.KINESTHETIC_SHAPE and g.tactile.shape == S.TACTILE_SHAPE
        assert np.all(np.isfinite(g.kinesthetic[:k])) and np.all(np.isnan(g.kinesthetic[k:]))
        assert np.all(np.isfinite(g.tactile[:j])) and np.all(np.isnan(g.tactile[j:]))
        # the EP ended at the stop: no command after it, and the servos were not driven on
        planned_end = g.resample["window_end_s"]
        assert g.commands.t_s[-1] < planned_end and g.servos.t_s[-1] < planned_end
        assert g.resample["kinesthetic_steps_recorded"] == k
        with h5py.File(p, "r") as f:
            assert int(f.attrs[S.ATTR_SCHEMA_VERSION]) == S.SCHEMA_VERSION_STOPPED
            assert json.loads(f.attrs[S.ATTR_STOP])["kinesthetic_steps"] == k
    v = _run(["validate", str(d)])  # the command itself, as the "done when" says
    assert v.returncode == 0, v.stdout + v.stderr
    assert "0 error(s)" in v.stdout
    info = json.loads(_run(["info", str(d), "--json"]).stdout)
    assert info["stopped_early"]["count"] == 1
    assert info["schema_versions"] == {str(S.SCHEMA_VERSION_STOPPED): 1}


class _Slowed:
    """The bundled model's prefix scorer, each scoring held up on its thread: a loop that
    waited for it would miss its ticks for as long."""

    def __init__(self, inner, delay_s: float) -> None:
        self.inner, self.delay_s = inner, delay_s
        self.classes = inner.classes
        self.threads: set[int] = set()
        self.calls = 0

    def posterior(self, kinesthetic, tactile):
        self.threads.add(threading.get_ident())
        self.calls += 1
        time.sleep(self.delay_s)
        return self.inner.posterior(kinesthetic, tactile)


def test_threshold_one_never_stops_and_scoring_never_holds_the_servo_loop():
    from haptic.acquisition.anytime_watch import AnytimeWatch
    from haptic.acquisition.profile import EpProfile
    from haptic.acquisition.recorder import RigDevices, record_grasp
    from haptic.classify.anytime import PrefixScorer
    from haptic.virtual.rig import VirtualRig

    scorer = _Slowed(PrefixScorer.from_bundle("lhf"), delay_s=0.25)
    watch = AnytimeWatch(scorer, threshold=1.0)
    with VirtualRig(object_name="sponge_smooth", seed=5) as rig:
        cfg = rig.config()
        profile = EpProfile.from_config(cfg.ep).scaled_to(3.0)
        with RigDevices.open(cfg) as dev:
            g = record_grasp(
                dev, cfg, profile, label="sponge_smooth", source="virtual", watch=watch
            )
            torque = [dev.servos.read_register(i, reg.TORQUE_ENABLE) for i in cfg.servos.ids]
    assert torque == [0, 0]
    # P = 1 watched the whole squeeze and never stopped it
    assert g.early_stop is None and not watch.stop_requested.is_set()
    assert np.all(np.isfinite(g.kinesthetic)) and np.all(np.isfinite(g.tactile))
    assert watch.readings and scorer.calls >= 2 and not watch.error
    assert threading.main_thread().ident not in scorer.threads
    # servo ticks missed, counted on the ADC board's device clock over the EP: the scorer
    # held its thread for calls x 0.25 s; a loop that waited for it would miss that many
    # ticks, this one keeps its schedule (the bound is far off: a busy machine is slow too)
    pots, servos = g.potentiometers, g.servos
    inside = (pots.t_s >= servos.t_s[0]) & (pots.t_s <= servos.t_s[-1])
    span_s = float(np.ptp(pots.t_device_us[inside])) * 1e-6
    missed = span_s * profile.control_hz - len(servos.t_s)
    held = scorer.calls * scorer.delay_s * profile.control_hz
    assert missed < 0.5 * held, (missed, held, g.ep["achieved"]["late_steps"])


# ------------------------------------------------------------------ the dataset side
def _copy_one(stopped, tmp_path) -> Path:
    d, r, _ = stopped
    assert r.returncode == 0, r.stderr
    out = tmp_path / "D"
    out.mkdir()
    src = DatasetStore(d, create=False).grasp_paths()[0]
    shutil.copy(src, out / src.name)
    return out / src.name


def _findings(d: Path) -> list[tuple[str, str]]:
    from haptic.dataset.validate import validate

    rep = validate(str(d)).to_dict()
    return [(f["severity"], f["code"]) for f in rep["findings"]]


@pytest.mark.parametrize(
    "edit",
    [
        {"fraction": 2.0},
        {"fraction": float("nan")},
        {"kinesthetic_steps": 99},
        {"kinesthetic_steps": True},
        {"tactile_steps": -1},
        {"classes": "sponge"},
        {"posterior": [0.5]},
        {"threshold": 0},
        {"classes": ["x" * 20000] * 36},
    ],
)
def test_a_forged_stop_attribute_is_one_finding(stopped, tmp_path, edit):
    from haptic.dataset.reader import read_grasp
    from haptic.errors import DatasetError

    p = _copy_one(stopped, tmp_path)
    with h5py.File(p, "r+") as f:
        obj = json.loads(f.attrs[S.ATTR_STOP])
        obj.update(edit)
        f.attrs[S.ATTR_STOP] = json.dumps(obj)
    assert ("error", "stop.invalid") in _findings(p.parent)
    with pytest.raises(DatasetError, match=r"\[stop.invalid\]") as e:
        read_grasp(p)
    assert "\n" not in str(e.value)


def test_version_and_nan_rows_are_checked(stopped, tmp_path):
    p = _copy_one(stopped, tmp_path)
    with h5py.File(p, "r+") as f:
        f.attrs[S.ATTR_SCHEMA_VERSION] = 1  # a version 1 reader would take NaN for dropouts
    assert ("error", "stop.version") in _findings(p.parent)
    with h5py.File(p, "r+") as f:
        f.attrs[S.ATTR_SCHEMA_VERSION] = S.SCHEMA_VERSION_STOPPED
        k = json.loads(f.attrs[S.ATTR_STOP])["kinesthetic_steps"]
        kin = f["resampled/kinesthetic"]
        kin[k:] = 10.0  # steps never recorded, filled in
    found = _findings(p.parent)
    assert ("error", "stop.steps") in found


def test_training_and_pack_leave_stopped_grasps_out_with_a_note(stopped, tmp_path):
    from haptic.dataset.arrays import SkippedFile, load_arrays
    from haptic.dataset.pack import pack_dataset
    from haptic.errors import DatasetError

    d, r, _ = stopped
    assert r.returncode == 0, r.stderr
    skipped: list[SkippedFile] = []
    with pytest.raises(DatasetError, match="1 stopped early, left out") as e:
        load_arrays(d, skipped=skipped)
    assert "\n" not in str(e.value)
    assert len(skipped) == 1 and all(s.stopped and "stopped early" in s.reason for s in skipped)
    with pytest.raises(DatasetError, match="1 stopped early, left out"):
        pack_dataset(d, tmp_path / "p.h5")
    # beside full grasps: the directory and its pack give the same arrays, without them
    from haptic.dataset.synthetic import synthetic_grasp

    mixed = tmp_path / "M"
    shutil.copytree(d, mixed)
    DatasetStore(mixed).write(synthetic_grasp("sponge_smooth", seed=1))
    skipped = []
    a = load_arrays(mixed, skipped=skipped)
    assert len(a) == 1 and len(skipped) == 1
    res = pack_dataset(mixed, tmp_path / "p.h5")
    assert res.grasps == 1 and len(res.stopped) == 1
    assert load_arrays(tmp_path / "p.h5").fingerprint == a.fingerprint


def test_live_view_shows_the_posterior_as_data():
    import io

    from rich.console import Console

    from haptic.acquisition.live import LiveView
    from haptic.acquisition.profile import EpProfile
    from haptic.acquisition.recorder import Live
    from haptic.config import EpConfig

    console = Console(file=io.StringIO(), width=110)
    view = LiveView(console, EpProfile.from_config(EpConfig()), "t", rates_hz={})
    view.update(Live(duration_s=46, stop_when_sure=0.9))
    console.print(view)
    view.update(
        Live(duration_s=46, top_object="[red]mug", top_history=(0.2, 0.5, 0.83), stop_when_sure=0.9)
    )
    console.print(view)
    text = console.file.getvalue()
    assert "waiting for the squeeze" in text and "stops at 90 %" in text
    assert "[red]mug  83.0 %" in text  # a model's class name is data, never markup


def test_stop_when_sure_is_a_probability():
    from haptic.acquisition.anytime_watch import check_threshold
    from haptic.errors import UsageError

    assert check_threshold(None) is None and check_threshold(1) == 1.0
    for bad in (0, -0.1, 1.01, float("nan"), float("inf")):
        with pytest.raises(UsageError, match="in \\(0, 1\\]"):
            check_threshold(bad)


def test_a_scorer_that_cannot_start_is_one_line():
    """collect scores in a child process (no interpreter lock shared with the control loop;
    the collect test above runs it end to end): a scorer that fails there says so."""
    import functools

    from haptic.acquisition.anytime_watch import ProcessScorer
    from haptic.errors import AcquisitionError

    with pytest.raises(AcquisitionError, match="cannot score prefixes: ValueError") as e:
        ProcessScorer(functools.partial(int, "not a model"))
    assert "\n" not in str(e.value)

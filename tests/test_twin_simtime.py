"""The simulated-time rig against the byte-level virtual rig, and ``haptic twin generate``."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from haptic.acquisition.profile import EpProfile
from haptic.config import RigConfig
from haptic.dataset.store import DatasetStore
from haptic.virtual.catalog import get_object
from haptic.virtual.generate import GENERATE_OPTIONS
from haptic.virtual.simtime import SimulatedRig

HAPTIC = [sys.executable, "-m", "haptic"]
HANG_S = 300.0  #: a hang detector only
#: agreement of the two rigs' resampled arrays for the same seed: the byte-level rig's
#: control steps land late by a few ms on a busy machine and its plant steps at 4 ms,
#: generate's at 10 ms, so the joint angles agree on average to within KIN_MEAN_TOL_DEG and
#: at every step to within KIN_TOL_DEG (where a distal joint wraps fast, a few ms is a degree)
KIN_MEAN_TOL_DEG = 0.5
KIN_TOL_DEG = 4.0
#: the tactile frames' own noise differs (it is drawn per frame read), the contact does not
TAC_TOL_RAW = 2.0


def test_same_seed_same_grasps_as_collect_virtual(tmp_path):
    d = tmp_path / "C"
    r = subprocess.run(
        HAPTIC
        + [
            "collect",
            "--object",
            "sponge_smooth",
            "--virtual",
            "--grasps",
            "2",
            "--ep-seconds",
            "8",
            "--yes",
            "--out",
            str(d),
            "--seed",
            "11",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert r.returncode == 0, r.stderr
    assert len(json.loads(r.stdout)["written"]) == 2
    store = DatasetStore(d, create=False)
    real_time = sorted((store.read(p) for p in store.grasp_paths()), key=lambda g: g.started_utc)
    cfg = RigConfig()
    profile = EpProfile.from_config(cfg.ep).scaled_to(8.0)
    sim = SimulatedRig(get_object("sponge_smooth"), cfg, profile, 11, GENERATE_OPTIONS)
    for g in real_time:
        s = sim.grasp("sponge_smooth", {})
        diff = np.abs(s.kinesthetic - g.kinesthetic)
        assert diff.mean() < KIN_MEAN_TOL_DEG and diff.max() < KIN_TOL_DEG, diff.max(0)
        assert np.abs(s.tactile.mean((1, 2)) - g.tactile.mean((1, 2))).max() < TAC_TOL_RAW
    # and a different seed is a different grasp: the check above can fail
    other = SimulatedRig(get_object("sponge_smooth"), cfg, profile, 12, GENERATE_OPTIONS)
    apart = np.abs(other.grasp("sponge_smooth", {}).kinesthetic - real_time[0].kinesthetic)
    assert apart.mean() > KIN_MEAN_TOL_DEG


def test_generate_writes_valid_grasps_with_provenance(tmp_path):
    from haptic.dataset.validate import validate

    d = tmp_path / "V"
    r = subprocess.run(
        HAPTIC
        + [
            "twin",
            "generate",
            "--object",
            "ball_l,mouse",
            "--grasps",
            "1",
            "--seed",
            "4",
            "-o",
            str(d),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["grasps_written"] == 2
    assert not validate(str(d)).fails("error")
    store = DatasetStore(d, create=False)
    for p in store.grasp_paths():
        g = store.read(p)
        assert g.source == "virtual" and g.label in ("ball_l", "mouse")
        assert g.notes["virtual_seed"] == 4 and g.notes["catalog_version"] == out["catalog"]
        assert g.kinesthetic.shape == (41, 4) and g.tactile.shape == (21, 28, 50)
        # the squeeze closes the fingers and loads the sensor
        assert np.all(g.kinesthetic[-1, 2:] > g.kinesthetic[0, 2:]) and g.tactile[-1].sum() > 0


def test_generate_bad_input_is_one_line(tmp_path):
    r = subprocess.run(
        HAPTIC + ["twin", "generate", "--object", "spnge", "-o", str(tmp_path / "V")],
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr and "sponge" in r.stderr

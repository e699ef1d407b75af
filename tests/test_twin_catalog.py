"""The virtual object catalog files and the system identification behind ``haptic twin fit``."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from haptic.errors import ConfigError
from haptic.virtual.catalog import active_catalog, dump_catalog, load_catalog
from haptic.virtual.fit import fit_object, fit_profile, simulate_mean


def test_catalog_round_trips(tmp_path):
    base = active_catalog("builtin").objects
    spec = dataclasses.replace(base["mouse"], size_mm=31.25, breakaway_nm=0.31, pressure_scale=0.7)
    p = tmp_path / "c.toml"
    p.write_text(dump_catalog("test-1", [spec], "a header\nof two lines"))
    cat = load_catalog(p)
    assert cat.version == "test-1"
    got = cat.objects["mouse"]
    assert got.size_mm == pytest.approx(31.25) and got.breakaway_nm == pytest.approx(0.31)
    assert got.pressure_scale == pytest.approx(0.7) and got.wrap_deg == pytest.approx(spec.wrap_deg)
    assert cat.objects["gauge"] == base["gauge"]  # what the file does not name stays built in
    assert active_catalog(str(p)).objects["mouse"] == got


@pytest.mark.parametrize(
    "text, says",
    [
        ("[objects.mouse]\nfamily = 'mouse'\n", "no [catalog] version"),
        ("[catalog]\nversion = 'x'\n[objects.mouse]\nfamily = 'mouse'\n", "missing"),
        ("[catalog]\nversion = 'x'\n[objects.m]\nfamily = 'nope'\n" + "size_mm = 1\n", "missing"),
        ("[catalog\n", "not TOML"),
    ],
)
def test_bad_catalog_is_one_clear_error(tmp_path, text, says):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_catalog(p)
    assert says in e.value.message and str(p) in e.value.message
    with pytest.raises(ConfigError, match="cannot read"):
        load_catalog(tmp_path / "absent.toml")


def test_fit_recovers_a_known_object():
    """Grasps simulated from a changed catalog entry are fitted back from the old entry."""
    profile = fit_profile()
    start = active_catalog("builtin").objects["tennis_ball"]
    truth = dataclasses.replace(start, size_mm=start.size_mm - 6.0, wrap_deg=(20.0, 34.0))
    curve = simulate_mean(truth, profile)
    rng = np.random.default_rng(0)
    real = curve[None] + rng.normal(0.0, 0.3, (8, *curve.shape))
    fit = fit_object(start, real, profile, budget=60)
    assert fit.rms_before_deg > 3.0 and fit.rms_after_deg < 0.5 * fit.rms_before_deg
    assert fit.spec.wrap_deg[1] - fit.spec.wrap_deg[0] > 8.0  # the asymmetry is found
    assert fit.evaluations <= 60 + 2


def test_twin_fit_command_on_published_grasps(tmp_path, lhf_dir):
    """``haptic twin fit`` end to end on one published object: a catalog file that loads,
    closer to the real mean than the start, and a clear error for an object not there."""
    import json
    import subprocess
    import sys

    haptic = [sys.executable, "-m", "haptic"]
    d = tmp_path / "lhf"
    r = subprocess.run(
        haptic + ["import", "lhf", str(lhf_dir), "-o", str(d), "--objects", "mouse"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    out = tmp_path / "c.toml"
    r = subprocess.run(
        haptic
        + ["twin", "fit", str(d), "--object", "mouse", "--budget", "20", "-o", str(out), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    row = json.loads(r.stdout)["objects"][0]
    assert row["name"] == "mouse" and row["rms_after_deg"] < row["rms_before_deg"]
    assert load_catalog(out).objects["mouse"].pressure_scale != 1.0  # mouse has tactile data
    r = subprocess.run(
        haptic + ["twin", "fit", str(d), "--object", "ball_l", "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 1 and "ball_l" in r.stderr and "Traceback" not in r.stderr

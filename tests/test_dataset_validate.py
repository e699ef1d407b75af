"""``haptic validate``: each check fires on the damage it is for, and not on clean data."""

from __future__ import annotations

import dataclasses
import json
import shutil
import uuid as uuidlib
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from haptic.acquisition.resample import resample_grasp
from haptic.cli import cli
from haptic.dataset import schema as S
from haptic.dataset.hdf5io import read_grasp, write_grasp_file
from haptic.dataset.pack import pack_dataset
from haptic.dataset.store import DatasetStore
from haptic.dataset.synthetic import synthetic_grasp
from haptic.dataset.validate import validate
from haptic.grasp import Grasp

LABELS = ("ball", "sponge", "can")


@pytest.fixture(scope="module")
def clean_dataset(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("clean") / "d"
    store = DatasetStore(d)
    for i in range(18):
        store.write(synthetic_grasp(LABELS[i % 3], seed=i))
    return d


@pytest.fixture
def ds(clean_dataset, tmp_path) -> Path:
    d = tmp_path / "d"
    shutil.copytree(clean_dataset, d)
    return d


def _codes(report, file: str | None = "any") -> set[str]:
    return {f.code for f in report.findings if file == "any" or f.file == file}


def _rederive(g: Grasp) -> Grasp:
    """Make the resampled arrays follow from (edited) raw streams again."""
    r = resample_grasp(g)
    g.kinesthetic, g.tactile = r.kinesthetic, r.tactile
    return g


def _new(g: Grasp, **changes) -> Grasp:
    return dataclasses.replace(g, uuid=str(uuidlib.uuid4()), **changes)


def test_clean_dataset_has_no_warnings(clean_dataset):
    report = validate(clean_dataset)
    assert report.grasps_checked == 18
    assert [f for f in report.findings if f.severity != "info"] == []


def test_damaged_files_each_named_and_exit_1(ds):
    good = sorted(ds.glob("*.h5"))
    data = good[0].read_bytes()
    (ds / "truncated.h5").write_bytes(data[: len(data) // 2])
    (ds / "text.h5").write_text("this is not HDF5\n")
    g = read_grasp(good[1])
    nan = _new(g)
    nan.kinesthetic = g.kinesthetic.copy()
    nan.kinesthetic[3, 1] = np.nan
    write_grasp_file(ds / "nan.h5", nan)
    shutil.copy(good[2], ds / "shape.h5")
    with h5py.File(ds / "shape.h5", "r+") as f:
        f.attrs[S.ATTR_UUID] = str(uuidlib.uuid4())
        del f["resampled/tactile"]
        f["resampled/tactile"] = np.zeros((21, 50, 28), dtype=np.float32)
    shutil.copy(good[3], ds / "newer.h5")
    with h5py.File(ds / "newer.h5", "r+") as f:
        f.attrs[S.ATTR_SCHEMA_VERSION] = S.SCHEMA_VERSION + 1
    result = CliRunner().invoke(cli, ["validate", str(ds), "--json"])
    assert result.exit_code == 1, result.output
    out = json.loads(result.output)
    assert out["files_with_errors"] == sorted(
        ["truncated.h5", "text.h5", "nan.h5", "shape.h5", "newer.h5"]
    )
    by_file = {f["file"]: f["code"] for f in out["findings"] if f["severity"] == "error"}
    assert by_file["text.h5"] == "file.unreadable"
    assert by_file["nan.h5"] == "values.nonfinite"
    assert by_file["shape.h5"] == "shape.tactile"
    assert by_file["newer.h5"] == "schema.newer"
    assert by_file["truncated.h5"] in ("file.unreadable", "file.damaged")
    assert out["grasps_checked"] == 23
    # the human-readable form names them too, without a traceback
    text = CliRunner().invoke(cli, ["validate", str(ds)])
    assert text.exit_code == 1 and "Traceback" not in text.output
    for name in ("truncated.h5", "text.h5", "nan.h5", "shape.h5", "newer.h5"):
        assert name in text.output


def test_resampled_that_does_not_follow_from_raw(ds):
    g = read_grasp(sorted(ds.glob("*.h5"))[0])
    bad = _new(g)
    bad.kinesthetic = g.kinesthetic + 1.0
    p = DatasetStore(ds).write(bad)
    report = validate(ds)
    assert "resample.mismatch" in _codes(report, p.name)
    assert "resample.mismatch" not in _codes(validate(ds, resample=False))


def test_raw_stream_checks(ds):
    store = DatasetStore(ds)
    g = read_grasp(sorted(ds.glob("*.h5"))[0])
    # time stamps not strictly increasing
    a = _new(g)
    a.servos = dataclasses.replace(g.servos, t_s=g.servos.t_s.copy())
    a.servos.t_s[50] = a.servos.t_s[49]
    pa = store.write(a)
    # a gap: 40 potentiometer samples lost in the middle (resampled made consistent)
    b = _new(g)
    keep = np.r_[0:60, 100 : len(g.potentiometers.t_s)]
    b.potentiometers = type(g.potentiometers)(
        **{
            f.name: getattr(g.potentiometers, f.name)[keep]
            for f in dataclasses.fields(g.potentiometers)
        }
    )
    pb = store.write(_rederive(b))
    report = validate(ds)
    assert "raw.time_not_increasing" in _codes(report, pa.name)
    assert {"raw.gap", "raw.dropped"} <= _codes(report, pb.name)
    assert "resample.mismatch" not in _codes(report, pb.name)


def test_no_squeeze_stuck_and_limits(ds):
    store = DatasetStore(ds)
    g = read_grasp(sorted(ds.glob("*.h5"))[0])
    flat = _new(g)
    flat.commands = dataclasses.replace(
        g.commands, pwm_frac=np.full_like(g.commands.pwm_frac, 0.05)
    )
    pos = np.repeat(g.servos.position_deg[:1], len(g.servos.t_s), axis=0)
    # the servos drove the flat command (a servo off its command would be an error)
    pwm = np.full_like(g.servos.pwm_frac, 0.05)
    flat.servos = dataclasses.replace(g.servos, position_deg=pos, pwm_frac=pwm)
    p_flat = store.write(_rederive(flat))
    stuck = _new(g)
    ang = g.potentiometers.angle_deg.copy()
    ang[:, 0] = ang[0, 0]
    ang[:, 1] += 200.0
    stuck.potentiometers = dataclasses.replace(g.potentiometers, angle_deg=ang)
    p_stuck = store.write(_rederive(stuck))
    report = validate(ds)
    assert "ep.no_squeeze" in _codes(report, p_flat.name)
    assert {"joint.stuck", "joint.limits"} <= _codes(report, p_stuck.name)
    assert not report.fails("error")
    assert report.fails("warn")


def test_saturation_and_dead_sensels(ds):
    store = DatasetStore(ds)
    paths = sorted(ds.glob("ball--*.h5"))
    g = read_grasp(paths[0])
    sat = _new(g)
    frames = g.tactile_raw.frames.copy()
    frames[:, 2:20, 5:40] = 255
    sat.tactile_raw = dataclasses.replace(g.tactile_raw, frames=frames)
    p_sat = store.write(_rederive(sat))
    for p in paths[1:4]:  # one sensel dead in three grasps (of 19 with tactile)
        h = read_grasp(p)
        dead = _new(h)
        fr = h.tactile_raw.frames.copy()
        fr[:, 14, 25] = 0
        dead.tactile_raw = dataclasses.replace(h.tactile_raw, frames=fr)
        store.write(_rederive(dead))
        p.unlink()
    report = validate(ds)
    assert "tactile.saturated" in _codes(report, p_sat.name)
    dead = [f for f in report.findings if f.code == "tactile.dead_sensels"]
    assert len(dead) == 1 and "(row 14, col 25)" in dead[0].message and dead[0].file is None


def test_duplicates_near_duplicates_and_imbalance(ds):
    store = DatasetStore(ds)
    g, g2 = (read_grasp(p) for p in sorted(ds.glob("sponge--*.h5"))[:2])
    p_copy = store.write(_new(g))
    relabel = _new(g2, label="can")
    p_relabel = store.write(relabel)
    near = _new(g)
    near.tactile = None
    near.kinesthetic = g.kinesthetic + np.float32(1e-3)
    near.servos = near.potentiometers = near.tactile_raw = near.commands = None
    store.write(near)
    shutil.copy(store.path_for(g), ds / "renamed--0000.h5")  # same uuid under two names
    store.write(synthetic_grasp("rare", seed=77, with_raw=False))
    report = validate(ds, resample=False)
    codes = _codes(report)
    assert {
        "duplicate.data",
        "duplicate.near",
        "duplicate.across_labels",
        "duplicate.uuid",
        "classes.imbalance",
        "classes.few",
        "uuid.file_name",
    } <= codes
    across = [f for f in report.findings if f.code == "duplicate.across_labels"]
    assert across and all(f.severity == "error" for f in across)
    assert {p_relabel.name, store.path_for(g2).name} & {f.file for f in across}
    copies = [f for f in report.findings if f.code == "duplicate.data"]
    assert copies and all(f.severity == "warn" for f in copies)
    assert (
        any(p_copy.name in f.message or f.file == p_copy.name for f in copies) or len(copies) >= 2
    )
    assert {f.file for f in report.findings if f.code == "duplicate.uuid"} == {
        "renamed--0000.h5",
        store.path_for(g).name,
    }


def test_label_missing_and_leftovers_and_fail_on(ds):
    p = sorted(ds.glob("*.h5"))[0]
    q = ds / "nolabel.h5"
    shutil.copy(p, q)
    with h5py.File(q, "r+") as f:
        f.attrs[S.ATTR_LABEL] = ""
        f.attrs[S.ATTR_UUID] = str(uuidlib.uuid4())
        del f.attrs[S.ATTR_STARTED_UTC]
    (ds / f"{S.TEMP_PREFIX}x.999999999.ab{S.TEMP_SUFFIX}").write_bytes(b"partial")
    (ds / "desktop.ini").write_text("[.ShellClassInfo]\n")
    report = validate(ds)
    assert {"label.missing", "schema.missing_attr"} <= _codes(report, "nolabel.h5")
    assert "temp.leftover" in _codes(report)
    assert "file.stray" in _codes(report, "desktop.ini")
    q.unlink()
    runner = CliRunner()
    assert runner.invoke(cli, ["validate", str(ds)]).exit_code == 0
    assert runner.invoke(cli, ["validate", str(ds), "--fail-on", "warn"]).exit_code == 1
    assert runner.invoke(cli, ["clean", str(ds)]).exit_code == 0
    assert runner.invoke(cli, ["validate", str(ds), "--fail-on", "warn"]).exit_code == 0


def test_packed_manifest_verified(ds, tmp_path):
    packed = tmp_path / "p.h5"
    pack_dataset(ds, packed)
    report = validate(packed)
    assert report.kind == "packed" and report.grasps_checked == 18
    assert not report.fails("warn"), report.to_dict()
    # a source file changes after packing: the pack is stale
    g = read_grasp(sorted(ds.glob("*.h5"))[0])
    victim = DatasetStore(ds).path_for(g)
    victim.unlink()
    DatasetStore(ds).write(dataclasses.replace(g, operator="someone else"))
    assert "pack.stale" in _codes(validate(packed))
    # a flipped value inside the pack: its row no longer matches the manifest
    with h5py.File(packed, "r+") as f:
        row = int(np.flatnonzero(f[S.PACKED_HAS_TACTILE][()])[3])
        t = f[S.PACKED_TACTILE][row]
        t[10, 14, 25] += 1.0
        f[S.PACKED_TACTILE][row] = t
        name = f[S.GROUP_MANIFEST][S.MANIFEST_FILES][row].decode()
    result = CliRunner().invoke(cli, ["validate", str(packed), "--json"])
    assert result.exit_code == 1
    out = json.loads(result.output)
    bad = [f for f in out["findings"] if f["code"] == "pack.hash_mismatch"]
    assert len(bad) == 1 and name in bad[0]["file"]
    assert "pack.fingerprint" in {f["code"] for f in out["findings"]}


def test_validate_missing_path_is_one_line_error(tmp_path):
    result = CliRunner().invoke(cli, ["validate", str(tmp_path / "nope")])
    assert result.exit_code == 2 and "Traceback" not in result.output


def test_repeated_findings_are_grouped(capsys):
    from haptic.commands.dataset import _print_findings
    from haptic.dataset.validate import Finding, ValidationReport

    rep = ValidationReport("d", "directory")
    rep.findings = [
        Finding("warn", "duplicate.near", f"near {i}", f"g{i}.h5", "same hint") for i in range(6)
    ]
    rep.findings.append(Finding("error", "shape.tactile", "bad shape", "x.h5", "fix it"))
    _print_findings(rep, False, "grouped")
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("error x.h5: [shape.tactile]")
    grouped = [line for line in out if "[duplicate.near] x6" in line]
    assert grouped == ["warn  [duplicate.near] x6: g0.h5, g1.h5, g2.h5 and 3 more"]
    assert sum("hint: same hint" in line for line in out) == 1
    _print_findings(rep, False, "summary")
    out = capsys.readouterr().out
    assert "[shape.tactile] x1: x.h5" in out and "[duplicate.near] x6" in out
    _print_findings(rep, False, "all")
    assert capsys.readouterr().out.count("[duplicate.near]") == 6


def test_many_identical_arrays_say_the_data_repeats(tmp_path):
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from _classify_toy import toy_arrays, write_dataset

    a = toy_arrays(2, 6)
    a.tactile[:5] = a.tactile[0]  # five grasps of obj0 share one tactile array
    a.kinesthetic[7] = a.kinesthetic[6]  # two of obj1 share one kinesthetic array
    write_dataset(a, tmp_path / "d")
    report = validate(tmp_path / "d", resample=False)
    dup = {
        f.message.split(" have")[0]: f.hint for f in report.findings if f.code == "duplicate.data"
    }
    assert "the data repeats" in dup["5 grasps of obj0"]
    assert "stored twice" in dup["2 grasps of obj1"]

"""``haptic export --format lhf``: the published layout, and its round trip through ``import lhf``."""

from __future__ import annotations

import json

import numpy as np
import scipy.io
from _classify_toy import toy_arrays, write_dataset
from click.testing import CliRunner
from test_dataset_lhf import _fake_lhf

from haptic.cli import cli
from haptic.dataset.arrays import load_arrays


def _run(*args):
    res = CliRunner().invoke(cli, [str(a) for a in args])
    return res.exit_code, res.output


def _same_arrays(a, b, *, by_group: bool) -> None:
    key_a = a.groups if by_group else a.grasp_ids
    key_b = b.groups if by_group else b.grasp_ids
    ia, ib = np.argsort(key_a), np.argsort(key_b)
    assert list(key_a[ia]) == list(key_b[ib])
    np.testing.assert_array_equal(a.labels[ia], b.labels[ib])
    for name in ("kinesthetic", "tactile", "has_kinesthetic", "has_tactile"):
        x, y = getattr(a, name)[ia], getattr(b, name)[ib]
        assert x.dtype == y.dtype, name
        np.testing.assert_array_equal(x, y, err_msg=name)


def test_export_then_import_gives_the_same_arrays(tmp_path):
    src = _fake_lhf(tmp_path / "src")
    assert _run("import", "lhf", src, "-o", tmp_path / "d")[0] == 0
    code, out = _run("export", tmp_path / "d", "--format", "lhf", "-o", tmp_path / "x", "--json")
    assert code == 0, out
    res = json.loads(out)
    assert res["grasps"] == 6 and res["renumbered"] == 0
    assert (res["kinesthetic_files"], res["tactile_files"]) == (5, 4)
    # the published names, variables, shapes and dtypes
    k = scipy.io.loadmat(tmp_path / "x" / "Kinesthetic-Data" / "cube_" / "cube_5.mat")
    t = scipy.io.loadmat(tmp_path / "x" / "Tactile_Data_Norm" / "cube_" / "cube_5.mat")
    assert k["datos2"].shape == (4, 41) and k["datos2"].dtype == np.float64
    assert t["frames2"].shape == (50, 28, 21) and t["frames2"].dtype == np.float64
    assert scipy.io.whosmat(tmp_path / "x" / "Kinesthetic-Data" / "cube_" / "cube_5.mat") == [
        ("datos2", (4, 41), "double")
    ]
    orig = scipy.io.loadmat(src / "Tactile_Data_Norm" / "cube_" / "cube_5.mat")["frames2"]
    np.testing.assert_allclose(t["frames2"], orig, rtol=0, atol=1e-12)
    assert _run("import", "lhf", tmp_path / "x", "-o", tmp_path / "y")[0] == 0
    _same_arrays(load_arrays(tmp_path / "d"), load_arrays(tmp_path / "y"), by_group=False)


def test_recorded_grasps_are_numbered_in_file_order(tmp_path):
    a = toy_arrays(2, 3)
    write_dataset(a, tmp_path / "d")
    code, out = _run("export", tmp_path / "d", "-o", tmp_path / "x")
    assert code == 0, out
    assert "6 numbered by file order" in out
    assert sorted(p.name for p in (tmp_path / "x" / "Tactile_Data_Norm" / "obj1_").iterdir()) == [
        "obj1_1.mat",
        "obj1_2.mat",
        "obj1_3.mat",
    ]
    assert _run("import", "lhf", tmp_path / "x", "-o", tmp_path / "y")[0] == 0
    b = load_arrays(tmp_path / "y")
    # the toy tactile values are fractional: they come back rounded, the angles exactly
    assert len(b) == len(a)
    np.testing.assert_array_equal(
        np.sort(b.kinesthetic.reshape(len(b), -1), 0), np.sort(a.kinesthetic.reshape(len(a), -1), 0)
    )
    assert np.abs(np.sort(b.tactile.ravel()) - np.sort(np.rint(a.tactile).ravel())).max() == 0


def test_export_refuses_a_non_empty_folder(tmp_path):
    write_dataset(toy_arrays(2, 2), tmp_path / "d")
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    code, out = _run("export", tmp_path / "d", "-o", tmp_path / "x")
    assert code == 1 and "not empty" in out and "Traceback" not in out


def test_published_subset_round_trip(lhf_dir, tmp_path):
    assert (
        _run("import", "lhf", lhf_dir, "-o", tmp_path / "d", "--objects", "sponge_tube,ball_l")[0]
        == 0
    )
    assert _run("export", tmp_path / "d", "-o", tmp_path / "x")[0] == 0
    # the exported files hold the published values: the angles to float32 (what a dataset
    # stores), the tactile frames to the last bit of k / 255
    for sub, var, folder, fname in (
        ("Kinesthetic-Data", "datos2", "ball_l_", "ball_l_12.mat"),
        ("Kinesthetic-Data", "datos2", "sponge_tube_", "sponge_tube_3.mat"),
        ("Tactile_Data_Norm", "frames2", "sponge_tube_", "sponge_tube_7.mat"),
    ):
        ours = scipy.io.loadmat(tmp_path / "x" / sub / folder / fname)[var]
        theirs = scipy.io.loadmat(lhf_dir / sub / folder / fname)[var]
        assert ours.shape == theirs.shape and ours.dtype == theirs.dtype
        if var == "datos2":
            np.testing.assert_array_equal(ours.astype(np.float32), theirs.astype(np.float32))
            assert np.abs(ours - theirs).max() < 1e-5
        else:
            np.testing.assert_allclose(ours, theirs, rtol=1e-15, atol=0)
    assert _run("import", "lhf", tmp_path / "x", "-o", tmp_path / "y")[0] == 0
    _same_arrays(load_arrays(tmp_path / "d"), load_arrays(tmp_path / "y"), by_group=False)

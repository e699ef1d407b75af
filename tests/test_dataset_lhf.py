"""Import of the published LSTM-Haptic-Fusion dataset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from click.testing import CliRunner

from haptic.cli import cli
from haptic.dataset.arrays import load_arrays
from haptic.dataset.importers.lhf import grasp_uuid, import_lhf, tactile_from_mat
from haptic.dataset.store import DatasetStore
from haptic.dataset.validate import validate
from haptic.errors import DatasetError


def _fake_lhf(root: Path) -> Path:
    """A tiny tree with the published quirks: gaps, desktop.ini, an empty folder, a bad file."""
    rng = np.random.default_rng(0)
    for obj, numbers, tactile in (("cube_", (1, 2, 5), True), ("pen_", (1, 3), False)):
        kdir = root / "Kinesthetic-Data" / obj
        kdir.mkdir(parents=True)
        (kdir / "desktop.ini").write_text("[.ShellClassInfo]\n")
        for n in numbers:
            scipy.io.savemat(kdir / f"{obj}{n}.mat", {"datos2": 30 + 20 * rng.random((4, 41))})
            if tactile:
                tdir = root / "Tactile_Data_Norm" / obj
                tdir.mkdir(parents=True, exist_ok=True)
                scipy.io.savemat(
                    tdir / f"{obj}{n}.mat", {"frames2": rng.integers(0, 256, (50, 28, 21)) / 255}
                )
    (root / "Kinesthetic-Data" / "empty_").mkdir()
    (root / "Kinesthetic-Data" / "desktop.ini").write_text("x")
    scipy.io.savemat(
        root / "Kinesthetic-Data" / "pen_" / "pen_7.mat", {"datos2": np.zeros((3, 41))}
    )
    (root / "Kinesthetic-Data" / "pen_" / "pen_8.mat").write_bytes(b"garbage")
    # a tactile grasp without its kinesthetic file is imported as tactile only
    scipy.io.savemat(
        root / "Tactile_Data_Norm" / "cube_" / "cube_9.mat", {"frames2": np.zeros((50, 28, 21))}
    )
    return root


def test_tactile_orientation_mapping():
    frames2 = np.arange(50 * 28 * 21, dtype=np.float64).reshape(50, 28, 21) % 256 / 255
    cells = tactile_from_mat(frames2)
    assert cells.shape == (21, 28, 50) and cells.dtype == np.float32
    for t, r, c in ((0, 0, 0), (20, 27, 49), (7, 3, 41)):
        assert cells[t, r, c] == pytest.approx(frames2[c, r, t] * 255)


def test_import_fake_tree(tmp_path):
    src = _fake_lhf(tmp_path / "src")
    report = import_lhf(src, tmp_path / "d")
    assert report.imported == 6
    assert report.objects == {"cube": 4, "pen": 2}
    assert (report.with_tactile, report.kinesthetic_only, report.tactile_only) == (3, 2, 1)
    assert report.empty_folders == ["Kinesthetic-Data/empty_"]
    reasons = {s.path: s.reason for s in report.skipped}
    assert "shape" in reasons["Kinesthetic-Data/pen_/pen_7.mat"]
    assert "unreadable" in reasons["Kinesthetic-Data/pen_/pen_8.mat"]
    assert "Kinesthetic-Data/cube_/desktop.ini" in reasons
    store = DatasetStore(tmp_path / "d", create=False)
    g = store.read(grasp_uuid("cube", 5))
    mat = scipy.io.loadmat(src / "Kinesthetic-Data" / "cube_" / "cube_5.mat")["datos2"]
    np.testing.assert_allclose(g.kinesthetic, mat.T, rtol=1e-6)
    assert g.provenance["files"] == {
        "kinesthetic": "Kinesthetic-Data/cube_/cube_5.mat",
        "tactile": "Tactile_Data_Norm/cube_/cube_5.mat",
    }
    assert g.source == "imported" and g.provenance["group"] == "cube/5"
    only_t = store.read(grasp_uuid("cube", 9))
    assert only_t.kinesthetic is None and only_t.modalities == ("tactile",)
    again = import_lhf(src, tmp_path / "d")
    assert again.imported == 0 and again.already_present == 6


def test_not_an_lhf_tree(tmp_path):
    with pytest.raises(DatasetError, match="does not look like"):
        import_lhf(tmp_path, tmp_path / "d")


def test_import_shared_subset_validates(lhf_dir, tmp_path):
    dest = tmp_path / "D"
    result = CliRunner().invoke(
        cli,
        [
            "import",
            "lhf",
            str(lhf_dir),
            "-o",
            str(dest),
            "--objects",
            "sponge_tube,antiseptic_bottle,constructable_yelllow_brick",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "imported 100 grasps of 2 objects" in result.output
    assert "Kinesthetic-Data_Norm" in result.output
    info = json.loads(CliRunner().invoke(cli, ["info", str(dest), "--json"]).output)
    assert info["grasps"] == 100
    assert info["objects"] == {"antiseptic_bottle": 50, "sponge_tube": 50}
    assert info["tactile_per_object"] == {"sponge_tube": 50}
    assert info["sources"] == {"imported": 100} and info["schema_versions"] == {"1": 100}
    report = validate(dest)
    assert not report.fails("error"), report.to_dict()
    # imported grasps have no raw streams and no EP: those checks must stay silent
    assert not {f.code for f in report.findings} & {
        "ep.no_squeeze",
        "raw.gap",
        "resample.mismatch",
        "started_utc.missing",
        "resample.unchecked",
    }
    # the values are the published ones: tactile raw units, kinesthetic degrees
    store = DatasetStore(dest, create=False)
    g = store.read(grasp_uuid("sponge_tube", 7))
    mat = scipy.io.loadmat(lhf_dir / "Tactile_Data_Norm" / "sponge_tube_" / "sponge_tube_7.mat")[
        "frames2"
    ]
    assert g.tactile[20, 10, 30] == pytest.approx(mat[30, 10, 20] * 255)
    assert g.tactile.max() <= 255 and np.all(g.tactile == np.round(g.tactile))
    a = load_arrays(dest)
    assert a.has_tactile.sum() == 50 and a.has_kinesthetic.all()
    assert set(a.groups) >= {"sponge_tube/7", "antiseptic_bottle/1"}
    # numbers 1-15 are never withheld
    assert {f"sponge_tube/{n}" for n in range(1, 16)} <= set(a.groups)

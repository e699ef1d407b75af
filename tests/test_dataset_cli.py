"""pack, info, show, clean and the training arrays, through the command line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from haptic.cli import cli
from haptic.dataset import schema as S
from haptic.dataset.arrays import load_arrays
from haptic.dataset.store import DatasetStore
from haptic.dataset.synthetic import synthetic_grasp

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def ds(tmp_path) -> Path:
    store = DatasetStore(tmp_path / "d")
    for i in range(6):
        store.write(synthetic_grasp(("ball", "cup")[i % 2], seed=i, with_tactile=i != 5))
    return store.path


def _run(*args: str):
    return CliRunner().invoke(cli, list(args))


def test_info_json(ds):
    r = _run("info", str(ds), "--json")
    assert r.exit_code == 0, r.output
    info = json.loads(r.output)
    assert info["grasps"] == 6 and info["objects"] == {"ball": 3, "cup": 3}
    assert info["modalities"]["tactile"] == 5 and info["modalities"]["kinesthetic_only"] == 1
    assert info["sessions"] == {"synthetic": 6} and info["sources"] == {"virtual": 6}
    assert info["shapes"]["tactile"] == {"21x28x50": 5}
    # the squeeze window (what the arrays cover) and the whole EP are two lengths, named apart
    assert info["squeeze_window_s"]["count"] == 6 and info["squeeze_window_s"][
        "median"
    ] == pytest.approx(1.0)
    assert info["ep_duration_s"]["count"] == 6 and info["ep_duration_s"]["median"] == pytest.approx(
        2.0
    )
    assert "durations_s" not in info
    assert info["schema_versions"] == {str(S.SCHEMA_VERSION_FULL): 6}
    assert "raw_streams" in info and info["raw_streams"]["servos"] == 6
    text = _run("info", str(ds))
    assert text.exit_code == 0 and "EP durations" not in text.output
    assert (
        "squeeze window (resampled): 1.00..1.00 s" in text.output
        and "whole EP: 2.00..2.00 s" in text.output
    )


def test_pack_then_arrays_and_info_agree(ds, tmp_path):
    out = tmp_path / "packed.h5"
    r = _run("pack", str(ds), "-o", str(out), "--json")
    assert r.exit_code == 0, r.output
    res = json.loads(r.output)
    a_dir, a_pack = load_arrays(ds), load_arrays(out)
    assert res["fingerprint"] == a_dir.fingerprint == a_pack.fingerprint
    for field in ("grasp_ids", "labels", "sources", "groups", "has_kinesthetic", "has_tactile"):
        np.testing.assert_array_equal(getattr(a_dir, field), getattr(a_pack, field))
    np.testing.assert_array_equal(a_dir.tactile, a_pack.tactile)
    assert a_pack.tactile.shape == (6, 21, 28, 50) and a_pack.kinesthetic.dtype == np.float32
    assert not a_pack.has_tactile.all() and a_pack.tactile[~a_pack.has_tactile].max() == 0
    info = json.loads(_run("info", str(out), "--json").output)
    assert (
        info["kind"] == "packed"
        and info["grasps"] == 6
        and info["objects"] == {"ball": 3, "cup": 3}
    )
    assert _run("validate", str(out)).exit_code == 0


def test_pack_raw_keeps_the_raw_streams(ds, tmp_path):
    import h5py

    plain, raw = tmp_path / "plain.h5", tmp_path / "raw.h5"
    assert _run("pack", str(ds), "-o", str(plain)).exit_code == 0
    r = _run("pack", str(ds), "-o", str(raw), "--raw", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["raw_grasps"] == 6
    store = DatasetStore(ds, create=False)
    with h5py.File(plain) as f:
        assert S.PACKED_RAW not in f and not f.attrs[S.ATTR_PACKED_RAW]
    with h5py.File(raw) as f:
        assert f.attrs[S.ATTR_PACKED_RAW]
        for p in store.grasp_paths():
            g = store.read(p)
            kept = f[S.PACKED_RAW][g.uuid]
            np.testing.assert_array_equal(kept["servos"]["position_deg"][()], g.servos.position_deg)
            assert set(kept) == {
                k for k, v in S.RAW_GRASP_FIELD.items() if getattr(g, v) is not None
            }
    # the resampled arrays are the same with or without --raw
    assert load_arrays(raw).fingerprint == load_arrays(plain).fingerprint
    assert _run("validate", str(raw)).exit_code == 0


def test_pack_refuses_to_write_into_the_dataset(ds):
    r = _run("pack", str(ds), "-o", str(ds / "p.h5"))
    assert r.exit_code == 1 and "cannot go inside" in r.output


def test_fingerprint_changes_with_the_data(ds):
    before = load_arrays(ds).fingerprint
    DatasetStore(ds).write(synthetic_grasp("ball", seed=50, with_raw=False))
    assert load_arrays(ds).fingerprint != before


def test_show_writes_a_png(ds, tmp_path):
    store = DatasetStore(ds)
    p = store.grasp_paths()[0]
    uid = S.uuid_from_file_name(p.name)
    for key in (uid, uid[:6], p.name):
        out = tmp_path / f"g-{key[:4]}.png"
        r = _run("show", str(ds), key, "-o", str(out))
        assert r.exit_code == 0, r.output
        assert out.read_bytes()[:8] == PNG_MAGIC and out.stat().st_size > 20_000
    packed = tmp_path / "p.h5"
    _run("pack", str(ds), "-o", str(packed))
    out = tmp_path / "from-pack.png"
    assert _run("show", str(packed), uid[:8], "-o", str(out)).exit_code == 0
    assert out.read_bytes()[:8] == PNG_MAGIC
    r = _run("show", str(ds), "nonexistent", "-o", str(tmp_path / "x.png"))
    assert r.exit_code == 1 and "no grasp" in r.output and "Traceback" not in r.output


def test_clean_dry_run_and_remove(ds):
    leftover = ds / f"{S.TEMP_PREFIX}abc.999999999.00{S.TEMP_SUFFIX}"
    leftover.write_bytes(b"x")
    r = _run("clean", str(ds), "--dry-run", "--json")
    assert (
        json.loads(r.output) == {"would_remove": [leftover.name], "kept_live": []}
        and leftover.exists()
    )
    r = _run("clean", str(ds))
    assert r.exit_code == 0 and "removed 1" in r.output and not leftover.exists()
    assert len(DatasetStore(ds).grasp_paths()) == 6


def test_load_arrays_of_missing_or_empty(tmp_path):
    from haptic.errors import DatasetError

    with pytest.raises(DatasetError, match="does not exist"):
        load_arrays(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no grasp"):
        load_arrays(tmp_path / "empty")
    (tmp_path / "junk.h5").write_text("junk")
    with pytest.raises(DatasetError):
        load_arrays(tmp_path / "junk.h5")

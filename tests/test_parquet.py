"""export --format parquet and import parquet: the same arrays back, readable by pandas,
pyarrow and (where installed) Hugging Face datasets; a card that shows labels as text."""

from __future__ import annotations

import builtins
import json
import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from haptic.cli import cli
from haptic.dataset.hdf5io import grasp_equal
from haptic.dataset.store import DatasetStore
from haptic.dataset.synthetic import synthetic_grasp

pa = pytest.importorskip("pyarrow", reason="pip install 'haptic-toolkit[parquet]'")
pq = pytest.importorskip("pyarrow.parquet")

DATA = Path("data") / "train-00000-of-00001.parquet"


def run(*args: str):
    return CliRunner().invoke(cli, list(args))


def make(path: Path, labels=("ball", "cup", "sponge tube")) -> DatasetStore:
    store = DatasetStore(path)
    for i in range(5):
        store.write(synthetic_grasp(labels[i % len(labels)], seed=i, with_tactile=i != 4))
    return store


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    base = tmp_path_factory.mktemp("pq")
    src = make(base / "d")
    out = base / "out"
    r = run("export", str(src.path), "--format", "parquet", "-o", str(out), "--raw", "--json")
    assert r.exit_code == 0, r.output
    return src, out, json.loads(r.output)


def test_round_trip_gives_back_every_array(exported, tmp_path):
    src, out, res = exported
    assert res["grasps"] == 5 and res["raw"] is True
    back = tmp_path / "back"
    r = run("import", "parquet", str(out), "-o", str(back), "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["imported"] == 5
    b = DatasetStore(back, create=False)
    for p in src.grasp_paths():
        assert grasp_equal(src.read(p), b.read(p.name))  # raw streams and metadata too
    # importing again adds nothing
    r = run("import", "parquet", str(out), "-o", str(back), "--json")
    assert json.loads(r.output)["already_present"] == 5


def test_without_raw_the_resampled_arrays_come_back(tmp_path):
    src = make(tmp_path / "d")
    out = tmp_path / "out"
    assert run("export", str(src.path), "--format", "parquet", "-o", str(out)).exit_code == 0
    assert "raw_servos_t_s" not in pq.read_schema(out / DATA).names
    back = tmp_path / "back"
    assert run("import", "parquet", str(out / DATA), "-o", str(back)).exit_code == 0
    b = DatasetStore(back, create=False)
    for p in src.grasp_paths():
        g, h = src.read(p, raw=False), b.read(p.name)
        assert (g.label, g.session_id, g.source, g.provenance) == (
            h.label,
            h.session_id,
            h.source,
            h.provenance,
        )
        assert np.array_equal(g.kinesthetic, h.kinesthetic)
        assert (g.tactile is None and h.tactile is None) or np.array_equal(g.tactile, h.tactile)
        assert h.servos is None


def test_pandas_and_pyarrow_read_it_and_the_card_states_the_pack_fingerprint(exported, tmp_path):
    import pandas as pd

    src, out, res = exported
    df = pd.read_parquet(out / DATA)
    assert len(df) == 5 and list(df["grasp_id"]) == sorted(df["grasp_id"])
    k = np.stack([np.stack(x) for x in df["kinesthetic"]])
    assert k.shape == (5, 41, 4) and k.dtype == np.float32
    assert df["tactile"].isna().sum() == 1 and (~df["has_tactile"]).sum() == 1
    t = pq.read_table(out / DATA, columns=["tactile"]).column(0)
    assert t.type.list_size == 21 and t.type.value_type.value_type.list_size == 50
    packed = tmp_path / "p.h5"
    r = run("pack", str(src.path), "-o", str(packed), "--json")
    fingerprint = json.loads(r.output)["fingerprint"]
    card = (out / "README.md").read_text()
    assert res["fingerprint"] == fingerprint and fingerprint in card
    assert 'license: "unknown"' in card and "| sponge tube | 1 | 1 |" in card
    assert "pd.read_parquet" in card and 'load_dataset("parquet"' in card


def test_card_shows_a_hostile_label_as_text(tmp_path):
    hostile = ("<img src=x onerror=alert(1)>", "[click](javascript:alert(1))", "a|b`c*")
    src = make(tmp_path / "d", labels=hostile)
    out = tmp_path / "out"
    r = run("export", str(src.path), "--format", "parquet", "-o", str(out), "--license", "<b>x")
    assert r.exit_code == 1 and "licence identifier" in r.output and not out.exists()
    r = run(
        "export", str(src.path), "--format", "parquet", "-o", str(out), "--license", "cc-by-4.0"
    )
    assert r.exit_code == 0, r.output
    card = (out / "README.md").read_text()
    assert "<img" not in card and "](javascript" not in card and 'license: "cc-by-4.0"' in card
    assert "&lt;img src=x onerror=alert\\(1\\)&gt;" in card
    table = pq.read_table(out / DATA, columns=["label"]).column(0).to_pylist()
    assert set(table) == set(hostile)  # the data itself is kept exactly


def test_missing_pyarrow_is_one_line_with_how_to_install(tmp_path, monkeypatch):
    src = make(tmp_path / "d")
    real = builtins.__import__

    def no_pyarrow(name, *a, **kw):
        if name.startswith("pyarrow"):
            raise ImportError(name)
        return real(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", no_pyarrow)
    r = run("export", str(src.path), "--format", "parquet", "-o", str(tmp_path / "o"))
    assert r.exit_code == 1 and r.output.count("\n") == 1
    assert "haptic-toolkit[parquet]" in r.output and not (tmp_path / "o").exists()


def test_export_refuses_a_folder_that_is_not_empty(exported):
    src, out, _ = exported
    r = run("export", str(src.path), "--format", "parquet", "-o", str(out))
    assert r.exit_code == 1 and "not empty" in r.output


def test_hugging_face_datasets_reads_the_export(exported, tmp_path, monkeypatch):
    datasets = pytest.importorskip(
        "datasets",
        reason="Hugging Face datasets is not installed (not in dev: ~80 s to install; "
        "pip install datasets to run this)",
    )
    _, out, _ = exported
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    ds = datasets.load_dataset(
        "parquet", data_dir=str(out), split="train", cache_dir=str(tmp_path / "cache")
    ).with_format("numpy")
    assert len(ds) == 5
    assert ds[0]["kinesthetic"].shape == (41, 4) and ds[0]["tactile"].shape == (21, 28, 50)
    assert set(ds["label"]) == {"ball", "cup", "sponge tube"}


def test_published_grasps_round_trip(lhf_dir, tmp_path):
    """Published grasps (the first 12 of two objects, with their tactile frames): import lhf
    -> export parquet -> import parquet gives back every array bit for bit."""
    import shutil

    sub = tmp_path / "src"
    for kind in ("Kinesthetic-Data", "Tactile_Data_Norm"):
        for obj in ("ball_l_", "coke_bottle_"):
            (sub / kind / obj).mkdir(parents=True)
            for n in range(1, 13):
                f = lhf_dir / kind / obj / f"{obj}{n}.mat"
                if f.exists():
                    shutil.copy(f, sub / kind / obj / f.name)
    d = tmp_path / "lhf"
    r = run("import", "lhf", str(sub), "-o", str(d))
    assert r.exit_code == 0, r.output
    out = tmp_path / "out"
    assert run("export", str(d), "--format", "parquet", "-o", str(out)).exit_code == 0
    back = tmp_path / "back"
    assert run("import", "parquet", str(out), "-o", str(back)).exit_code == 0
    a, b = DatasetStore(d, create=False), DatasetStore(back, create=False)
    paths = a.grasp_paths()
    assert len(paths) == len(b.grasp_paths()) >= 12
    assert sum(a.read(p, raw=False).tactile is not None for p in paths) >= 6
    for p in paths:
        g, h = a.read(p, raw=False), b.read(p.name, raw=False)
        assert (g.label, g.provenance["group"]) == (h.label, h.provenance["group"])
        for x, y in ((g.kinesthetic, h.kinesthetic), (g.tactile, h.tactile)):
            assert (x is None and y is None) or (x.dtype == y.dtype and x.tobytes() == y.tobytes())
    assert os.path.getsize(out / DATA) > 0

"""haptic train / predict / evaluate through the CLI, and their error cases."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
from _classify_toy import toy_arrays, write_dataset
from _sealed import torch_save_sealed
from click.testing import CliRunner

from haptic.classify.bundle import load_bundle
from haptic.classify.deploy import predict_dataset
from haptic.cli import cli
from haptic.errors import ModelError


def run(*args):
    res = CliRunner().invoke(cli, [str(a) for a in args])
    return res.exit_code, res.output


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    d = tmp_path_factory.mktemp("classify")
    write_dataset(toy_arrays(3, 8, seed=0, tactile_classes=2), d / "train")
    write_dataset(toy_arrays(3, 5, seed=1, tactile_classes=2), d / "other")
    code, out = run("train", d / "train", "-o", d / "model.pt", "--seed", "3", "--json")
    assert code == 0, out
    return d, json.loads(out.strip().splitlines()[-1])


def test_train_then_predict_on_other_grasps(trained):
    d, info = trained
    assert info["n_train"] == 24 and info["classes"] == {"tactile": 2, "kinesthetic": 3}
    assert info["fusers"] == ["bayesian", "loglinear", "neural"]
    code, out = run("predict", d / "model.pt", d / "other", "--json")
    assert code == 0, out
    res = json.loads(out)
    assert res["n"] == 15 and res["n_trained_on"] == 0
    assert set(res["accuracy"]) >= {"tactile", "kinesthetic", "bayesian", "neural"}
    for name in ("tactile", "kinesthetic", "bayesian", "neural", "loglinear"):
        assert res["accuracy"][name] >= 0.9, (name, res["accuracy"])
    assert res["n_scored"]["kinesthetic"] == 15 and res["n_scored"]["bayesian"] == 10
    g = res["grasps"][0]
    assert len(g["kinesthetic"]) == 3 and abs(sum(p for _, p in g["kinesthetic"]) - 1) < 1e-6
    code, out = run("predict", d / "model.pt", d / "train", "--only-unseen", "--json")
    assert code == 1 and "no grasp left" in out
    code, out = run("predict", d / "model.pt", d / "other")
    assert code == 0 and "bayesian" in out


def test_bundle_holds_only_tensors_and_plain_values(trained):
    d, _ = trained
    st = torch.load(d / "model.pt", weights_only=True)
    assert st["format"] == "haptic-model-bundle" and st["preset"] == "default"
    assert len(st["train_fingerprint"]) == 64 and len(st["train_grasp_ids"]) == 24
    assert st["base"]["tactile"]["classes"] == ["obj0", "obj1"]

    def plain(x):
        if isinstance(x, dict):
            return all(isinstance(k, str) and plain(v) for k, v in x.items())
        if isinstance(x, list | tuple):
            return all(plain(v) for v in x)
        return isinstance(x, str | int | float | bool | torch.Tensor) or x is None

    assert plain(st)


def test_bundle_of_another_version_is_refused(trained, tmp_path):
    d, _ = trained
    st = torch.load(d / "model.pt", weights_only=True)
    st["bundle_version"] = 99
    torch_save_sealed(st, tmp_path / "future.pt")
    code, out = run("predict", tmp_path / "future.pt", d / "other")
    assert code == 1 and "version 99" in out and "Traceback" not in out


class Evil:
    def __reduce__(self):
        return (print, ("pwned",))


def test_bundle_with_objects_is_not_unpickled(tmp_path):
    torch_save_sealed({"format": "haptic-model-bundle", "x": Evil()}, tmp_path / "evil.pt")
    with pytest.raises(ModelError, match="not a loadable"):
        load_bundle(tmp_path / "evil.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a zip")
    with pytest.raises(ModelError, match="not a loadable"):
        load_bundle(tmp_path / "junk.pt")
    with pytest.raises(ModelError, match="does not exist"):
        load_bundle(tmp_path / "absent.pt")


def test_unknown_objects_and_wrong_shapes(trained, tmp_path):
    d, _ = trained
    import shutil

    write_dataset(toy_arrays(2, 3, seed=2, prefix="alien"), tmp_path / "alien")
    code, out = run("predict", d / "model.pt", tmp_path / "alien", "--json")
    assert code == 0, out
    res = json.loads(out)
    assert res["unknown_objects"] == ["alien0", "alien1"] and res["n_unknown"] == 6
    assert all(not g["known"] and "kinesthetic" in g for g in res["grasps"])
    assert res["accuracy"]["kinesthetic"] is None  # nothing known to score
    known = sorted((d / "other").glob("*.h5"))[0]
    shutil.copy(known, tmp_path / "alien" / known.name)  # one grasp of a known object beside them
    res = json.loads(run("predict", d / "model.pt", tmp_path / "alien", "--json")[1])
    assert res["unknown_objects"] == ["alien0", "alien1"] and res["n_unknown"] == 6
    assert res["n_scored"]["kinesthetic"] == 1
    st = load_bundle(d / "model.pt")
    a = toy_arrays(3, 2, seed=4)
    a.tactile = np.zeros((len(a), 21, 28, 40), np.float32)
    with pytest.raises(ModelError, match="shape"):
        predict_dataset(st, a)


def test_train_error_cases(tmp_path):
    code, out = run("train", tmp_path / "absent", "-o", tmp_path / "m.pt")
    assert code == 1 and "does not exist" in out
    write_dataset(toy_arrays(2, 3, seed=0), tmp_path / "small")
    code, out = run("train", tmp_path / "small", "-o", tmp_path / "m.pt", "--train-per-class", "5")
    assert code == 1 and "too few grasps" in out
    write_dataset(toy_arrays(1, 3, seed=0), tmp_path / "one")
    code, out = run("train", tmp_path / "one", "-o", tmp_path / "m.pt")
    assert code == 1 and "at least two objects" in out
    code, out = run("train", tmp_path / "small", "-o", tmp_path / "no" / "such" / "m.pt")
    assert code == 1 and "cannot write" in out
    code, out = run("evaluate", tmp_path / "small", "--preset", "nope")
    assert code == 2


def test_predict_one_grasp_file_jsonl_and_model_info(trained):
    d, _ = trained
    one = sorted((d / "other").glob("*.h5"))[0]
    code, out = run("predict", d / "model.pt", one, "--jsonl")
    assert code == 0, out
    lines = [json.loads(x) for x in out.strip().splitlines()]
    assert len(lines) == 2 and lines[0]["known"] and len(lines[0]["kinesthetic"]) == 3
    assert lines[1]["n"] == 1
    code, out = run("predict", d / "model.pt", d / "other", "--jsonl")
    assert code == 0 and len(out.strip().splitlines()) == 15 + 1
    code, out = run("model", "info", d / "model.pt", "--json")
    assert code == 0, out
    card = json.loads(out)
    assert card["classes"]["kinesthetic"] == ["obj0", "obj1", "obj2"] and card["n_train"] == 24
    code, out = run("model", "info", d / "absent.pt")
    assert code == 1 and "lhf" in out


def test_recognition_record_and_a_failing_hook(trained, tmp_path):
    from rich.console import Console

    from haptic.acquisition.session import SessionSummary, _after_write
    from haptic.classify.recognise import Recogniser, describe, write_prediction
    from haptic.dataset.store import DatasetStore

    d, _ = trained
    store = DatasetStore(d / "other", create=False)
    path = store.grasp_paths()[0]
    g = store.read(path)
    rec = Recogniser(d / "model.pt")
    r = rec.recognise(g)
    assert r["known"] and len(r["kinesthetic"]) == 3 and r["label"] == g.label
    out = write_prediction(tmp_path, path, r)
    assert json.loads(out.read_text())["grasp_file"] == path.name
    g.label = "sponge"
    assert describe(rec.recognise(g)).startswith("object sponge is unknown to the model")
    s = SessionSummary("x", "sponge", 1)

    def boom(grasp, p):
        raise RuntimeError("disk on fire")

    _after_write(boom, g, path, s, Console(file=open(os.devnull, "w")))
    assert s.recognitions == [
        (path.name, "recognition failed (RuntimeError: disk on fire); the grasp is written")
    ]

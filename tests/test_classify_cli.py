"""haptic train / predict / evaluate through the CLI, and their error cases."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from _classify_toy import toy_arrays, write_dataset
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
    torch.save(st, tmp_path / "future.pt")
    code, out = run("predict", tmp_path / "future.pt", d / "other")
    assert code == 1 and "version 99" in out and "Traceback" not in out


class Evil:
    def __reduce__(self):
        return (print, ("pwned",))


def test_bundle_with_objects_is_not_unpickled(tmp_path):
    torch.save({"format": "haptic-model-bundle", "x": Evil()}, tmp_path / "evil.pt")
    with pytest.raises(ModelError, match="not a loadable"):
        load_bundle(tmp_path / "evil.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a zip")
    with pytest.raises(ModelError, match="not a loadable"):
        load_bundle(tmp_path / "junk.pt")
    with pytest.raises(ModelError, match="does not exist"):
        load_bundle(tmp_path / "absent.pt")


def test_unknown_objects_and_wrong_shapes(trained, tmp_path):
    d, _ = trained
    write_dataset(toy_arrays(2, 3, seed=2, prefix="alien"), tmp_path / "alien")
    code, out = run("predict", d / "model.pt", tmp_path / "alien")
    assert code == 1 and "not trained on" in out and "alien0" in out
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

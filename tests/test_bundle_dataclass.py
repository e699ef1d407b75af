"""The in-memory :class:`ModelBundle` against the on-disk dict: one layout, converted at the edge."""

from __future__ import annotations

import pytest
import torch
from _sealed import torch_save_sealed

from haptic.classify.bundle import BUNDLED_MODELS, ModelBundle, load_bundle, save_bundle
from haptic.errors import ModelError


@pytest.fixture(scope="module")
def shipped():
    return torch.load(BUNDLED_MODELS["lhf"], weights_only=True)


def test_load_gives_the_dataclass_and_saving_gives_the_same_dict_back(shipped, tmp_path):
    b = load_bundle(BUNDLED_MODELS["lhf"])
    assert isinstance(b, ModelBundle)
    assert b.classes == {m: c["classes"] for m, c in shipped["base"].items()}
    assert b.train_per_class == -1 and b.preset == "default"
    save_bundle(tmp_path / "again.pt", b)
    again = torch.load(tmp_path / "again.pt", weights_only=True)
    assert list(again) == list(shipped)  # same keys, same order, format and version included
    assert {k: v for k, v in again.items() if k not in ("base", "neural_base", "fusion")} == {
        k: v for k, v in shipped.items() if k not in ("base", "neural_base", "fusion")
    }
    # the tensors went through untouched
    for m, c in shipped["base"].items():
        for got, want in zip(again["base"][m]["nets"], c["nets"], strict=True):
            assert all(torch.equal(got[k], want[k]) for k in want)
    assert (
        b["train_fingerprint"] == shipped["train_fingerprint"] and b["format"] == shipped["format"]
    )
    with pytest.raises(KeyError):
        b["no_such_key"]


@pytest.mark.parametrize(
    "key, value",
    [("seed", "0"), ("train_per_class", True), ("dataset_fingerprint", 5), ("preset_config", [])],
)
def test_a_scalar_of_the_wrong_type_is_a_damaged_bundle(shipped, tmp_path, key, value):
    p = tmp_path / "bad.pt"
    torch_save_sealed({**shipped, key: value}, p)
    with pytest.raises(ModelError, match=f"damaged \\({key} is not"):
        load_bundle(p)

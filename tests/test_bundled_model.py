"""The bundled model ``lhf``: the shipped file is what its recipe card declares."""

from __future__ import annotations

import json

from haptic.classify.bundle import BUNDLED_MODELS, load_bundle, model_card, resolve_model
from haptic.classify.presets import get_preset


def test_shipped_model_matches_its_recipe():
    path = resolve_model("lhf")
    assert path == BUNDLED_MODELS["lhf"]
    assert path.stat().st_size < 8e6  # package data: a few MB at most
    recipe = json.loads(path.with_suffix(".json").read_text())
    st = load_bundle(path)
    assert st["preset"] == recipe["preset"] == "default"
    # trained with the preset as this haptic defines it, on every published grasp
    assert st["preset_config"] == get_preset(recipe["preset"]).to_dict()
    assert st["seed"] == recipe["seed"] and st["train_per_class"] == -1
    assert st["dataset_fingerprint"] == recipe["dataset_fingerprint"]
    assert st["train_fingerprint"] == recipe["dataset_fingerprint"]  # all grasps trained it
    assert len(st["train_grasp_ids"]) == recipe["n_grasps"]
    assert {m: c["classes"] for m, c in st["base"].items()} == recipe["classes"]
    assert sorted(st["fusion"]) == ["bayesian", "loglinear", "neural"]
    card = model_card(path, st)
    assert card["model"] == "lhf" and card["evaluated"] and card["recipe"]["commands"]

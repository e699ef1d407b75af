"""The grouped split: identical arrays and sessions never straddle training and test."""

from __future__ import annotations

import numpy as np
import pytest
from _classify_toy import toy_arrays

from haptic.classify.protocol import (
    SplitPlan,
    SplitSpec,
    _union_find_groups,
    grouped_split,
    leak_counts,
)
from haptic.errors import DatasetError


def copied(per_class=10):
    """4 objects; obj0's tactile arrays are 2 distinct ones, obj1's one only, obj2's grasps
    1-3 share a kinesthetic array with obj2's grasps 4-5 sharing a tactile one (a chain)."""
    a = toy_arrays(4, per_class, seed=3)
    r = lambda c, g: c * per_class + g  # noqa: E731
    for g in range(per_class):
        a.tactile[r(0, g)] = a.tactile[r(0, g % 2)]
        a.tactile[r(1, g)] = a.tactile[r(1, 0)]
    a.kinesthetic[r(2, 1)] = a.kinesthetic[r(2, 2)] = a.kinesthetic[r(2, 0)]
    a.tactile[r(2, 3)] = a.tactile[r(2, 2)]
    return a


def test_union_find_is_transitive():
    ids = _union_find_groups(
        [
            np.array(list("abcdef")),
            np.array(["x", "", "x", "y", "", "y"]),
            np.array(["", "s", "", "s", "", ""]),
        ]
    )
    assert ids[0] == ids[2] and ids[1] == ids[3] == ids[5] and ids[0] != ids[1]
    assert len(set(ids.tolist())) == 3


def test_grouped_split_leaks_nothing_and_names_single_group_objects():
    a = copied()
    plan = SplitPlan(a, SplitSpec("grouped", "content", 0.3))
    assert plan.groups_per_object()["obj0"] == 2 and plan.groups_per_object()["obj1"] == 1
    assert plan.groups_per_object()["obj2"] == 10 - 3  # grasps 0-3 are one group
    for seed in range(10):
        sp = plan.split(seed)
        assert sp.leaked == {"tactile": 0, "kinesthetic": 0}
        assert sp.train_only == ("obj1",)
        assert set(np.intersect1d(plan.group_ids[sp.train], plan.group_ids[sp.test])) == set()
        labels = a.labels
        assert "obj1" not in set(labels[sp.test])
        for c in ("obj0", "obj2", "obj3"):  # every testable object on both sides
            assert (labels[sp.test] == c).any() and (labels[sp.train] == c).any()
        assert (labels[sp.test] == "obj3").sum() == 3  # whole groups up to 30 %
    # the same seed draws the same split
    assert np.array_equal(plan.split(4).test, plan.split(4).test)


def test_paper_split_reports_its_leaks():
    a = copied()
    sp = SplitPlan(a, SplitSpec("paper", train_per_class=5)).split(0)
    assert sp.leaked["tactile"] >= 5 + 5  # obj1's 5 test grasps are copies, obj0's too
    assert sp.leaked["kinesthetic"] <= 3


def test_session_grouping():
    a = toy_arrays(2, 6, seed=1)
    a.sessions = np.array(["s1"] * 3 + ["s2"] * 3 + ["s3"] * 3 + ["s4"] * 3)
    plan = SplitPlan(a, SplitSpec("grouped", "session", 0.5))
    assert plan.groups_per_object() == {"obj0": 2, "obj1": 2}
    sp = plan.split(0)
    assert len(sp.test) == 6 and len(set(a.sessions[sp.test]) & set(a.sessions[sp.train])) == 0
    # unknown sessions ("") group nothing
    a.sessions = np.array([""] * 12)
    assert SplitPlan(a, SplitSpec("grouped", "session")).groups_per_object() == {
        "obj0": 6,
        "obj1": 6,
    }


def test_big_groups_take_turns_on_the_test_side():
    tested = set()
    for seed in range(12):
        tr, te, only = grouped_split(["a"] * 10, np.array([0] * 6 + [1] * 4), 0.3, seed=seed)
        assert len(te) in (4, 6) and len(tr) == 10 - len(te) and only == []
        tested.add(len(te))
    assert tested == {4, 6}


def test_leak_counts_and_bad_specs():
    h = {"tactile": np.array(["x", "x", "y", ""]), "kinesthetic": np.array(["a", "b", "c", "d"])}
    assert leak_counts(h, np.array([0]), np.array([1, 2, 3])) == {"tactile": 1, "kinesthetic": 0}
    with pytest.raises(DatasetError, match="split"):
        SplitSpec("random")
    with pytest.raises(DatasetError, match="group-by"):
        SplitSpec("grouped", "day")


def test_evaluate_grouped_reports_leaks_and_inner_split():
    from haptic.classify.evaluate import evaluate
    from haptic.classify.presets import NetworkSpec, Preset
    from haptic.classify.train import TrainConfig

    fast = TrainConfig(lr=1e-2, epochs=4, batch_size=8, optimizer="adamw")
    toy = Preset(
        "toy",
        NetworkSpec("tactile_cnn", "tactile_summary", fast, {"width_mult": 2}),
        NetworkSpec("kinesthetic_conv1d", "kinesthetic_angles_velocity", fast, {"width": 4}),
        TrainConfig(lr=1e-2, epochs=4, batch_size=8),
        val_fraction=0.0,
    )
    a = copied()
    ev = evaluate(a, toy, repeats=1, seed=0, split=SplitSpec("grouped", "content", 0.3))
    d = ev.to_dict()
    assert d["leaked"] == {
        "kinesthetic": 0,
        "neural_arm kinesthetic": 0,
        "neural_arm tactile": 0,
        "tactile": 0,
    }
    assert d["train_only"] == ["obj1"] and d["split"]["split"] == "grouped"
    assert d["split"]["groups_per_object"]["obj1"] == 1
    from haptic.classify.report import _title

    # a figure's title says that the train-only object was never tested
    k = len(ev.mean_confusion("tactile")[0])
    assert f"of {k} objects tested" in _title(ev, "tactile", ev.summary())
    ev = evaluate(a, toy, repeats=1, seed=0, train_per_class=5)  # the library default: paper
    assert f"({k} objects)" in _title(ev, "tactile", ev.summary())
    assert ev.leaked()["tactile"] > 0 and ev.split["split"] == "paper"


def test_nearest_network_keeps_its_memory_through_a_bundle_state():
    import torch

    from haptic.classify.train import ModalityClassifier, TrainConfig

    a = toy_arrays(3, 6, seed=5)
    rng = np.random.default_rng(0)
    a.tactile[:] = rng.uniform(0, 10, a.tactile.shape)
    for i, label in enumerate(
        a.labels
    ):  # the contact's size tells the objects apart, not its place
        c, (r, q) = int(label[-1]), rng.integers(0, 10, 2)
        a.tactile[i, :, r : r + 4 + 4 * c, q : q + 5 + 5 * c] += rng.uniform(100, 150)
    clf = ModalityClassifier(
        "tactile",
        "tactile_nearest",
        {"in_features": 117},
        "tactile_profiles",
        TrainConfig(lr=0.05, epochs=3, batch_size=8),
    )
    clf.fit(a.tactile, a.labels, seed=0)
    assert clf.nets[0].memory.shape == (18, 117) and torch.isfinite(clf.nets[0].log_tau).all()
    again = ModalityClassifier.from_state(clf.state())
    np.testing.assert_allclose(again.predict_proba(a.tactile), clf.predict_proba(a.tactile))
    assert (np.array(clf.classes)[clf.predict_proba(a.tactile).argmax(1)] == a.labels).mean() > 0.9


def test_train_per_class_reports_its_leaks(tmp_path):
    import json

    from _classify_toy import write_dataset
    from click.testing import CliRunner

    from haptic.cli import cli

    a = copied(per_class=6)
    write_dataset(a, tmp_path / "d")
    res = CliRunner().invoke(
        cli,
        [
            "train",
            str(tmp_path / "d"),
            "-o",
            str(tmp_path / "m.pt"),
            "--train-per-class",
            "3",
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    info = json.loads(res.output.strip().splitlines()[-1])
    # obj1: one tactile array for all 6 grasps, obj0: two; so at least 3 + 3 left-out copies
    assert info["leaked"]["tactile"] >= 6 and info["leaked"]["kinesthetic"] <= 3

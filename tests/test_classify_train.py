"""Networks, training and the evaluation protocol on small synthetic grasps."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from _classify_toy import toy_arrays

from haptic.classify import models
from haptic.classify.evaluate import evaluate
from haptic.classify.pipeline import fit_set
from haptic.classify.presets import DEFAULT, NetworkSpec, Preset
from haptic.classify.protocol import per_class_holdout, stratified_split
from haptic.classify.train import TrainConfig
from haptic.errors import DatasetError, ModelError

FAST = TrainConfig(lr=1e-2, epochs=12, batch_size=8, optimizer="adamw", schedule="onecycle")
TOY = Preset(
    name="toy",
    tactile=NetworkSpec("tactile_cnn", "tactile_summary", FAST, {"width_mult": 4}),
    kinesthetic=NetworkSpec(
        "kinesthetic_conv1d",
        "kinesthetic_angles_velocity",
        TrainConfig(
            lr=1e-2,
            epochs=40,
            batch_size=8,
            optimizer="adamw",
            schedule="onecycle",
            mirror=True,
            time_shift=1,
        ),
        {"width": 8},
    ),
    fusion=TrainConfig(lr=1e-2, epochs=30, batch_size=8),
    val_fraction=0.0,
)


def test_hard_sigmoid_is_keras():
    x = torch.tensor([-3.0, -2.5, 0.0, 1.0, 2.5, 4.0])
    np.testing.assert_allclose(models.hard_sigmoid(x), [0.0, 0.0, 0.5, 0.7, 1.0, 1.0])


def test_paper_networks_shapes_and_keras_initialisation():
    torch.manual_seed(0)
    t = models.TactileConvLSTM(5)
    assert t(torch.rand(2, 21, 28, 50)).shape == (2, 5)
    f = t.convlstm.filters
    assert torch.all(t.convlstm.conv_x.bias[f : 2 * f] == 1) and torch.all(
        t.convlstm.conv_x.bias[:f] == 0
    )
    w = t.convlstm.conv_h.weight.reshape(4 * f, -1)
    np.testing.assert_allclose((w @ w.T).detach(), np.eye(4 * f), atol=1e-5)  # orthogonal rows
    k = models.KinestheticLSTM(7, hidden1=30, hidden2=10)
    assert k(torch.rand(3, 4, 41)).shape == (3, 7)
    b = k.lstm1.bias_ih_l0
    assert (
        torch.all(b[30:60] == 1) and torch.all(b[:30] == 0) and torch.all(k.lstm1.bias_hh_l0 == 0)
    )
    assert models.FusionMLP(4)(torch.rand(2, 8)).shape == (2, 4)
    with pytest.raises(ModelError, match="unknown network"):
        models.build("nope", 3)


def test_adam_epsilon_is_keras():
    from haptic.classify.train import make_optimizer

    opt = make_optimizer(TrainConfig(), [torch.nn.Parameter(torch.zeros(1))])
    assert opt.defaults["eps"] == 1e-7


def test_split_keeps_a_grasp_on_one_side_for_both_modalities():
    a = toy_arrays(3, 6)
    # the same grasp (group) in two rows, one per modality
    a.groups[1] = a.groups[0]
    sp = stratified_split(a.labels, a.groups, 2, seed=4)
    tr, te = set(a.groups[sp.train]), set(a.groups[sp.test])
    assert not tr & te
    for c in ("obj0", "obj1", "obj2"):
        assert len({g for g in tr if g.startswith(c + "/")}) == 2
    again = stratified_split(a.labels[::-1], a.groups[::-1], 2, seed=4)  # row order is irrelevant
    assert set(a.groups[::-1][again.train]) == tr
    with pytest.raises(DatasetError, match="too few grasps"):
        stratified_split(a.labels, a.groups, 6, seed=0)
    m = per_class_holdout(a.labels, np.arange(len(a)), 0.2, np.random.default_rng(0))
    assert m.sum() == 3  # round(0.2 * 6) = 1 per object


def test_short_training_learns_a_separable_toy_problem():
    a = toy_arrays(4, 10, tactile_classes=3)
    sp = stratified_split(a.labels, a.groups, 6, seed=0)
    ts = fit_set(a, sp.train, TOY, seed=0)
    assert ts.base["kinesthetic"].classes == ["obj0", "obj1", "obj2", "obj3"]
    assert ts.base["tactile"].classes == ["obj0", "obj1", "obj2"]
    assert ts.bayesian.classes_ == ["obj0", "obj1", "obj2"]
    posts = ts.predict(a, sp.test)
    for name in ("tactile", "kinesthetic", "bayesian", "neural", "loglinear"):
        p = posts[name]
        assert np.allclose(p.proba.sum(1), 1.0)
        acc = (p.predicted() == a.labels[p.rows]).mean()
        assert acc >= 0.9, (name, acc)
    # fusion only over grasps with both modalities
    assert set(a.labels[posts["bayesian"].rows]) == {"obj0", "obj1", "obj2"}


def test_same_seed_same_figures(tmp_path):
    a = toy_arrays(3, 6)
    ev1 = evaluate(a, TOY, repeats=2, train_per_class=3, seed=5)
    ev2 = evaluate(a, TOY, repeats=2, train_per_class=3, seed=5)
    assert [r.seed for r in ev1.repetitions] == [5, 6]
    assert ev1.to_dict()["repetitions"][0]["results"] == ev2.to_dict()["repetitions"][0]["results"]
    s = ev1.summary()
    assert set(s) >= {"tactile", "kinesthetic", "neural", "bayesian", "loglinear"}
    lo, hi = s["tactile"]["ci95"]
    assert lo <= s["tactile"]["mean"] <= hi

    from haptic.classify.report import write_report

    paths = write_report(ev1, tmp_path / "rep")
    for k in ("confusion", "rates", "confusion_tactile", "confusion_bayesian"):
        assert open(paths[k], "rb").read(8) == b"\x89PNG\r\n\x1a\n"
        assert open(paths[f"{k}_pdf"], "rb").read(5) == b"%PDF-"
    doc = json.loads(open(paths["json"]).read())
    assert [r["seed"] for r in doc["repetitions"]] == [5, 6]
    assert doc["repetitions"][1]["results"]["bayesian"]["n"] == 9


def test_one_modality_evaluates_that_modality():
    a = toy_arrays(3, 6)
    a.has_tactile[:] = False
    a.tactile[:] = 0
    ev = evaluate(a, TOY, repeats=1, train_per_class=3, seed=0)
    assert ev.names() == ["kinesthetic"]


def test_default_preset_is_cheap_to_build():
    # the default networks are small: a guard against an accidental paper-sized default
    n = sum(
        p.numel()
        for p in models.build(
            DEFAULT.kinesthetic.arch, 36, **DEFAULT.kinesthetic.hparams
        ).parameters()
    )
    assert n < 100_000


def test_ensemble_in_one_module_gives_member_logits():
    torch.manual_seed(0)
    k = models.KinestheticConv1D(5, width=8, members=3)
    assert k(torch.rand(4, 8, 41)).shape == (4, 3, 5)
    t = models.TactileCNN(5, width_mult=4, members=2)
    assert t(torch.rand(4, 2, 14, 25)).shape == (4, 2, 5)
    assert models.TactileCNN(5, width_mult=4)(torch.rand(4, 2, 14, 25)).shape == (4, 5)

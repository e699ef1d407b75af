"""Scoring prefixes of the squeeze, the anytime curve and the stop-when-sure simulation."""

from __future__ import annotations

import numpy as np
import pytest
from _classify_toy import toy_arrays

from haptic.classify.anytime import (
    FRACTIONS,
    PrefixScorer,
    hold_pad,
    prefix_of,
    prefix_steps,
    steps_fraction,
)
from haptic.classify.stopping import PrefixTrace, simulate_stop
from haptic.errors import ModelError


def test_prefix_steps_and_fractions():
    assert [prefix_steps(f, 41) for f in (0.0, 0.1, 0.5, 1.0)] == [1, 5, 21, 41]
    assert [prefix_steps(f, 21) for f in (0.1, 0.5, 1.0)] == [3, 11, 21]
    assert all(steps_fraction(prefix_steps(f, 41), 41) == pytest.approx(f) for f in FRACTIONS)
    with pytest.raises(ModelError):
        prefix_steps(1.5, 41)


def test_hold_pad_repeats_the_last_step_per_row():
    x = np.arange(2 * 5 * 3, dtype=float).reshape(2, 5, 3)
    y = hold_pad(x, np.array([2, 5]))
    assert np.array_equal(y[0, :2], x[0, :2]) and np.all(y[0, 2:] == x[0, 1])
    assert np.array_equal(y[1], x[1])
    a = toy_arrays(2, 2)
    p = prefix_of(a, 0.5)
    assert np.array_equal(p.kinesthetic[:, :21], a.kinesthetic[:, :21])
    assert np.all(p.kinesthetic[:, 21:] == a.kinesthetic[:, 20:21])
    assert np.all(p.tactile[:, 11:] == a.tactile[:, 10:11])


@pytest.fixture(scope="module")
def lhf_scorer():
    return PrefixScorer.from_bundle("lhf")


def test_scorer_on_the_bundled_model_full_and_prefix(lhf_scorer):
    from haptic.classify.recognise import Recogniser

    a = toy_arrays(2, 1)
    kin, tac = a.kinesthetic[0], a.tactile[0]
    full = lhf_scorer.posterior(kin, tac)
    assert full.fraction == 1.0 and (full.kinesthetic_steps, full.tactile_frames) == (41, 21)
    assert set(full.posteriors) >= {"tactile", "kinesthetic", "bayesian"}
    # the whole squeeze scores as the Recogniser's prediction of the same grasp
    ts = Recogniser("lhf").ts
    posts = ts.predict(a, np.arange(1))
    for name in ("tactile", "kinesthetic", "bayesian"):
        got = full.posteriors[name]
        assert got.sum() == pytest.approx(1.0)
        want = dict(zip(posts[name].classes, posts[name].proba[0], strict=True))
        assert {c: got[i] for i, c in enumerate(full.classes) if c in want} == pytest.approx(want)
    half = lhf_scorer.posterior(kin[:21], tac[:11])
    assert half.fraction == pytest.approx(0.5) and half.tactile_frames == 11
    # a prefix is a different grasp to the model, not the full one again
    assert not np.allclose(half.posteriors["kinesthetic"], full.posteriors["kinesthetic"])
    only = lhf_scorer.posterior(kin[:5], None)
    assert set(only.posteriors) == {"kinesthetic"} and only.fraction == pytest.approx(0.1)
    assert only.top()[0] in lhf_scorer.classes


def test_scorer_refuses_bad_prefixes(lhf_scorer):
    with pytest.raises(ModelError, match="expected"):
        lhf_scorer.posterior(np.zeros((42, 4)), None)
    with pytest.raises(ModelError, match="expected"):
        lhf_scorer.posterior(None, np.zeros((3, 28, 49)))
    with pytest.raises(ModelError, match="both are None"):
        lhf_scorer.posterior(None, None)
    with pytest.raises(ModelError, match="not finite"):
        lhf_scorer.posterior(np.full((3, 4), np.nan), None)


def test_simulated_stop_counts():
    # grasp 0 sure and right at 0.2; grasp 1 sure and wrong at 0.1; grasp 2 never sure
    trace = PrefixTrace(
        [0.1, 0.2, 1.0],
        [[0.5, 0.95, 0.99], [0.92, 0.6, 0.7], [0.3, 0.4, 0.5]],
        [[False, True, True], [False, True, True], [False, False, True]],
    )
    r = simulate_stop(trace, 0.9)
    assert r.n == 3 and r.accuracy == pytest.approx(2 / 3) and r.full_accuracy == 1.0
    assert r.mean_fraction == pytest.approx((0.2 + 0.1 + 1.0) / 3)
    assert r.stopped_early == pytest.approx(2 / 3) and r.wrong_stops == pytest.approx(1 / 2)
    strict = simulate_stop(trace, 0.999)  # nobody is ever that sure: the full squeeze
    assert strict.mean_fraction == 1.0 and strict.accuracy == 1.0 and strict.wrong_stops == 0.0
    with pytest.raises(ModelError):
        simulate_stop(trace, 0.0)


def test_evaluation_curve_ends_at_the_full_squeeze_rates():
    import dataclasses

    import torch

    from haptic.classify.evaluate import evaluate
    from haptic.classify.presets import get_preset

    p = get_preset("default")

    def short(cfg, n):
        return dataclasses.replace(cfg, epochs=n, min_steps_per_class=0)

    p = dataclasses.replace(
        p,
        tactile=dataclasses.replace(p.tactile, config=short(p.tactile.config, 3)),
        kinesthetic=dataclasses.replace(p.kinesthetic, config=short(p.kinesthetic.config, 4)),
        fusion=short(p.fusion, 5),
    )
    torch.set_num_threads(1)
    ev = evaluate(toy_arrays(3, 6, seed=3), p, repeats=1, train_per_class=4, anytime=True)
    curve = ev.to_dict()["anytime"]
    assert [c["fraction"] for c in curve] == list(FRACTIONS)
    assert curve[-1]["seconds"] == pytest.approx(20.0)  # the default EP's squeeze window
    summary = ev.summary()
    for name in ("tactile", "kinesthetic", "bayesian"):
        assert curve[-1]["rates"][name] == pytest.approx(summary[name]["mean"]), name
    table = ev.to_dict()["stop_when_sure"]
    assert [s["threshold"] for s in table] == [0.5, 0.7, 0.8, 0.9, 0.95, 0.99]
    assert all(s["full_accuracy"] == pytest.approx(summary["bayesian"]["mean"]) for s in table)

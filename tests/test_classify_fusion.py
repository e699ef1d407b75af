"""Fusion arithmetic against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from haptic.classify.fusion import BayesianFusion, LogLinearFusion, NeuralFusion, common_classes
from haptic.errors import ModelError

ABC = ["a", "b", "c"]


def bayes(pa, pb, prior="uniform", y=None, ca=ABC, cb=ABC):
    f = BayesianFusion(prior=prior).fit(y=y, classes_a=ca, classes_b=cb)
    return f.predict_proba(np.array([pa], float), np.array([pb], float))[0]


def test_product_normalised():
    # 0.5*0.2 : 0.5*0.3 : 0*0.5 = 0.1 : 0.15 : 0
    np.testing.assert_allclose(bayes([0.5, 0.5, 0.0], [0.2, 0.3, 0.5]), [0.4, 0.6, 0.0])


def test_zero_probability_is_exactly_zero():
    p = bayes([0.0, 0.999, 0.001], [0.98, 0.01, 0.01])
    assert p[0] == 0.0
    # 0.999*0.01 : 0.001*0.01 -> 0.999 : 0.001
    np.testing.assert_allclose(p, [0.0, 0.999, 0.001], rtol=1e-12)


def test_total_conflict_falls_back_to_the_mean():
    p = bayes([1.0, 0.0, 0.0], [0.0, 0.25, 0.75])
    np.testing.assert_allclose(p, [0.5, 0.125, 0.375])


def test_tiny_probabilities_do_not_underflow():
    # the linear product 1e-200 * 1e-200 underflows to 0; the ratio 1 : 2 must survive
    p = bayes([1e-200, 2e-200, 0.0], [1e-200, 1e-200, 1.0])
    np.testing.assert_allclose(p, [1 / 3, 2 / 3, 0.0], rtol=1e-9)


def test_explicit_prior_divides():
    # 0.25/0.25 : 0.25/0.75 -> 1 : 1/3 -> 0.75 : 0.25
    p = bayes([0.5, 0.5], [0.5, 0.5], prior=[0.25, 0.75], ca=["a", "b"], cb=["a", "b"])
    np.testing.assert_allclose(p, [0.75, 0.25])


def test_frequency_prior():
    # prior 2/4, 1/4, 1/4; p = (0.4*0.4/0.5, 0.3*0.3/0.25, 0.3*0.3/0.25) = (0.32, 0.36, 0.36)
    p = bayes([0.4, 0.3, 0.3], [0.4, 0.3, 0.3], prior="frequency", y=["a", "a", "b", "c"])
    np.testing.assert_allclose(p, np.array([0.32, 0.36, 0.36]) / 1.04)


def test_zero_prior_class_is_never_the_answer():
    p = bayes([0.9, 0.1, 0.0], [0.9, 0.05, 0.05], prior=[0.0, 0.5, 0.5])
    assert p[0] == 0.0
    np.testing.assert_allclose(p, [0.0, 1.0, 0.0])


def test_fusion_over_common_classes_only():
    # a knows a,b,c; b knows b,c,d. Restricted: a -> (0.3, 0.2)/0.5 = (0.6, 0.4);
    # b -> (0.1, 0.3)/0.4 = (0.25, 0.75); product 0.15 : 0.30 -> 1/3 : 2/3
    f = BayesianFusion().fit(classes_a=["a", "b", "c"], classes_b=["b", "c", "d"])
    assert f.classes_ == ["b", "c"]
    p = f.predict_proba(np.array([[0.5, 0.3, 0.2]]), np.array([[0.1, 0.3, 0.6]]))
    np.testing.assert_allclose(p, [[1 / 3, 2 / 3]])
    assert f.predict(np.array([[0.5, 0.3, 0.2]]), np.array([[0.1, 0.3, 0.6]])).tolist() == ["c"]


def test_disjoint_classes_refused():
    with pytest.raises(ModelError, match="no class in common"):
        common_classes(["a", "b"], ["c", "d"])


def test_bad_shapes_refused():
    f = BayesianFusion().fit(classes_a=ABC, classes_b=ABC)
    with pytest.raises(ModelError, match="shape"):
        f.predict_proba(np.ones((2, 2)) / 2, np.ones((2, 3)) / 3)
    with pytest.raises(ModelError, match="same grasps"):
        f.predict_proba(np.ones((2, 3)) / 3, np.ones((1, 3)) / 3)
    with pytest.raises(ModelError, match="prior"):
        BayesianFusion(prior=[1.0, 2.0]).fit(classes_a=ABC, classes_b=ABC)


def test_loglinear_unit_weights_equal_the_uniform_bayesian():
    rng = np.random.default_rng(1)
    pa, pb = rng.dirichlet(np.ones(3), 5), rng.dirichlet(np.ones(3), 5)
    lg = LogLinearFusion()
    lg._setup(ABC, ABC)
    lg.weights_ = np.array([1.0, 1.0])
    b = BayesianFusion().fit(classes_a=ABC, classes_b=ABC)
    np.testing.assert_allclose(lg.predict_proba(pa, pb), b.predict_proba(pa, pb))
    lg.weights_ = np.array([2.0, 0.0])  # weight 0 ignores b even where it says 0
    pb[:, 0] = 0
    pb /= pb.sum(1, keepdims=True)
    np.testing.assert_allclose(lg.predict_proba(pa, pb), pa**2 / (pa**2).sum(1, keepdims=True))


def test_loglinear_learns_to_ignore_a_useless_modality():
    rng = np.random.default_rng(0)
    y = rng.integers(0, 3, 300)
    pa = np.full((300, 3), 0.15)
    pa[np.arange(300), y] = 0.7  # informative
    pb = rng.dirichlet(np.ones(3), 300)  # noise
    lg = LogLinearFusion().fit(pa, pb, np.array(ABC)[y], classes_a=ABC, classes_b=ABC)
    wa, wb = lg.weights_
    assert wa > 1.0 and wb < 0.2 * wa


def test_neural_fusion_learns_the_product_rule():
    rng = np.random.default_rng(0)
    y = rng.integers(0, 3, 240)
    pa = rng.dirichlet(np.ones(3), 240) * 0.4
    pa[np.arange(240), y] += 0.6
    pb = rng.dirichlet(np.ones(3), 240)
    from haptic.classify.train import TrainConfig

    nf = NeuralFusion(TrainConfig(lr=1e-2, epochs=40, batch_size=32), seed=0).fit(
        pa, pb, np.array(ABC)[y], classes_a=ABC, classes_b=ABC
    )
    p = nf.predict_proba(pa, pb)
    np.testing.assert_allclose(p.sum(1), 1.0)
    assert (p.argmax(1) == y).mean() > 0.95

"""Fusing the tactile and kinesthetic posteriors (scikit-learn-like: ``fit``, ``predict_proba``).

Every fuser is fitted with the two modalities' class lists; it fuses over the classes both
know (``classes_``, in the first modality's order). Each posterior is restricted to those
classes and renormalised, i.e. conditioned on the object being one both modalities know.

* :class:`BayesianFusion`: P(c | x1, x2) proportional to P(c | x1) P(c | x2) / P(c), the
  paper's MAP over the normalised product. Computed in log space with exact zeros: a class one
  modality rules out (probability 0) gets posterior exactly 0, and nothing else is perturbed.
* :class:`LogLinearFusion`: P(c | x1, x2) proportional to P(c | x1)^w1 P(c | x2)^w2, the
  weights fitted by likelihood on grasps the base models did not train on (w = 1, 1 is the
  Bayesian product with a uniform prior); it learns how far to trust each modality.
* :class:`NeuralFusion`: the paper's FusionMLP on the concatenated posteriors.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import ModelError


def common_classes(classes_a: Sequence[str], classes_b: Sequence[str]) -> list[str]:
    b = set(classes_b)
    out = [c for c in classes_a if c in b]
    if not out:
        raise ModelError(
            "the two modalities know no class in common, so they cannot be fused",
            hint=f"first knows {list(classes_a)[:5]}..., second {list(classes_b)[:5]}...",
        )
    return out


def _check_proba(p: np.ndarray, n_classes: int, what: str) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != n_classes:
        raise ModelError(f"{what}: posteriors have shape {p.shape}, expected (n, {n_classes})")
    if np.any(p < 0) or not np.all(np.isfinite(p)):
        raise ModelError(f"{what}: posteriors must be finite and non-negative")
    return p


def _restrict(p: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Columns ``idx`` renormalised; a row with no mass there becomes uniform (no information)."""
    q = p[:, idx]
    s = q.sum(1, keepdims=True)
    uniform = np.full_like(q, 1.0 / q.shape[1])
    return np.where(s > 0, q / np.where(s > 0, s, 1.0), uniform)


def _normalise_log(logp: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """exp-normalise rows of log-probabilities (may be -inf); rows that are all -inf (total
    conflict: every class ruled out by one modality or the other) take ``fallback``."""
    m = logp.max(1, keepdims=True)
    dead = ~np.isfinite(m[:, 0])
    with np.errstate(invalid="ignore"):
        e = np.exp(logp - np.where(dead[:, None], 0.0, m))
    e[dead] = 0.0
    s = e.sum(1, keepdims=True)
    out = e / np.where(s > 0, s, 1.0)
    out[dead] = fallback[dead]
    return out


def _log(p: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(p)


class _Fuser:
    classes_: list[str]

    def _setup(self, classes_a: Sequence[str], classes_b: Sequence[str]) -> None:
        self.classes_a_ = [str(c) for c in classes_a]
        self.classes_b_ = [str(c) for c in classes_b]
        self.classes_ = common_classes(self.classes_a_, self.classes_b_)
        self.idx_a_ = np.array([self.classes_a_.index(c) for c in self.classes_])
        self.idx_b_ = np.array([self.classes_b_.index(c) for c in self.classes_])

    def _inputs(self, proba_a, proba_b) -> tuple[np.ndarray, np.ndarray]:
        if not hasattr(self, "classes_"):
            raise ModelError(f"{type(self).__name__} is not fitted")
        pa = _check_proba(proba_a, len(self.classes_a_), "first modality")
        pb = _check_proba(proba_b, len(self.classes_b_), "second modality")
        if len(pa) != len(pb):
            raise ModelError(f"{len(pa)} and {len(pb)} grasps: the same grasps are needed in both")
        return _restrict(pa, self.idx_a_), _restrict(pb, self.idx_b_)

    def predict(self, proba_a, proba_b) -> np.ndarray:
        """The fused MAP class names."""
        p = self.predict_proba(proba_a, proba_b)
        return np.array(self.classes_, dtype=str)[p.argmax(1)]

    def predict_proba(self, proba_a, proba_b) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class BayesianFusion(_Fuser):
    """P(c | x1, x2) = P(c | x1) P(c | x2) / P(c), normalised over the common classes.

    ``prior``: "uniform", "frequency" (class frequencies of the labels given to ``fit``), or an
    explicit sequence of probabilities over the common classes. A class with prior 0 cannot be
    the answer. When every class is ruled out (each has probability 0 in one modality) the
    product carries no answer; the result is then the mean of the two restricted posteriors,
    so a distribution always comes back.
    """

    def __init__(self, prior: str | Sequence[float] = "uniform") -> None:
        self.prior = prior

    def fit(
        self,
        proba_a=None,
        proba_b=None,
        y: Sequence[str] | None = None,
        *,
        classes_a: Sequence[str],
        classes_b: Sequence[str],
    ) -> BayesianFusion:
        self._setup(classes_a, classes_b)
        k = len(self.classes_)
        if isinstance(self.prior, str):
            if self.prior == "uniform":
                prior = np.full(k, 1.0 / k)
            elif self.prior == "frequency":
                if y is None:
                    raise ModelError(
                        "BayesianFusion(prior='frequency') needs the training labels y"
                    )
                ys = np.asarray(y, dtype=str)
                prior = np.array([(ys == c).sum() for c in self.classes_], dtype=np.float64)
                if prior.sum() == 0:
                    raise ModelError("no training label is one of the classes both modalities know")
                prior = prior / prior.sum()
            else:
                raise ModelError(
                    f"unknown prior {self.prior!r}", hint="uniform, frequency or a list"
                )
        else:
            prior = np.asarray(self.prior, dtype=np.float64)
            if prior.shape != (k,) or np.any(prior < 0) or prior.sum() <= 0:
                raise ModelError(f"prior must be {k} non-negative numbers, one per common class")
            prior = prior / prior.sum()
        self.prior_ = prior
        return self

    def predict_proba(self, proba_a, proba_b) -> np.ndarray:
        pa, pb = self._inputs(proba_a, proba_b)
        logp = _log(pa) + _log(pb) - np.where(self.prior_ > 0, _log(self.prior_), 0.0)
        logp[:, self.prior_ == 0] = -np.inf
        return _normalise_log(logp, (pa + pb) / 2)


class LogLinearFusion(_Fuser):
    """P(c | x1, x2) proportional to P(c | x1)^w1 P(c | x2)^w2 with w fitted by likelihood.

    Fit it on posteriors of grasps the base models did not train on (their training-set
    posteriors are overconfident). ``eps`` floors the probabilities in the fitting objective
    only, so that one confident mistake does not make the likelihood infinite; prediction is
    exact (a 0 in a modality with positive weight gives 0)."""

    def __init__(self, eps: float = 1e-6, max_weight: float = 10.0) -> None:
        self.eps = eps
        self.max_weight = max_weight

    def fit(
        self,
        proba_a,
        proba_b,
        y: Sequence[str],
        *,
        classes_a: Sequence[str],
        classes_b: Sequence[str],
    ) -> LogLinearFusion:
        from scipy.optimize import minimize

        self._setup(classes_a, classes_b)
        pa, pb = self._inputs(proba_a, proba_b)
        ys = np.asarray(y, dtype=str)
        keep = np.isin(ys, self.classes_)
        if not keep.any():
            raise ModelError("LogLinearFusion.fit: no grasp of a class both modalities know")
        target = np.array([self.classes_.index(c) for c in ys[keep]])
        la = np.log(np.maximum(pa[keep], self.eps))
        lb = np.log(np.maximum(pb[keep], self.eps))
        rows = np.arange(len(target))

        def nll(w: np.ndarray) -> tuple[float, np.ndarray]:
            z = w[0] * la + w[1] * lb
            m = z.max(1, keepdims=True)
            e = np.exp(z - m)
            s = e.sum(1, keepdims=True)
            q = e / s
            loss = -(z[rows, target] - m[:, 0] - np.log(s[:, 0])).mean()
            grad = np.array(
                [
                    -(la[rows, target] - (q * la).sum(1)).mean(),
                    -(lb[rows, target] - (q * lb).sum(1)).mean(),
                ]
            )
            return float(loss), grad

        res = minimize(
            nll,
            np.array([1.0, 1.0]),
            jac=True,
            method="L-BFGS-B",
            bounds=[(0.0, self.max_weight)] * 2,
        )
        self.weights_ = np.asarray(res.x, dtype=np.float64)
        return self

    def predict_proba(self, proba_a, proba_b) -> np.ndarray:
        pa, pb = self._inputs(proba_a, proba_b)
        logp = np.zeros_like(pa)
        for w, p in zip(self.weights_, (pa, pb), strict=True):
            if w > 0:  # weight 0 ignores the modality (and keeps 0 * log 0 out)
                logp = logp + w * _log(p)
        return _normalise_log(logp, (pa + pb) / 2)


class NeuralFusion(_Fuser):
    """The paper's neural fusion: FusionMLP(2N -> 64 -> 64 -> N) on the two posteriors."""

    def __init__(
        self, config=None, hidden: int = 64, val_fraction: float = 0.0, seed: int = 0
    ) -> None:
        self.config = config
        self.hidden = hidden
        self.val_fraction = val_fraction
        self.seed = seed

    def fit(
        self,
        proba_a,
        proba_b,
        y: Sequence[str],
        *,
        classes_a: Sequence[str],
        classes_b: Sequence[str],
        val_mask: np.ndarray | None = None,
        progress=None,
        stage: str = "fusion network",
    ) -> NeuralFusion:
        import torch

        from .models import FusionMLP
        from .train import TrainConfig, fit_network

        self._setup(classes_a, classes_b)
        pa, pb = self._inputs(proba_a, proba_b)
        ys = np.asarray(y, dtype=str)
        keep = np.isin(ys, self.classes_)
        if not keep.any():
            raise ModelError("NeuralFusion.fit: no grasp of a class both modalities know")
        x = torch.tensor(np.concatenate([pa, pb], 1)[keep], dtype=torch.float32)
        t = torch.tensor([self.classes_.index(c) for c in ys[keep]])
        vm = np.zeros(len(x), bool) if val_mask is None else np.asarray(val_mask, bool)[keep]
        cfg = self.config or TrainConfig(lr=1e-4, epochs=200, batch_size=16)
        torch.manual_seed(self.seed)
        self.net_ = FusionMLP(len(self.classes_), self.hidden)
        fit_network(
            self.net_,
            x[~vm],
            t[~vm],
            cfg,
            seed=self.seed,
            x_val=x[vm],
            y_val=t[vm],
            progress=progress,
            stage=stage,
        )
        return self

    def predict_proba(self, proba_a, proba_b) -> np.ndarray:
        import torch

        pa, pb = self._inputs(proba_a, proba_b)
        self.net_.eval()
        with torch.no_grad():
            x = torch.tensor(np.concatenate([pa, pb], 1), dtype=torch.float32)
            p = self.net_(x).softmax(1).double().numpy()
        return p / p.sum(1, keepdims=True)

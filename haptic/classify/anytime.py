"""Scoring a prefix of the squeeze: the first k of the 41 kinesthetic steps, the first j of
the 21 tactile frames, with any trained set or model bundle.

A prefix is scored as the grasp that holds its last recorded step for the rest of the
window (the steps after it repeat it): that is what the fingers do when the squeeze stops,
it keeps every network's input shape, and the same cut serves training (random-prefix
augmentation, :func:`hold_pad`) and prediction, so a model trained on prefixes sees at test
time what it saw in training. The fusers then fuse the per-prefix posteriors as they fuse
full ones (the Bayesian product of the two modalities' posteriors at that prefix).

Step ``i`` of ``n`` lies at fraction ``i / (n - 1)`` of the squeeze window, so a fraction
``f`` of the window holds the first ``floor(f (n - 1)) + 1`` steps (:func:`prefix_steps`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace

import numpy as np

from ..dataset.arrays import GraspArrays
from ..errors import ModelError
from ..grasp import KINESTHETIC_SHAPE, TACTILE_SHAPE
from .pipeline import TrainedSet

#: the fractions of the squeeze the anytime curve is measured at
FRACTIONS = tuple(round(0.1 * i, 1) for i in range(1, 11))


def prefix_steps(fraction: float, steps: int) -> int:
    """How many of ``steps`` resampled steps lie within ``fraction`` of the window."""
    if not 0.0 <= fraction <= 1.0:
        raise ModelError(f"a squeeze fraction is between 0 and 1, got {fraction}")
    return int(math.floor(fraction * (steps - 1) + 1e-9)) + 1


def steps_fraction(k: int, steps: int) -> float:
    """The share of the window the first ``k`` of ``steps`` steps cover."""
    return (k - 1) / (steps - 1)


def hold_pad(raw: np.ndarray, k: int | np.ndarray) -> np.ndarray:
    """``raw`` (n, steps, ...) with each row's steps from its ``k`` on replaced by its
    step ``k - 1`` (``k`` one number or one per row)."""
    raw = np.asarray(raw)
    steps = raw.shape[1]
    kk = np.broadcast_to(np.asarray(k), (raw.shape[0],))
    idx = np.minimum(np.arange(steps)[None, :], kk[:, None] - 1)  # (n, steps)
    return np.take_along_axis(raw, idx.reshape(*idx.shape, *([1] * (raw.ndim - 2))), 1)


def prefix_of(arrays: GraspArrays, fraction: float) -> GraspArrays:
    """The arrays as they stood at ``fraction`` of the squeeze (every row cut the same)."""
    k = prefix_steps(fraction, arrays.kinesthetic.shape[1])
    j = prefix_steps(fraction, arrays.tactile.shape[1])
    return replace(
        arrays, kinesthetic=hold_pad(arrays.kinesthetic, k), tactile=hold_pad(arrays.tactile, j)
    )


@dataclass
class PrefixPosterior:
    """What a trained set says about one grasp's prefix."""

    classes: list[str]  #: every object any classifier knows, sorted
    fraction: float  #: the share of the squeeze window the given data reach
    #: classifier name (tactile, kinesthetic, bayesian, and neural/loglinear where the model
    #: has them) -> probabilities over ``classes`` (0 for an object it does not know)
    posteriors: dict[str, np.ndarray] = field(default_factory=dict)
    kinesthetic_steps: int = 0  #: of 41; 0 when none were given
    tactile_frames: int = 0  #: of 21; 0 when none were given

    def fused(self) -> np.ndarray:
        """The posterior to act on: the Bayesian fusion where both modalities were given,
        else the one modality's."""
        for name in ("bayesian", "kinesthetic", "tactile"):
            if name in self.posteriors:
                return self.posteriors[name]
        raise ModelError("no classifier applies to this prefix")

    def top(self, name: str | None = None) -> tuple[str, float]:
        p = self.fused() if name is None else self.posteriors[name]
        i = int(np.argmax(p))
        return self.classes[i], float(p[i])

    def to_dict(self) -> dict:
        return {
            "fraction": self.fraction,
            "kinesthetic_steps": self.kinesthetic_steps,
            "tactile_frames": self.tactile_frames,
            "posteriors": {
                n: {c: float(v) for c, v in zip(self.classes, p, strict=True)}
                for n, p in self.posteriors.items()
            },
        }


def _checked(x, shape: tuple[int, ...], what: str) -> np.ndarray | None:
    if x is None:
        return None
    a = np.asarray(x, dtype=np.float32)
    if a.ndim != len(shape) or tuple(a.shape[1:]) != shape[1:] or not 1 <= a.shape[0] <= shape[0]:
        raise ModelError(
            f"{what}: a prefix has shape {tuple(a.shape)}, expected (k, "
            f"{', '.join(map(str, shape[1:]))}) with 1 <= k <= {shape[0]}",
            hint=f"pass the first steps of the resampled {what} array",
        )
    if not np.all(np.isfinite(a)):
        raise ModelError(f"{what}: the prefix holds values that are not finite")
    return a


class PrefixScorer:
    """A trained set that scores prefixes of one grasp. ``PrefixScorer.from_bundle('lhf')``
    or a bundle path, as :class:`~haptic.classify.recognise.Recogniser` takes."""

    def __init__(self, trained: TrainedSet) -> None:
        self.trained = trained
        names = set()
        for clf in trained.base.values():
            names |= set(clf.classes)
        self.classes: list[str] = sorted(names)
        self._index = {c: i for i, c in enumerate(self.classes)}

    @classmethod
    def from_bundle(cls, model: str | os.PathLike) -> PrefixScorer:
        from .bundle import load_bundle, resolve_model, trained_set_from_state

        return cls(trained_set_from_state(load_bundle(resolve_model(model))))

    def posterior(
        self, kinesthetic: np.ndarray | None, tactile: np.ndarray | None
    ) -> PrefixPosterior:
        """``kinesthetic``: the first k of the 41 steps, (k, 4) degrees; ``tactile``: the
        first j of the 21 frames, (j, 28, 50) raw units; either may be None."""
        kin = _checked(kinesthetic, KINESTHETIC_SHAPE, "kinesthetic")
        tac = _checked(tactile, TACTILE_SHAPE, "tactile")
        if kin is None and tac is None:
            raise ModelError("a prefix needs kinesthetic or tactile data (both are None)")
        k = 0 if kin is None else len(kin)
        j = 0 if tac is None else len(tac)
        full_k = np.zeros((1, *KINESTHETIC_SHAPE), np.float32)
        full_t = np.zeros((1, *TACTILE_SHAPE), np.float32)
        if kin is not None:
            full_k = hold_pad(np.concatenate([kin, np.zeros_like(full_k[0, k:])])[None], k)
        if tac is not None:
            full_t = hold_pad(np.concatenate([tac, np.zeros_like(full_t[0, j:])])[None], j)
        one = np.ones(1, bool)
        a = GraspArrays(
            grasp_ids=np.array(["prefix"]),
            labels=np.array([""]),
            kinesthetic=full_k,
            has_kinesthetic=one if kin is not None else ~one,
            tactile=full_t,
            has_tactile=one if tac is not None else ~one,
            sources=np.array(["real"]),
            groups=np.array(["prefix"]),
            fingerprint="",
        )
        posts = {}
        for name, post in self.trained.predict(a, np.arange(1)).items():
            if len(post.rows):
                p = np.zeros(len(self.classes))
                p[[self._index[c] for c in post.classes]] = post.proba[0]
                posts[name] = p
        if not posts:
            raise ModelError(
                "the model has no classifier for the modality given "
                f"(it knows {', '.join(self.trained.base)})"
            )
        fr = max(
            steps_fraction(k, KINESTHETIC_SHAPE[0]) if k else 0.0,
            steps_fraction(j, TACTILE_SHAPE[0]) if j else 0.0,
        )
        return PrefixPosterior(self.classes, fr, posts, k, j)


# --- the anytime curve of an evaluation ------------------------------------------------------


def subset(arrays: GraspArrays, rows: np.ndarray) -> GraspArrays:
    """The given rows only (a copy), for scoring prefixes of the test grasps alone."""
    rows = np.asarray(rows)
    return replace(
        arrays,
        grasp_ids=arrays.grasp_ids[rows],
        labels=arrays.labels[rows],
        kinesthetic=arrays.kinesthetic[rows],
        has_kinesthetic=arrays.has_kinesthetic[rows],
        tactile=arrays.tactile[rows],
        has_tactile=arrays.has_tactile[rows],
        sources=arrays.sources[rows],
        groups=arrays.groups[rows],
        sessions=None if arrays.sessions is None else arrays.sessions[rows],
    )


def prefix_traces(ts: TrainedSet, arrays: GraspArrays, rows: np.ndarray, fractions=FRACTIONS):
    """Per classifier, a :class:`~.stopping.PrefixTrace` of the ``rows`` whose object it
    knows, scored at each of ``fractions`` of the squeeze."""
    from .stopping import PrefixTrace

    sub = subset(arrays, rows)
    per: dict[str, list] = {}
    for f in fractions:
        for name, post in ts.predict(prefix_of(sub, f)).items():
            per.setdefault(name, []).append(post)
    out = {}
    for name, posts in per.items():
        truth = sub.labels[posts[0].rows]
        keep = np.isin(truth, posts[0].classes)
        if keep.any():
            proba = np.stack([p.proba[keep] for p in posts])
            out[name] = PrefixTrace.from_posteriors(fractions, proba, posts[0].classes, truth[keep])
    return out


def curve(per_repetition: list[dict], window_s: float | None = None) -> list[dict]:
    """``[{"fraction", "seconds", "rates": {classifier: mean rate}}]`` from each repetition's
    traces; ``seconds`` into the squeeze window of ``window_s`` (default: the rig's default
    EP, ramp_s + hold_s)."""
    if window_s is None:
        from ..config import EpConfig

        ep = EpConfig()
        window_s = ep.ramp_s + ep.hold_s
    reps = [r for r in per_repetition if r]
    if not reps:
        return []
    fractions = next(iter(reps[0].values())).fractions
    names = [n for n in reps[0] if all(n in r for r in reps)]
    rates = {n: np.mean([r[n].correct.mean(0) for r in reps], 0) for n in names}
    return [
        {
            "fraction": float(f),
            "seconds": float(f * window_s),
            "rates": {n: float(rates[n][i]) for n in names},
        }
        for i, f in enumerate(fractions)
    ]

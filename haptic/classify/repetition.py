"""One repetition of an evaluation: a split, a :func:`fit_set`, the test rates.

Its own module because both the serial loop (:mod:`.evaluate`) and the workers of
:mod:`.parallel` run it, and neither of those may import the other.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..dataset.arrays import GraspArrays
from .pipeline import Posteriors, fit_set
from .presets import Preset
from .protocol import SplitPlan
from .train import Progress


@dataclass(frozen=True)
class RunOptions:
    """What a repetition does besides training the Bayesian arm and scoring the test grasps."""

    #: also score growing prefixes of the test grasps (the anytime curve, stop-when-sure)
    anytime: bool = False
    #: train the neural arm (neural and log-linear fusion) as the paper does; under the
    #: grouped split it cannot be trained leak-free and the neural fusion stays near chance
    neural_arm: bool = True


@dataclass
class ClassifierResult:
    classes: list[str]
    accuracy: float
    n: int
    confusion: np.ndarray  #: (k, k) counts, rows true, columns predicted

    def recall(self) -> dict[str, float]:
        tot = self.confusion.sum(1)
        return {
            c: float(self.confusion[i, i] / tot[i]) if tot[i] else math.nan
            for i, c in enumerate(self.classes)
        }


@dataclass
class Repetition:
    seed: int
    seconds: float
    results: dict[str, ClassifierResult]
    #: modality (and "neural_arm <modality>") -> test grasps with an identical array in training
    leaked: dict[str, int] = field(default_factory=dict)
    train_only: tuple = ()  #: objects with a single group (grouped split): never tested
    #: classifier -> its answers on growing prefixes of the test grasps (``anytime``)
    anytime: dict = field(default_factory=dict)


def score(post: Posteriors, labels: np.ndarray) -> ClassifierResult | None:
    """Accuracy and confusion over the rows whose true object the classifier knows."""
    truth = labels[post.rows]
    keep = np.isin(truth, post.classes)
    if not keep.any():
        return None
    pred = post.predicted()[keep]
    truth = truth[keep]
    index = {c: i for i, c in enumerate(post.classes)}
    conf = np.zeros((len(post.classes), len(post.classes)), dtype=np.int64)
    np.add.at(conf, ([index[t] for t in truth], [index[p] for p in pred]), 1)
    return ClassifierResult(
        list(post.classes), float((pred == truth).mean()), int(keep.sum()), conf
    )


def run_repetition(
    arrays: GraspArrays,
    preset: Preset,
    plan: SplitPlan,
    seed: int,
    progress: Progress | None = None,
    options: RunOptions | None = None,
) -> Repetition:
    """One repetition: the split ``plan`` draws with ``seed``, everything ``preset`` trains, the
    test rates. A pure function of its arguments (top level, picklable), so that a process pool
    or a Ray cluster runs exactly what the serial loop runs."""
    options = options or RunOptions()
    t0 = time.perf_counter()
    sp = plan.split(seed)
    inner = plan.group_ids if plan.spec.kind == "grouped" else None
    ts = fit_set(
        arrays, sp.train, preset, seed, progress, group_ids=inner, neural_arm=options.neural_arm
    )
    posts = ts.predict(arrays, sp.test)
    results = {}
    for name, post in posts.items():
        res = score(post, arrays.labels)
        if res is not None:
            results[name] = res
    # kinesthetic over the fused objects only: how much of the fusion's gain is tactile
    if "bayesian" in posts and "kinesthetic" in posts:
        kp = posts["kinesthetic"]
        fused = set(posts["bayesian"].rows.tolist())
        sel = np.array([row in fused for row in kp.rows])
        common = posts["bayesian"].classes
        if sel.any():
            sub = Posteriors(kp.rows[sel], kp.classes, kp.proba[sel])
            res = score(sub, arrays.labels)
            if res is not None and set(common) <= set(kp.classes):
                results["kinesthetic_fused_objects"] = res
    leaked = dict(sp.leaked)
    leaked.update({f"neural_arm {m}": n for m, n in ts.inner_leaked.items()})
    traces = {}
    if options.anytime:
        from .anytime import prefix_traces

        traces = prefix_traces(ts, arrays, sp.test)
    return Repetition(seed, time.perf_counter() - t0, results, leaked, sp.train_only, traces)

"""Repeated stratified evaluation: per repetition a split, a :func:`fit_set`, the test rates."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..dataset.arrays import GraspArrays
from .pipeline import CLASSIFIERS, Posteriors, fit_set
from .presets import Preset
from .protocol import SplitPlan, SplitSpec, repetition_seeds
from .train import Progress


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


@dataclass
class Evaluation:
    preset: str
    train_per_class: int
    seed: int
    fingerprint: str
    repetitions: list[Repetition] = field(default_factory=list)
    split: dict = field(default_factory=dict)  #: SplitSpec.to_dict() plus the plan's counts

    def leaked(self) -> dict[str, int]:
        """Per modality, the most test grasps any repetition had with a copy in training."""
        keys = sorted({k for r in self.repetitions for k in r.leaked})
        return {k: max(r.leaked.get(k, 0) for r in self.repetitions) for k in keys}

    def train_only(self) -> list[str]:
        return sorted({c for r in self.repetitions for c in r.train_only})

    def rates(self, name: str) -> np.ndarray:
        return np.array([r.results[name].accuracy for r in self.repetitions if name in r.results])

    def names(self) -> list[str]:
        seen = {n for r in self.repetitions for n in r.results}
        return [n for n in (*CLASSIFIERS, *sorted(seen - set(CLASSIFIERS))) if n in seen]

    def summary(self) -> dict[str, dict]:
        from scipy import stats

        out = {}
        for name in self.names():
            x = self.rates(name)
            mean = float(x.mean())
            std = float(x.std(ddof=1)) if len(x) > 1 else 0.0
            half = (
                float(stats.t.ppf(0.975, len(x) - 1) * std / math.sqrt(len(x)))
                if len(x) > 1
                else math.nan
            )
            first = next(r.results[name] for r in self.repetitions if name in r.results)
            out[name] = {
                "mean": mean,
                "std": std,
                "ci95": [mean - half, mean + half],
                "n_repetitions": len(x),
                "n_classes": int((first.confusion.sum(1) > 0).sum()),
                "n_test_per_repetition": first.n,
                "recall": self.mean_recall(name),
            }
        return out

    def mean_confusion(self, name: str) -> tuple[list[str], np.ndarray]:
        """Row-normalised confusion averaged over repetitions (the paper's Fig. 5)."""
        res = [r.results[name] for r in self.repetitions if name in r.results]
        mats = [c.confusion / np.maximum(c.confusion.sum(1, keepdims=True), 1) for c in res]
        return res[0].classes, np.mean(mats, 0)

    def mean_recall(self, name: str) -> dict[str, float]:
        """Per true object with test grasps, the mean share of them recognised."""
        classes, m = self.mean_confusion(name)
        res = [r.results[name] for r in self.repetitions if name in r.results]
        present = np.sum([c.confusion.sum(1) for c in res], 0) > 0
        return {c: float(m[i, i]) for i, c in enumerate(classes) if present[i]}

    def anytime_curve(self, window_s: float | None = None) -> list[dict]:
        """Per squeeze fraction, each classifier's mean rate over the repetitions."""
        from .anytime import curve

        return curve([r.anytime for r in self.repetitions], window_s)

    def stop_tradeoff(self, name: str = "bayesian") -> list[dict]:
        """Stop-when-sure simulated on every repetition's test grasps, per threshold."""
        from .stopping import PrefixTrace, tradeoff

        traces = [r.anytime[name] for r in self.repetitions if name in r.anytime]
        if not traces:
            return []
        return [s.to_dict() for s in tradeoff(PrefixTrace.concat(traces))]

    def to_dict(self) -> dict:
        anytime = (
            {"anytime": self.anytime_curve(), "stop_when_sure": self.stop_tradeoff()}
            if any(r.anytime for r in self.repetitions)
            else {}
        )
        return {
            **anytime,
            "preset": self.preset,
            "train_per_class": self.train_per_class,
            "seed": self.seed,
            "dataset_fingerprint": self.fingerprint,
            "summary": self.summary(),
            "split": self.split,
            "leaked": self.leaked(),
            "train_only": self.train_only(),
            "repetitions": [
                {
                    "seed": r.seed,
                    "seconds": r.seconds,
                    "leaked": r.leaked,
                    "accuracy": {n: v.accuracy for n, v in r.results.items()},
                    "results": {
                        n: {
                            "classes": v.classes,
                            "n": v.n,
                            "accuracy": v.accuracy,
                            "confusion": v.confusion.astype(int).tolist(),
                        }
                        for n, v in r.results.items()
                    },
                }
                for r in self.repetitions
            ],
        }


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
    anytime: bool = False,
) -> Repetition:
    """One repetition: the split ``plan`` draws with ``seed``, everything ``preset`` trains, the
    test rates. A pure function of its arguments (top level, picklable), so that a process pool
    or a Ray cluster runs exactly what the serial loop runs."""
    t0 = time.perf_counter()
    sp = plan.split(seed)
    inner = plan.group_ids if plan.spec.kind == "grouped" else None
    ts = fit_set(arrays, sp.train, preset, seed, progress, group_ids=inner)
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
    if anytime:
        from .anytime import prefix_traces

        traces = prefix_traces(ts, arrays, sp.test)
    return Repetition(seed, time.perf_counter() - t0, results, leaked, sp.train_only, traces)


def evaluate(
    arrays: GraspArrays,
    preset: Preset,
    *,
    repeats: int = 20,
    train_per_class: int = 15,
    seed: int = 0,
    progress: Progress | None = None,
    on_repetition: Callable[[int, Repetition], None] | None = None,
    split: SplitSpec | None = None,
    jobs: int = 1,
    backend: str = "local",
    address: str | None = None,
    threads: int | None = None,
    device: str | None = None,
    anytime: bool = False,
) -> Evaluation:
    """``split`` None: the paper's protocol with ``train_per_class`` (the CLI's default is the
    grouped split, see protocol.py). ``jobs`` > 1 or ``backend="ray"`` run the repetitions in
    parallel (see :mod:`.parallel`); they come back in seed order whatever order they finish in."""
    spec = split or SplitSpec("paper", train_per_class=train_per_class)
    plan = SplitPlan(arrays, spec)
    ev = Evaluation(
        preset.name,
        train_per_class,
        seed,
        arrays.fingerprint,
        split={
            **spec.to_dict(),
            "groups_per_object": plan.groups_per_object(),
            "grasps_with_session": plan.sessions_known,
        },
    )
    seeds = repetition_seeds(seed, repeats)
    if jobs > 1 or backend != "local":
        from .parallel import run_parallel

        ev.repetitions.extend(
            run_parallel(
                arrays,
                preset,
                plan,
                seeds,
                jobs=jobs,
                backend=backend,
                address=address,
                threads=threads,
                device=device,
                progress=progress,
                on_repetition=on_repetition,
                anytime=anytime,
            )
        )
        return ev
    from .parallel import rep_label

    for r, s in enumerate(seeds):

        def labelled(stage: str, done: int, total: int, _r: int = r) -> None:
            progress(rep_label(_r, repeats, stage), done, total)

        rep = run_repetition(arrays, preset, plan, s, labelled if progress else None, anytime)
        ev.repetitions.append(rep)
        if on_repetition is not None:
            on_repetition(r, rep)
    return ev

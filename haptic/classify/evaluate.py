"""Repeated stratified evaluation: per repetition a split, a :func:`fit_set`, the test rates."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..dataset.arrays import GraspArrays
from .pipeline import CLASSIFIERS
from .presets import Preset
from .protocol import SplitPlan, SplitSpec, repetition_seeds
from .repetition import (  # noqa: F401 (also importable from here, as before)
    ClassifierResult,
    Repetition,
    RunOptions,
    run_repetition,
    score,
)
from .train import Progress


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
    options: RunOptions | None = None,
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
                options=options,
            )
        )
        return ev
    from .parallel import rep_label

    for r, s in enumerate(seeds):

        def labelled(stage: str, done: int, total: int, _r: int = r) -> None:
            progress(rep_label(_r, repeats, stage), done, total)

        rep = run_repetition(arrays, preset, plan, s, labelled if progress else None, options)
        ev.repetitions.append(rep)
        if on_repetition is not None:
            on_repetition(r, rep)
    return ev

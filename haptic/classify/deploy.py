"""``haptic train`` and ``haptic predict`` as library calls (the commands only print)."""

from __future__ import annotations

import numpy as np

from ..dataset.arrays import GraspArrays
from ..errors import DatasetError, ModelError
from .bundle import ModelBundle, bundle_state, trained_set_from_state, training_fingerprint
from .pipeline import FUSERS, MODALITIES, check_modalities, fit_set, present_modalities
from .presets import Preset
from .protocol import stratified_split
from .train import Progress

#: classifiers whose accuracy ``predict`` always reports (None where it does not apply)
REPORTED = ("tactile", "kinesthetic", "bayesian", "neural", "loglinear")


def train_bundle(
    arrays: GraspArrays,
    preset: Preset,
    *,
    train_per_class: int | None,
    seed: int,
    progress: Progress | None = None,
) -> ModelBundle:
    """Train on the dataset (or ``train_per_class`` grasps per object, drawn with ``seed``)."""
    if len(arrays) == 0:
        raise DatasetError("the dataset holds no grasp")
    if train_per_class is None:
        rows = np.arange(len(arrays))
    else:
        rows = stratified_split(
            arrays.labels, arrays.groups, train_per_class, seed, min_test=0
        ).train
    ts = fit_set(arrays, rows, preset, seed, progress)
    return bundle_state(
        ts,
        preset_config=preset.to_dict(),
        seed=seed,
        train_per_class=train_per_class,
        dataset_fingerprint=arrays.fingerprint,
        train_fingerprint=training_fingerprint(arrays, rows),
        train_grasp_ids=arrays.grasp_ids[rows],
    )


def predict_dataset(
    bundle: ModelBundle, arrays: GraspArrays, *, top: int = 3, only_unseen: bool = False
) -> dict:
    """Per grasp the top classes of every classifier; accuracies where the grasps are labelled."""
    ts = trained_set_from_state(bundle)
    check_modalities(ts, arrays)
    known_objects = set().union(*(clf.classes for clf in ts.base.values()))
    trained_ids = set(bundle.train_grasp_ids)
    seen = np.array([g in trained_ids for g in arrays.grasp_ids.tolist()], dtype=bool)
    rows = np.flatnonzero(~seen) if only_unseen else np.arange(len(arrays))
    if len(rows) == 0:
        raise DatasetError(
            "no grasp left to predict: every grasp of the dataset trained the model",
            hint="predict on other grasps, or drop --only-unseen",
        )
    posts = ts.predict(arrays, rows)
    per_grasp: dict[int, dict] = {
        int(r): {
            "grasp_id": str(arrays.grasp_ids[r]),
            "label": str(arrays.labels[r]),
            "trained_on": bool(seen[r]),
            "known": str(arrays.labels[r]) in known_objects,
        }
        for r in rows
    }
    accuracy: dict[str, float | None] = {k: None for k in REPORTED}
    n_scored: dict[str, int] = {k: 0 for k in REPORTED}
    for name, post in posts.items():
        if len(post.rows) == 0:
            continue
        order = np.argsort(-post.proba, axis=1, kind="stable")[:, :top]
        pred = post.predicted()
        for i, r in enumerate(post.rows):
            per_grasp[int(r)][name] = [[post.classes[j], float(post.proba[i, j])] for j in order[i]]
        truth = arrays.labels[post.rows]
        known = np.isin(truth, post.classes)
        if known.any():
            accuracy[name] = float((pred[known] == truth[known]).mean())
            n_scored[name] = int(known.sum())
    return {
        "n": int(len(rows)),
        "n_trained_on": int(seen[rows].sum()),
        "accuracy": accuracy,
        "n_scored": n_scored,
        "unknown_objects": sorted({str(arrays.labels[r]) for r in rows} - known_objects),
        "n_unknown": int(sum(1 for r in rows if not per_grasp[int(r)]["known"])),
        "modalities": present_modalities(arrays, rows),
        "model": {
            "preset": bundle.preset,
            "haptic_version": bundle.haptic_version,
            "train_fingerprint": bundle.train_fingerprint,
            "classes": {m: c.classes for m, c in ts.base.items()},
        },
        "grasps": [per_grasp[int(r)] for r in rows],
    }


__all__ = ["train_bundle", "predict_dataset", "REPORTED", "FUSERS", "MODALITIES", "ModelError"]

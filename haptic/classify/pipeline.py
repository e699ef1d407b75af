"""Everything one training run produces: both networks, the neural arm, the three fusers.

The same code serves one repetition of ``haptic evaluate`` and ``haptic train`` (whose bundle
is a :class:`TrainedSet`'s state), so a bundle predicts exactly as the evaluation measured.

The Bayesian arm trains the tactile and kinesthetic networks on all training grasps and fuses
them by :class:`BayesianFusion`. The neural arm (as in the paper) trains its own two networks on
part of the training grasps and the fusion network on their posteriors for the rest;
:class:`LogLinearFusion` is fitted on those same held-out posteriors and fuses the neural arm's
networks.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..dataset.arrays import GraspArrays
from ..errors import DatasetError, ModelError
from .fusion import BayesianFusion, LogLinearFusion, NeuralFusion
from .presets import NetworkSpec, Preset
from .protocol import grouped_split, leak_counts, per_class_holdout, stratified_split
from .train import ModalityClassifier, Progress

MODALITIES = ("tactile", "kinesthetic")
FUSERS = ("bayesian", "neural", "loglinear")
#: every classifier's name, in report order
CLASSIFIERS = ("tactile", "kinesthetic", "neural", "bayesian", "loglinear")


def modality_rows(arrays: GraspArrays, modality: str) -> np.ndarray:
    return arrays.has_tactile if modality == "tactile" else arrays.has_kinesthetic


def modality_raw(arrays: GraspArrays, modality: str) -> np.ndarray:
    return arrays.tactile if modality == "tactile" else arrays.kinesthetic


@dataclass
class TrainedSet:
    preset: str
    base: dict[str, ModalityClassifier] = field(default_factory=dict)  #: Bayesian arm
    neural_base: dict[str, ModalityClassifier] = field(default_factory=dict)  #: neural arm
    bayesian: BayesianFusion | None = None
    neural: NeuralFusion | None = None
    loglinear: LogLinearFusion | None = None
    #: the neural arm's inner split: per modality, fusion-training grasps whose array also
    #: trained the arm's base networks
    inner_leaked: dict[str, int] = field(default_factory=dict)

    @property
    def classes(self) -> dict[str, list[str]]:
        out = {m: c.classes for m, c in self.base.items()}
        if self.bayesian is not None:
            out["fusion"] = list(self.bayesian.classes_)
        return out

    def predict(self, arrays: GraspArrays, rows: np.ndarray | None = None) -> dict[str, Posteriors]:
        """Per classifier, the posteriors of the rows it applies to (rows holding its modality/ies)."""
        rows = np.arange(len(arrays)) if rows is None else np.asarray(rows)
        out: dict[str, Posteriors] = {}
        for m, clf in self.base.items():
            r = rows[modality_rows(arrays, m)[rows]]
            out[m] = Posteriors(r, clf.classes, _proba(clf, arrays, m, r))
        if len(self.base) == 2:
            both = rows[arrays.has_tactile[rows] & arrays.has_kinesthetic[rows]]
            pt = _proba(self.base["tactile"], arrays, "tactile", both)
            pk = _proba(self.base["kinesthetic"], arrays, "kinesthetic", both)
            out["bayesian"] = Posteriors(
                both, self.bayesian.classes_, self.bayesian.predict_proba(pt, pk)
            )
            if self.neural_base:
                nt = _proba(self.neural_base["tactile"], arrays, "tactile", both)
                nk = _proba(self.neural_base["kinesthetic"], arrays, "kinesthetic", both)
                out["neural"] = Posteriors(
                    both, self.neural.classes_, self.neural.predict_proba(nt, nk)
                )
                out["loglinear"] = Posteriors(
                    both, self.loglinear.classes_, self.loglinear.predict_proba(nt, nk)
                )
        return out


@dataclass
class Posteriors:
    rows: np.ndarray  #: row indices into the arrays
    classes: list[str]
    proba: np.ndarray  #: (len(rows), len(classes))

    def predicted(self) -> np.ndarray:
        return (
            np.array(self.classes, dtype=str)[self.proba.argmax(1)]
            if len(self.rows)
            else np.zeros(0, dtype=str)
        )


def _proba(
    clf: ModalityClassifier, arrays: GraspArrays, modality: str, rows: np.ndarray
) -> np.ndarray:
    if len(rows) == 0:
        return np.zeros((0, len(clf.classes)))
    return clf.predict_proba(modality_raw(arrays, modality)[rows])


def present_modalities(arrays: GraspArrays, rows: np.ndarray | None = None) -> list[str]:
    rows = np.arange(len(arrays)) if rows is None else rows
    return [m for m in MODALITIES if modality_rows(arrays, m)[rows].any()]


def _fit_modality(
    spec: NetworkSpec,
    modality: str,
    arrays: GraspArrays,
    rows: np.ndarray,
    preset: Preset,
    seed: int,
    progress: Progress | None,
    stage: str,
) -> ModalityClassifier:
    r = rows[modality_rows(arrays, modality)[rows]]
    labels = arrays.labels[r]
    val = per_class_holdout(arrays.labels, r, preset.val_fraction, np.random.default_rng(seed + 1))
    clf = ModalityClassifier(modality, spec.arch, spec.hparams, spec.transform, spec.config)
    return clf.fit(
        modality_raw(arrays, modality)[r],
        labels,
        seed=seed,
        val_mask=val,
        progress=progress,
        stage=stage,
    )


def fit_set(
    arrays: GraspArrays,
    train_rows: np.ndarray,
    preset: Preset,
    seed: int,
    progress: Progress | None = None,
    group_ids: np.ndarray | None = None,
    neural_arm: bool = True,
) -> TrainedSet:
    """Train everything ``preset`` trains, on ``train_rows`` only.

    ``group_ids`` (per row of ``arrays``, from a grouped split): the neural arm's inner split
    keeps those groups whole too, so the fusion network learns from posteriors of grasps its
    base networks never saw a copy of. None: the paper's inner split by grasp."""
    train_rows = np.asarray(train_rows)
    mods = present_modalities(arrays, train_rows)
    if not mods:
        raise DatasetError("no training grasp holds tactile or kinesthetic data")
    out = TrainedSet(preset.name)
    for k, m in enumerate(mods):
        spec = getattr(preset, m)
        out.base[m] = _fit_modality(
            spec, m, arrays, train_rows, preset, seed * 100 + k, progress, f"{m} network"
        )
    if len(mods) < 2:
        return out
    t, k = out.base["tactile"], out.base["kinesthetic"]
    out.bayesian = BayesianFusion(prior=preset.prior).fit(
        y=arrays.labels[train_rows], classes_a=t.classes, classes_b=k.classes
    )
    if not neural_arm:
        return out

    # neural arm: base networks on part of the training grasps, fusion on the rest
    sub_labels = arrays.labels[train_rows]
    n_per = _grasps_per_class(sub_labels, arrays.groups[train_rows])
    if group_ids is None:
        n_fusion = max(1, int(round(preset.fusion_fraction * n_per)))
        if n_per - n_fusion < 1:
            return out  # too few grasps for a neural arm (one per object)
        inner = stratified_split(sub_labels, arrays.groups[train_rows], n_per - n_fusion, seed + 2)
        base_rows, fusion_rows = train_rows[inner.train], train_rows[inner.test]
    else:
        tr, te, _ = grouped_split(
            sub_labels, np.asarray(group_ids)[train_rows], preset.fusion_fraction, seed + 2
        )
        both_te = te[arrays.has_tactile[train_rows[te]] & arrays.has_kinesthetic[train_rows[te]]]
        if len(both_te) == 0:
            return out
        base_rows, fusion_rows = train_rows[tr], train_rows[te]
    sub = np.concatenate([base_rows, fusion_rows])
    hashes = {m: content_hashes_rows(arrays, m, sub) for m in MODALITIES}
    out.inner_leaked = leak_counts(
        hashes, np.arange(len(base_rows)), np.arange(len(base_rows), len(sub))
    )
    for j, m in enumerate(MODALITIES):
        spec = getattr(preset, m)
        if preset.neural_arm_ensemble is not None:
            spec = replace(spec, config=replace(spec.config, ensemble=preset.neural_arm_ensemble))
        if preset.neural_arm_min_steps is not None:
            spec = replace(
                spec, config=replace(spec.config, min_steps_per_class=preset.neural_arm_min_steps)
            )
        out.neural_base[m] = _fit_modality(
            spec,
            m,
            arrays,
            base_rows,
            preset,
            seed * 100 + 10 + j,
            progress,
            f"{m} network, neural arm",
        )
    both = fusion_rows[arrays.has_tactile[fusion_rows] & arrays.has_kinesthetic[fusion_rows]]
    nt, nk = out.neural_base["tactile"], out.neural_base["kinesthetic"]
    pt = _proba(nt, arrays, "tactile", both)
    pk = _proba(nk, arrays, "kinesthetic", both)
    y = arrays.labels[both]
    val = per_class_holdout(
        arrays.labels, both, preset.val_fraction, np.random.default_rng(seed + 3)
    )
    out.neural = NeuralFusion(preset.fusion, hidden=preset.fusion_hidden, seed=seed + 4).fit(
        pt, pk, y, classes_a=nt.classes, classes_b=nk.classes, val_mask=val, progress=progress
    )
    out.loglinear = LogLinearFusion().fit(pt, pk, y, classes_a=nt.classes, classes_b=nk.classes)
    return out


def content_hashes_rows(arrays: GraspArrays, modality: str, rows: np.ndarray) -> np.ndarray:
    """:func:`content_hashes` of the given rows only (the inner split needs a few hundred)."""
    import hashlib

    has = modality_rows(arrays, modality)
    raw = modality_raw(arrays, modality)
    return np.array(
        [
            hashlib.sha256(np.ascontiguousarray(raw[i], dtype="<f4").tobytes()).hexdigest()
            if has[i]
            else ""
            for i in rows
        ],
        dtype=str,
    )


def _grasps_per_class(labels: np.ndarray, groups: np.ndarray) -> int:
    counts = [len(np.unique(groups[labels == c])) for c in np.unique(labels)]
    return int(min(counts))


def check_modalities(ts: TrainedSet, arrays: GraspArrays) -> None:
    """A dataset a bundle can be applied to at all: it holds a modality the bundle knows.
    (Objects the bundle does not know are predicted and reported as unknown.)"""
    mods = present_modalities(arrays)
    if not [m for m in mods if m in ts.base]:
        raise ModelError(
            f"the dataset holds {', '.join(mods) or 'no'} data, the model knows only "
            f"{', '.join(ts.base)}"
        )


def check_compatible(ts: TrainedSet, arrays: GraspArrays) -> None:
    """A dataset a bundle can be applied to: its objects are ones the bundle knows."""
    known = set()
    for clf in ts.base.values():
        known |= set(clf.classes)
    mods = present_modalities(arrays)
    usable = [m for m in mods if m in ts.base]
    if not usable:
        raise ModelError(
            f"the dataset holds {', '.join(mods) or 'no'} data, the model knows only "
            f"{', '.join(ts.base)}"
        )
    unknown = sorted(set(arrays.labels.tolist()) - known - {""})
    if unknown:
        raise ModelError(
            f"the dataset has {len(unknown)} object(s) the model was not trained on: "
            f"{', '.join(unknown[:6])}",
            hint="train on a dataset with these objects, or predict on known ones",
        )

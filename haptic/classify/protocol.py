"""The evaluation protocol: repeated stratified random splits, the same grasp in both modalities.

A split is drawn per object over *grasps* (the dataset's ``groups``: "object/grasp number" for
imported data), never per modality, so a grasp that has both a tactile and a kinesthetic
record is on the same side of the split for both networks and for the fusion.
Repetition ``r`` of ``evaluate --seed S`` uses seed ``S + r``: running ``--seed S+r --repeats 1``
reproduces that one repetition.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import DatasetError


@dataclass(frozen=True)
class Split:
    seed: int
    train: np.ndarray  #: row indices (sorted)
    test: np.ndarray  #: row indices (sorted)


def repetition_seeds(seed: int, repeats: int) -> list[int]:
    return [int(seed) + r for r in range(int(repeats))]


def stratified_split(labels: Sequence[str], groups: Sequence[str], train_per_class: int,
                     seed: int, *, min_test: int = 1) -> Split:
    """``train_per_class`` grasps of every object for training, the rest for test."""
    labels = np.asarray(labels, dtype=str)
    groups = np.asarray(groups, dtype=str)
    if train_per_class < 1:
        raise DatasetError(f"train-per-class must be at least 1, got {train_per_class}")
    rng = np.random.default_rng(seed)
    train_groups: list[str] = []
    short = []
    for label in sorted(set(labels.tolist())):
        g = np.unique(groups[labels == label])  # sorted: the draw depends on the seed only
        if len(g) < train_per_class + min_test:
            short.append(f"{label} ({len(g)})")
            continue
        train_groups.extend(rng.permutation(g)[:train_per_class].tolist())
    if short:
        raise DatasetError(
            f"{len(short)} object(s) have too few grasps for {train_per_class} training grasps "
            f"and {min_test} test grasp(s): {', '.join(short[:6])}",
            hint="lower --train-per-class")
    is_train = np.isin(groups, train_groups)
    return Split(seed, np.flatnonzero(is_train), np.flatnonzero(~is_train))


def per_class_holdout(labels: Sequence[str], rows: np.ndarray, n_or_fraction: float,
                      rng: np.random.Generator) -> np.ndarray:
    """A boolean mask over ``rows`` that holds out, per object, ``n_or_fraction`` of its rows
    (a count if >= 1, else a fraction, rounded, never all of them and at least one when the
    fraction is positive and the object has two rows or more)."""
    labels = np.asarray(labels, dtype=str)[rows]
    mask = np.zeros(len(rows), bool)
    if n_or_fraction <= 0:
        return mask
    for label in sorted(set(labels.tolist())):
        idx = np.flatnonzero(labels == label)
        k = int(n_or_fraction) if n_or_fraction >= 1 else int(round(n_or_fraction * len(idx)))
        k = min(max(k, 1), len(idx) - 1)
        if k > 0:
            mask[rng.permutation(idx)[:k]] = True
    return mask

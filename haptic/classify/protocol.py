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


def stratified_split(
    labels: Sequence[str],
    groups: Sequence[str],
    train_per_class: int,
    seed: int,
    *,
    min_test: int = 1,
) -> Split:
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
            hint="lower --train-per-class",
        )
    is_train = np.isin(groups, train_groups)
    return Split(seed, np.flatnonzero(is_train), np.flatnonzero(~is_train))


def per_class_holdout(
    labels: Sequence[str], rows: np.ndarray, n_or_fraction: float, rng: np.random.Generator
) -> np.ndarray:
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


# --- leak-proof splits ---------------------------------------------------------------------
#
# The published tactile grasps hold 56 distinct arrays among 1200 (docs/results.md): a random
# split by grasp puts a bit-identical copy of nearly every tactile test grasp in training, and
# the rate then measures memory. The grouped split keeps every array, and every recording
# session, on one side.

MODALITIES = ("tactile", "kinesthetic")
SPLITS = ("grouped", "paper")
GROUP_BY = ("content+session", "content", "session")
#: a careful researcher's default: no test grasp may have a copy in training
DEFAULT_SPLIT = "grouped"
DEFAULT_GROUP_BY = "content+session"
#: per object, the share of its grasps held out (whole groups, up to this share)
DEFAULT_TEST_SHARE = 0.3


def content_hashes(arrays, modality: str) -> np.ndarray:
    """Per row the SHA-256 of the modality's array bytes ("" where the row lacks it)."""
    import hashlib

    has = arrays.has_tactile if modality == "tactile" else arrays.has_kinesthetic
    raw = arrays.tactile if modality == "tactile" else arrays.kinesthetic
    out = np.full(len(arrays), "", dtype=object)
    for i in np.flatnonzero(has):
        out[i] = hashlib.sha256(np.ascontiguousarray(raw[i], dtype="<f4").tobytes()).hexdigest()
    return out.astype(str)


def leak_counts(
    hashes: dict[str, np.ndarray], train: np.ndarray, test: np.ndarray
) -> dict[str, int]:
    """Per modality, how many test rows have a bit-identical array among the training rows."""
    out = {}
    for m, h in hashes.items():
        seen = {x for x in h[np.asarray(train, int)].tolist() if x}
        out[m] = int(sum(1 for x in h[np.asarray(test, int)].tolist() if x and x in seen))
    return out


def _union_find_groups(keys: list[np.ndarray]) -> np.ndarray:
    """Rows sharing any non-empty key in any column are one group (transitively)."""
    n = len(keys[0]) if keys else 0
    parent = np.arange(n)

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for col in keys:
        first: dict[str, int] = {}
        for i, k in enumerate(col.tolist()):
            if not k:
                continue
            j = first.setdefault(k, i)
            if j != i:
                a, b = find(i), find(j)
                if a != b:
                    parent[max(a, b)] = min(a, b)
    roots = np.array([find(i) for i in range(n)])
    _, ids = np.unique(roots, return_inverse=True)
    return ids


@dataclass(frozen=True)
class SplitSpec:
    """How ``evaluate`` (and the neural arm inside it) splits grasps."""

    kind: str = DEFAULT_SPLIT  #: "grouped" or "paper"
    group_by: str = DEFAULT_GROUP_BY
    test_share: float = DEFAULT_TEST_SHARE  #: grouped only
    train_per_class: int = 15  #: paper only

    def __post_init__(self) -> None:
        if self.kind not in SPLITS:
            raise DatasetError(
                f"unknown split {self.kind!r}", hint=f"use one of: {', '.join(SPLITS)}"
            )
        if self.group_by not in GROUP_BY:
            raise DatasetError(
                f"unknown --group-by {self.group_by!r}", hint=f"use one of: {', '.join(GROUP_BY)}"
            )
        if not 0 < self.test_share < 1:
            raise DatasetError(f"test share must be between 0 and 1, got {self.test_share}")

    def to_dict(self) -> dict:
        d = {"split": self.kind}
        if self.kind == "grouped":
            d.update(group_by=self.group_by, test_share=self.test_share)
        else:
            d.update(train_per_class=self.train_per_class)
        return d


@dataclass(frozen=True)
class PlannedSplit(Split):
    leaked: dict = None  #: modality -> test rows with an identical array in training
    train_only: tuple = ()  #: objects with a single group: trained on, never tested
    n_groups: int = 0


class SplitPlan:
    """Hashes and groups computed once per dataset; :meth:`split` draws one repetition."""

    def __init__(self, arrays, spec: SplitSpec) -> None:
        self.spec = spec
        self.labels = np.asarray(arrays.labels, dtype=str)
        self.grasp_groups = np.asarray(arrays.groups, dtype=str)
        self.hashes = {m: content_hashes(arrays, m) for m in MODALITIES}
        sessions = getattr(arrays, "sessions", None)
        self.sessions = (
            np.full(len(arrays), "", dtype=str)
            if sessions is None
            else np.asarray(sessions, dtype=str)
        )
        keys = [self.grasp_groups]  # one physical grasp is always one group
        if spec.group_by in ("content", "content+session"):
            keys += [self.hashes[m] for m in MODALITIES]
        if spec.group_by in ("session", "content+session"):
            keys.append(self.sessions)
        self.group_ids = _union_find_groups(keys)

    @property
    def sessions_known(self) -> int:
        return int((self.sessions != "").sum())

    def split(self, seed: int) -> PlannedSplit:
        if self.spec.kind == "paper":
            sp = stratified_split(self.labels, self.grasp_groups, self.spec.train_per_class, seed)
            return PlannedSplit(
                sp.seed,
                sp.train,
                sp.test,
                leak_counts(self.hashes, sp.train, sp.test),
                (),
                len(np.unique(self.grasp_groups)),
            )
        train, test, train_only = grouped_split(
            self.labels, self.group_ids, self.spec.test_share, seed
        )
        return PlannedSplit(
            seed,
            train,
            test,
            leak_counts(self.hashes, train, test),
            tuple(train_only),
            int(self.group_ids.max()) + 1 if len(self.group_ids) else 0,
        )

    def groups_per_object(self) -> dict[str, int]:
        return {
            c: int(len(np.unique(self.group_ids[self.labels == c])))
            for c in sorted(set(self.labels.tolist()))
        }


def grouped_split(
    labels: Sequence[str],
    group_ids: np.ndarray,
    test_share: float,
    seed: int,
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Per object, whole groups to the test side: the first group drawn, then more while the
    test grasps stay within ``test_share`` of the object's grasps, never all of them; the
    training rows, test rows and train-only objects."""
    labels = np.asarray(labels, dtype=str)
    group_ids = np.asarray(group_ids)
    rng = np.random.default_rng(seed)
    is_test = np.zeros(len(labels), bool)
    assigned: set[int] = set()
    train_only = []
    for label in sorted(set(labels.tolist())):
        rows = labels == label
        gs = [g for g in np.unique(group_ids[rows]).tolist() if g not in assigned]
        if len(gs) < 2:
            train_only.append(label)
            assigned.update(gs)
            continue
        sizes = {g: int((group_ids[rows] == g).sum()) for g in gs}
        budget = test_share * int(rows.sum())
        order = rng.permutation(gs).tolist()
        # the first group drawn is always held out, whatever its size: over the repetitions
        # every group (every distinct array) gets its turn, where "the smallest group that
        # fits" would test the same one each time
        chosen, n_test = [order[0]], sizes[order[0]]
        for g in order[1:]:
            if len(chosen) == len(gs) - 1:
                break
            if n_test + sizes[g] <= budget:
                chosen.append(g)
                n_test += sizes[g]
        assigned.update(gs)
        is_test |= np.isin(group_ids, chosen)
    return np.flatnonzero(~is_test), np.flatnonzero(is_test), train_only

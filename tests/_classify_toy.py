"""Small synthetic grasps for the classifier tests: separable by construction."""

from __future__ import annotations

import uuid as _uuid

import numpy as np

from haptic.dataset.arrays import GraspArrays, fingerprint_of, row_hashes


def toy_arrays(
    n_classes: int = 3,
    per_class: int = 8,
    *,
    seed: int = 0,
    tactile_classes: int | None = None,
    prefix: str = "obj",
) -> GraspArrays:
    """Kinesthetic ramps with a class-specific slope and tactile blobs at a class-specific place;
    the first ``tactile_classes`` objects (default all) also have tactile data."""
    rng = np.random.default_rng(seed)
    tactile_classes = n_classes if tactile_classes is None else tactile_classes
    n = n_classes * per_class
    kin = np.zeros((n, 41, 4), np.float32)
    tac = np.zeros((n, 21, 28, 50), np.float32)
    has_t = np.zeros(n, bool)
    labels, groups = [], []
    t = np.linspace(0, 1, 41)[:, None]
    for c in range(n_classes):
        for g in range(per_class):
            i = c * per_class + g
            kin[i] = 10 + (20 + 25 * c) * t + rng.normal(0, 1.0, (41, 4))
            if c < tactile_classes:
                r, q = 4 + 7 * (c % 3), 5 + 12 * (c // 3)
                tac[i, :, r : r + 5, q : q + 8] = rng.uniform(120, 200)
                tac[i] += rng.uniform(0, 10, (21, 28, 50))
                has_t[i] = True
            labels.append(f"{prefix}{c}")
            groups.append(f"{prefix}{c}/{g + 1}")
    ids = np.array([str(_uuid.UUID(int=int(rng.integers(1 << 62)) + k)) for k in range(n)])
    a = GraspArrays(
        grasp_ids=ids,
        labels=np.array(labels),
        kinesthetic=kin,
        has_kinesthetic=np.ones(n, bool),
        tactile=tac,
        has_tactile=has_t,
        sources=np.array(["virtual"] * n),
        groups=np.array(groups),
        fingerprint="",
    )
    a.fingerprint = fingerprint_of(row_hashes(a))
    return a


def write_dataset(a: GraspArrays, path) -> None:
    """The arrays as a dataset directory, through the dataset layer's own writer."""
    from haptic.dataset.store import DatasetStore
    from haptic.grasp import Grasp

    store = DatasetStore(path)
    for i in range(len(a)):
        store.write(
            Grasp(
                label=str(a.labels[i]),
                uuid=str(a.grasp_ids[i]),
                source="virtual",
                started_utc="2026-01-01T00:00:00Z",
                kinesthetic=a.kinesthetic[i] if a.has_kinesthetic[i] else None,
                tactile=a.tactile[i] if a.has_tactile[i] else None,
                provenance={"group": str(a.groups[i])},
            )
        )

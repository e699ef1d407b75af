"""Tactile baselines under leave-one-distinct-array-out (issue 11).

The published tactile grasps hold few distinct arrays; what a tactile classifier can honestly
be asked is to recognise an array it has never seen. Per object with two or more distinct
tactile arrays, each distinct array is held out in turn and a classifier trained on all the
other distinct arrays (of every such object) predicts it. Features: the temporal max and the
temporal mean of the frames (2 x 28 x 50, raw units / 255).

Prints ONE JSON object: the number of objects and arrays, the rate of a 1-nearest-neighbour
classifier (Euclidean) and of a ridge classifier (one-hot least squares on standardised
features, alpha chosen beforehand, not tuned on this data), and chance; and, under the same
protocol, 1-NN over the eight contact-patch descriptors of the ``contact`` preset
(``tactile_contact``, standardised on the training rows).

    python benchmarks/tactile_baselines.py --dataset lhf
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import time

import numpy as np

from haptic.dataset.arrays import load_arrays


def distinct_arrays(a) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One feature row per distinct tactile array of the objects with two or more, and the
    arrays' contact descriptors."""
    import torch

    from haptic.classify.inputs import _tactile_contact_raw

    by_label: dict[str, dict[str, np.ndarray]] = {}
    for i in np.flatnonzero(a.has_tactile):
        h = hashlib.sha256(np.ascontiguousarray(a.tactile[i], dtype="<f4").tobytes()).hexdigest()
        by_label.setdefault(str(a.labels[i]), {}).setdefault(h, a.tactile[i])
    feats, labels, raw = [], [], []
    for label, arrs in sorted(by_label.items()):
        if len(arrs) < 2:
            continue
        for _, t in sorted(arrs.items()):
            u = t / 255.0
            feats.append(np.concatenate([u.max(0).ravel(), u.mean(0).ravel()]))
            labels.append(label)
            raw.append(t)
    contact = _tactile_contact_raw(torch.as_tensor(np.stack(raw))).double().numpy()
    return np.asarray(feats, np.float64), np.asarray(labels), contact


def one_nn(xtr, ytr, xte) -> np.ndarray:
    d = ((xte[:, None, :] - xtr[None, :, :]) ** 2).sum(-1)
    return ytr[d.argmin(1)]


def ridge(xtr, ytr, xte, alpha: float) -> np.ndarray:
    mu, sd = xtr.mean(0), xtr.std(0) + 1e-6
    a, b = (xtr - mu) / sd, (xte - mu) / sd
    classes = np.unique(ytr)
    y = (ytr[:, None] == classes[None, :]).astype(np.float64) * 2 - 1
    # dual form: n training rows << features
    w = a.T @ np.linalg.solve(a @ a.T + alpha * np.eye(len(a)), y)
    return classes[(b @ w).argmax(1)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--alpha", type=float, default=1.0, help="ridge regularisation (default 1)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    x, y, c = distinct_arrays(load_arrays(args.dataset))
    hits = {"1nn": 0, "ridge": 0, "contact_1nn": 0}
    for i in range(len(y)):
        keep = np.arange(len(y)) != i
        hits["1nn"] += int(one_nn(x[keep], y[keep], x[i : i + 1])[0] == y[i])
        hits["ridge"] += int(ridge(x[keep], y[keep], x[i : i + 1], args.alpha)[0] == y[i])
        mu, sd = c[keep].mean(0), c[keep].std(0) + 1e-6
        got = one_nn((c[keep] - mu) / sd, y[keep], (c[i : i + 1] - mu) / sd)[0]
        hits["contact_1nn"] += int(got == y[i])
    print(
        json.dumps(
            {
                "protocol": "leave-one-distinct-array-out, objects with >= 2 distinct tactile arrays",
                "features": "temporal max and mean of the frames / 255",
                "n_objects": int(len(np.unique(y))),
                "n_arrays": int(len(y)),
                "accuracy": {k: v / len(y) for k, v in hits.items()},
                "chance": 1 / len(np.unique(y)),
                "ridge_alpha": args.alpha,
                "seconds": round(time.perf_counter() - t0, 2),
                "load_average": list(os.getloadavg()),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()

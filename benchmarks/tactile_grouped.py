"""The tactile network alone under the grouped split (issue 11): for choosing a tactile model
on held-aside split seeds (100+) before any reported evaluation.

Per seed: the grouped split of ``haptic evaluate --split grouped`` (content+session groups,
test share 0.3), one tactile classifier trained on the training grasps, its rate on the test
grasps. Prints ONE JSON object.

    python benchmarks/tactile_grouped.py --dataset lhf --seeds 100 101 102 --spec profiles
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace

import numpy as np

from haptic.classify.pipeline import _fit_modality
from haptic.classify.presets import get_preset
from haptic.classify.protocol import SplitPlan, SplitSpec
from haptic.dataset.arrays import load_arrays


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=[100, 101, 102])
    ap.add_argument("--preset", default="default")
    ap.add_argument("--test-share", type=float, default=0.3)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    a = load_arrays(args.dataset)
    preset = get_preset(args.preset)
    plan = SplitPlan(a, SplitSpec("grouped", test_share=args.test_share))
    rates, t0 = [], time.perf_counter()
    for s in args.seeds:
        sp = plan.split(s)
        assert sp.leaked["tactile"] == 0
        clf = _fit_modality(
            preset.tactile, "tactile", a, sp.train, preset, s * 100, None, "tactile"
        )
        te = sp.test[a.has_tactile[sp.test]]
        te = te[np.isin(a.labels[te], clf.classes)]
        pred = np.array(clf.classes)[clf.predict_proba(a.tactile[te]).argmax(1)]
        rates.append(float((pred == a.labels[te]).mean()))
    print(
        json.dumps(
            {
                "preset": args.preset,
                "tactile": replace(preset.tactile).arch,
                "seeds": args.seeds,
                "rates": rates,
                "mean": float(np.mean(rates)),
                "seconds": round(time.perf_counter() - t0, 1),
                "load_average": list(os.getloadavg()),
            }
        )
    )


if __name__ == "__main__":
    main()

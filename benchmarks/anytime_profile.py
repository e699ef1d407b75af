"""Where one repetition of ``haptic evaluate D --anytime`` spends its time, stage by stage.

    python benchmarks/anytime_profile.py --dataset D [--preset default] [--seed 0]

D: a dataset made by ``haptic import lhf ../shared/datasets/lstm-haptic-fusion -o D``.
Times, on one torch thread and the grouped split: loading the arrays, the split plan (content
hashes of every array), one repetition's networks (the Bayesian arm's two, then the neural
arm's two and its fusion network), scoring the test grasps, and scoring them at the ten
prefixes of the anytime curve. Prints one JSON object with the load average before and after.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def load() -> list[float]:
    return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--preset", default="default")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    out: dict = {"benchmark": "anytime_profile", "preset": args.preset, "load_before": load()}
    stages: dict[str, float] = {}

    def timed(name, fn, *a, **kw):
        t0 = time.perf_counter()
        r = fn(*a, **kw)
        stages[name] = time.perf_counter() - t0
        return r

    import torch

    torch.set_num_threads(1)
    from haptic.classify.anytime import prefix_traces
    from haptic.classify.pipeline import fit_set
    from haptic.classify.presets import get_preset
    from haptic.classify.protocol import SplitPlan, SplitSpec, repetition_seeds
    from haptic.dataset.arrays import load_arrays

    arrays = timed("load_arrays", load_arrays, args.dataset)
    plan = timed("split_plan", SplitPlan, arrays, SplitSpec("grouped"))
    seed = repetition_seeds(args.seed, 1)[0]
    sp = timed("draw_split", plan.split, seed)
    preset = get_preset(args.preset)
    ts = timed(
        "fit_bayesian_arm",
        fit_set,
        arrays,
        sp.train,
        preset,
        seed,
        group_ids=plan.group_ids,
        neural_arm=False,
    )
    full = timed(
        "fit_with_neural_arm", fit_set, arrays, sp.train, preset, seed, group_ids=plan.group_ids
    )
    stages["neural_arm_only"] = stages["fit_with_neural_arm"] - stages["fit_bayesian_arm"]
    timed("predict_test", ts.predict, arrays, sp.test)
    timed("anytime_10_prefixes", prefix_traces, ts, arrays, sp.test)
    timed("anytime_10_prefixes_with_neural_arm", prefix_traces, full, arrays, sp.test)
    rep = (
        stages["draw_split"]
        + stages["fit_bayesian_arm"]
        + stages["predict_test"]
        + stages["anytime_10_prefixes"]
    )
    out.update(
        stages_s=stages,
        repetition_s_default=rep,
        shares_of_repetition={
            k: stages[k] / rep
            for k in ("draw_split", "fit_bayesian_arm", "predict_test", "anytime_10_prefixes")
        },
        n_train=int(len(sp.train)),
        n_test=int(len(sp.test)),
        load_after=load(),
    )
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

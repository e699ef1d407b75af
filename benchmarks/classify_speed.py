"""Classifier speed on the real data: the default preset's whole evaluation against one
repetition of the paper preset, in the same run, and one grasp's inference latency.

    python benchmarks/classify_speed.py --dataset D [--repeats 20] [--paper-repeats 1]

D: a dataset made by ``haptic import lhf ../shared/datasets/lstm-haptic-fusion -o D``.
Prints one JSON object. Runs torch on one thread (the figures are per core and reproducible).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time


def latency_ms(ts, arrays, rows, trials: int) -> dict:
    """Median wall time of one grasp through both networks and the Bayesian fusion."""
    times = []
    t_clf, k_clf, fuse = ts.base["tactile"], ts.base["kinesthetic"], ts.bayesian
    for k in range(trials):
        i = int(rows[k % len(rows)])
        t0 = time.perf_counter()
        pt = t_clf.predict_proba(arrays.tactile[i : i + 1])
        pk = k_clf.predict_proba(arrays.kinesthetic[i : i + 1])
        fuse.predict_proba(pt, pk)
        times.append((time.perf_counter() - t0) * 1e3)
    times = times[5:]  # first calls warm the allocator
    return {
        "median_ms": statistics.median(times),
        "p90_ms": sorted(times)[int(0.9 * len(times))],
        "trials": len(times),
    }


def paper_estimate(arrays, args, scale: float) -> tuple[list[float], dict]:
    """One paper repetition's wall time from a run with fewer epochs: the paper trains every
    network for a fixed number of epochs (no early stopping), so its time is the per-epoch
    time of each network times its epochs, plus what does not depend on epochs."""
    import dataclasses

    from haptic.classify.evaluate import evaluate
    from haptic.classify.presets import get_preset

    full = get_preset("paper")

    def scaled(cfg):
        return dataclasses.replace(cfg, epochs=max(2, round(cfg.epochs * scale)))

    small = dataclasses.replace(
        full,
        tactile=dataclasses.replace(full.tactile, config=scaled(full.tactile.config)),
        kinesthetic=dataclasses.replace(full.kinesthetic, config=scaled(full.kinesthetic.config)),
        fusion=scaled(full.fusion),
    )
    stamps: dict[str, list[float]] = {}
    epochs_full = {
        "tactile network": full.tactile.config.epochs,
        "kinesthetic network": full.kinesthetic.config.epochs,
        "fusion network": full.fusion.epochs,
    }

    def progress(stage, done, total):
        stamps.setdefault(stage, []).append(time.perf_counter())

    ev = evaluate(
        arrays,
        small,
        repeats=1,
        train_per_class=args.train_per_class,
        seed=args.seed,
        progress=progress,
    )
    measured = ev.repetitions[0].seconds
    estimate = measured
    detail = {}
    for stage, ts in stamps.items():
        per_epoch = statistics.median(b - a for a, b in zip(ts, ts[1:], strict=False))
        # "repetition 1/1 · kinesthetic network, neural arm" -> "kinesthetic network"
        n_full = epochs_full[stage.split(" · ")[-1].split(",")[0]]
        extra = per_epoch * (n_full - len(ts))
        estimate += extra
        detail[stage] = {
            "epochs_run": len(ts),
            "epochs_preset": n_full,
            "seconds_per_epoch": per_epoch,
        }
    detail["scaled_repetition_seconds"] = measured
    return [estimate], detail


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--repeats", type=int, default=20, help="default-preset repetitions")
    ap.add_argument("--paper-repeats", type=int, default=1)
    ap.add_argument(
        "--paper-scale",
        type=float,
        default=1.0,
        help="< 1: estimate the paper repetition from epochs scaled by this",
    )
    ap.add_argument("--train-per-class", type=int, default=15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--latency-trials", type=int, default=205)
    ap.add_argument("--out", default=None, help="also write the JSON here")
    ap.add_argument("--report", default=None, help="write the default evaluation's report here")
    ap.add_argument(
        "--latency-only",
        nargs="+",
        metavar="PRESET",
        default=None,
        help="only the one-grasp latency of these presets (e.g. default cnn), measured in "
        "turns so that each sees the same machine",
    )
    args = ap.parse_args()

    import numpy as np
    import torch

    torch.set_num_threads(1)
    from haptic.classify.evaluate import evaluate
    from haptic.classify.pipeline import fit_set
    from haptic.classify.presets import get_preset
    from haptic.classify.protocol import stratified_split
    from haptic.dataset.arrays import load_arrays

    arrays = load_arrays(args.dataset)
    both = np.flatnonzero(arrays.has_tactile & arrays.has_kinesthetic)
    out: dict = {
        "benchmark": "classify_speed",
        "machine": "2-core shared VM, CPU, torch " + torch.__version__.split("+")[0] + ", 1 thread",
        "dataset": args.dataset,
        "dataset_fingerprint": arrays.fingerprint,
        "train_per_class": args.train_per_class,
    }

    if args.latency_only:
        split = stratified_split(arrays.labels, arrays.groups, args.train_per_class, args.seed)
        test_both = np.intersect1d(split.test, both)
        sets = {
            p: fit_set(arrays, split.train, get_preset(p), args.seed) for p in args.latency_only
        }
        runs: dict[str, list[float]] = {p: [] for p in sets}
        for _ in range(5):  # turns of trials/5 grasps each: drift of a shared machine hits all
            for p, ts in sets.items():
                runs[p].append(
                    latency_ms(ts, arrays, test_both, args.latency_trials // 5 + 5)["median_ms"]
                )
        out["latency_median_ms"] = {p: statistics.median(v) for p, v in runs.items()}
        out["latency_turn_medians_ms"] = runs
        out["load_average"] = list(os.getloadavg())
        print(json.dumps(out))
        return

    # baseline first: the paper preset, same protocol and data
    if args.paper_scale < 1:
        paper_rep, detail = paper_estimate(arrays, args, args.paper_scale)
        out["paper"] = {
            "repetitions": 1,
            "seconds_per_repetition": paper_rep,
            "method": f"measured in this run with every network's epochs scaled by "
            f"{args.paper_scale}, per-epoch time x the preset's epochs",
            "stages": detail,
        }
    else:
        paper = evaluate(
            arrays,
            get_preset("paper"),
            repeats=args.paper_repeats,
            train_per_class=args.train_per_class,
            seed=args.seed,
        )
        paper_rep = [r.seconds for r in paper.repetitions]
        out["paper"] = {
            "repetitions": len(paper_rep),
            "seconds_per_repetition": paper_rep,
            "method": "measured in this run",
            "accuracy": {n: float(paper.rates(n).mean()) for n in paper.names()},
        }
    print(f"paper: {paper_rep} s", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    ev = evaluate(
        arrays,
        get_preset("default"),
        repeats=args.repeats,
        train_per_class=args.train_per_class,
        seed=args.seed,
    )
    total = time.perf_counter() - t0
    reps = [r.seconds for r in ev.repetitions]
    summ = ev.summary()
    out["default"] = {
        "repetitions": len(reps),
        "evaluate_seconds": total,
        "seconds_per_repetition_mean": float(np.mean(reps)),
        "seconds_per_repetition": reps,
        "accuracy": {
            n: {"mean": s["mean"], "std": s["std"], "ci95": s["ci95"]} for n, s in summ.items()
        },
    }
    if args.report:
        from haptic.classify.report import write_report

        out["default"]["report"] = write_report(ev, args.report, extra={"seconds": total})
    out["ratio_paper_to_default_per_repetition"] = float(np.mean(paper_rep) / np.mean(reps))

    # latency: models of one repetition of each preset, one grasp at a time
    split = stratified_split(arrays.labels, arrays.groups, args.train_per_class, args.seed)
    test_both = np.intersect1d(split.test, both)
    ts = fit_set(arrays, split.train, get_preset("default"), args.seed)
    out["latency_default"] = latency_ms(ts, arrays, test_both, args.latency_trials)
    out["goals"] = {
        "default_evaluate_within_600_s": total <= 600,
        "ratio_at_least_20": out["ratio_paper_to_default_per_repetition"] >= 20,
        "latency_median_within_5_ms": out["latency_default"]["median_ms"] <= 5.0,
    }
    text = json.dumps(out)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text + "\n")
    print(text)


if __name__ == "__main__":
    main()

"""``evaluate --jobs 2`` against ``--jobs 1`` in the same run, through the CLI as a user runs it.

    python benchmarks/parallel_speed.py --dataset D [--repeats 2] [--jobs 2] [--profile-paper 0.05]

D: a dataset made by ``haptic import lhf ../shared/datasets/lstm-haptic-fusion -o D``.
Runs ``haptic evaluate D --repeats R --jobs 1 --report A`` and then ``--jobs N --report B``
(each a fresh process, so the pool's start-up is counted), records ``uptime``'s load before,
between and after, and checks that both reports hold the same repetitions: seeds, rates and
confusion matrices. Goal: the parallel wall time at most 0.6x the serial one.

``--profile-paper S`` also times one repetition of the paper preset with every network's epochs
scaled by S (per-epoch time x the preset's epochs, as benchmarks/classify_speed.py does), to show
which network dominates it. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GOAL_RATIO = 0.6


def load() -> list[float]:
    return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]


def run_evaluate(dataset: str, repeats: int, jobs: int, report: Path, extra: list[str]) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "haptic",
        "evaluate",
        dataset,
        "--repeats",
        str(repeats),
        "--jobs",
        str(jobs),
        "--report",
        str(report),
        "--json",
        *extra,
    ]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    doc = json.loads(proc.stdout)
    return {
        "command": " ".join(["haptic", *cmd[3:]]),
        "wall_s": wall,
        "evaluate_seconds": doc["seconds"],
        "seconds_per_repetition": [r["seconds"] for r in doc["repetitions"]],
        "accuracy": {n: s["mean"] for n, s in doc["summary"].items()},
        "_report": json.loads((report / "evaluation.json").read_text()),
    }


def same_results(a: dict, b: dict) -> tuple[bool, str]:
    ra, rb = a["repetitions"], b["repetitions"]
    if [r["seed"] for r in ra] != [r["seed"] for r in rb]:
        return False, "different seeds"
    for x, y in zip(ra, rb, strict=True):
        if x["results"] != y["results"]:
            return False, f"repetition seed {x['seed']}: rates or confusion matrices differ"
    return True, f"{len(ra)} repetitions: seeds, rates and confusion matrices identical"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--repeats", type=int, default=2, help="0: only --profile-paper")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--preset", default="default")
    ap.add_argument("--train-per-class", type=int, default=15)
    ap.add_argument(
        "--split",
        default="paper",
        help="evaluate --split (runs 1 and 2 in docs/benchmarks.md: paper)",
    )
    ap.add_argument("--profile-paper", type=float, default=0.0, metavar="SCALE")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args()

    extra = [
        "--preset",
        args.preset,
        "--split",
        args.split,
        "--train-per-class",
        str(args.train_per_class),
    ]
    out: dict = {
        "benchmark": "parallel_speed",
        "cores": os.cpu_count(),
        "dataset": args.dataset,
        "repeats": args.repeats,
        "preset": args.preset,
        "goal_ratio": GOAL_RATIO,
        "load_before": load(),
    }
    if args.repeats:
        with tempfile.TemporaryDirectory() as tmp:
            serial = run_evaluate(args.dataset, args.repeats, 1, Path(tmp) / "j1", extra)
            out["load_between"] = load()
            par = run_evaluate(
                args.dataset, args.repeats, args.jobs, Path(tmp) / f"j{args.jobs}", extra
            )
            out["load_after"] = load()
        ok, why = same_results(serial.pop("_report"), par.pop("_report"))
        out["serial"], out["parallel"] = serial, par
        out["identical"], out["identical_detail"] = ok, why
        out["wall_ratio"] = par["wall_s"] / serial["wall_s"]
        out["goal_met"] = ok and out["wall_ratio"] <= GOAL_RATIO
    out["uptime"] = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()

    if args.profile_paper:
        import torch

        torch.set_num_threads(1)
        sys.path.insert(0, str(Path(__file__).parent))
        from classify_speed import paper_estimate

        from haptic.dataset.arrays import load_arrays

        ns = argparse.Namespace(train_per_class=args.train_per_class, seed=0)
        est, detail = paper_estimate(load_arrays(args.dataset), ns, args.profile_paper)
        scaled = detail.pop("scaled_repetition_seconds")
        stages = {
            k: dict(v, full_seconds=v["seconds_per_epoch"] * v["epochs_preset"])
            for k, v in detail.items()
        }
        total = sum(v["full_seconds"] for v in stages.values())
        for v in stages.values():
            v["share"] = v["full_seconds"] / total
        out["paper_profile"] = {
            "epoch_scale": args.profile_paper,
            "scaled_run_seconds": scaled,
            "estimated_repetition_seconds": est[0],
            "stages": stages,
            "load_after": load(),
        }
    text = json.dumps(out, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()

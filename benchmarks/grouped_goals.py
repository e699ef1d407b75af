"""Issue 11's goals, read from ``haptic evaluate --json`` (or ``--report``'s evaluation.json).

Per evaluation: the mean, spread and 95 % t-interval of each classifier's rate, and of the
fusion's gain over the kinesthetic network on the same test grasps (``bayesian`` minus
``kinesthetic_fused_objects``, per repetition), and how many repetitions meet the goals
(tactile >= 60 %, gain >= 5 points). With two evaluations of the same seeds, the paired
difference of the second minus the first, per classifier. Prints ONE JSON object.

    python benchmarks/grouped_goals.py cnn20/evaluation.json default20/evaluation.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from scipy import stats


def _interval(x: np.ndarray) -> list[float]:
    if len(x) < 2:
        return [float(x.mean())] * 2
    h = stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x))
    return [round(float(x.mean() - h), 2), round(float(x.mean() + h), 2)]


def _describe(x: np.ndarray) -> dict:
    return {
        "mean": round(float(x.mean()), 2),
        "std": round(float(x.std(ddof=1)), 2) if len(x) > 1 else 0.0,
        "ci95": _interval(x),
        "min": round(float(x.min()), 2),
        "max": round(float(x.max()), 2),
    }


def _rates(d: dict) -> tuple[list[int], dict[str, np.ndarray]]:
    reps = d["repetitions"]
    names = reps[0]["accuracy"].keys()
    return [r["seed"] for r in reps], {
        k: 100 * np.array([r["accuracy"][k] for r in reps]) for k in names
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("evaluations", nargs="+", help="evaluate --json output or evaluation.json")
    ap.add_argument("--tactile-goal", type=float, default=60.0)
    ap.add_argument("--gain-goal", type=float, default=5.0)
    args = ap.parse_args()
    out, loaded = {}, []
    for path in args.evaluations:
        d = json.load(open(path))
        seeds, r = _rates(d)
        loaded.append((path, seeds, r))
        gain = r["bayesian"] - r["kinesthetic_fused_objects"]
        out[path] = {
            "preset": d["preset"],
            "split": d.get("split", {}).get("split"),
            "seeds": [seeds[0], seeds[-1]],
            "repetitions": len(seeds),
            "leaked_max": d.get("leaked"),
            "rates": {k: _describe(v) for k, v in r.items()},
            "bayesian_gain_over_kinesthetic": _describe(gain),
            "repetitions_meeting": {
                f"tactile >= {args.tactile_goal:g}": int((r["tactile"] >= args.tactile_goal).sum()),
                f"gain >= {args.gain_goal:g}": int((gain >= args.gain_goal).sum()),
            },
        }
    if len(loaded) == 2 and loaded[0][1] == loaded[1][1]:
        (a, _, ra), (b, _, rb) = loaded
        out["paired"] = {
            "second_minus_first": {
                k: _describe(rb[k] - ra[k]) | {"better_in": int((rb[k] > ra[k]).sum())}
                for k in ra
                if k in rb
            },
            "first": a,
            "second": b,
        }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

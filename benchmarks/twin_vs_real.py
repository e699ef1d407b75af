"""The virtual gripper against the real one: the bundled model on virtual grasps.

Loads the published grasps (``haptic import lhf``) and virtual grasps, prints ONE JSON
object with the bundled model's top-1 per object and classifier on the virtual grasps, the
mean kinesthetic curves' distance real - virtual per channel, the tactile contact
descriptors virtual / real, and each object's grasp-to-grasp spread of the joint angles,
virtual over real; writes a PNG of the real and virtual joint-angle curves (mean and the
10-90 % band over grasps) per object.

The virtual grasps are a dataset given (``--virtual D``) or made here: ``--generate D``
runs ``haptic twin generate --object all --grasps N --seed S -o D`` (its wall and CPU
seconds reported); ``--collect D2 --collect-objects K`` also records one full-length grasp
of each of the first K objects through the byte-level rig (``haptic collect --virtual``),
scored the same way under "collect_virtual".

    python benchmarks/twin_vs_real.py --real lhf --generate V --seed 1000 --grasps 5 \\
        --collect C --collect-objects 4 --png docs/figures/twin_fitted.png
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np
import torch

from haptic.classify.bundle import load_bundle, resolve_model
from haptic.classify.deploy import predict_dataset
from haptic.classify.inputs import _tactile_contact_raw
from haptic.dataset.arrays import load_arrays
from haptic.grasp import KINESTHETIC_CHANNELS

#: the eight descriptors of ``tactile_contact``, in its order
CONTACT_NAMES = ("minor_spread", "major_spread", "ratio", "total", "area", "peak", "p90", "mean")
CLASSIFIERS = ("bayesian", "tactile", "kinesthetic")


def run_haptic(args: list[str], must: bool = True) -> dict:
    """One haptic command in a subprocess; its wall and CPU seconds (and, where ``must`` is
    false, its last error line: a real-time rig on a busy machine may fail a grasp)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "haptic", *args], capture_output=True, text=True)
    wall = time.monotonic() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    out = {"wall_s": round(wall, 1), "cpu_s": round(cpu, 1)}
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or [""])[-1][-300:]
        if must:
            raise SystemExit(f"haptic {' '.join(args)} failed: {last}")
        out["error"] = last
    return out


def spread_ratio(real, virt, obj: str) -> float | None:
    """Grasp-to-grasp spread of the object's joint angles (s.d. over grasps, averaged over
    the 41 steps and 4 joints), virtual over real."""
    r = real.kinesthetic[real.labels == obj]
    v = virt.kinesthetic[virt.labels == obj]
    if len(r) < 2 or len(v) < 2:
        return None
    return round(float(v.std(0).mean() / max(float(r.std(0).mean()), 1e-9)), 2)


def _contact(real, virt, obj: str) -> dict | None:
    rt = real.tactile[(real.labels == obj) & real.has_tactile]
    vt = virt.tactile[(virt.labels == obj) & virt.has_tactile]
    if not (len(rt) and len(vt)):
        return None
    # the default tactile network's own inputs: how far the twin's contact patch is from
    # the real one, descriptor by descriptor (virtual / real of the means)
    cr = _tactile_contact_raw(torch.as_tensor(rt)).numpy().mean(0)
    cv = _tactile_contact_raw(torch.as_tensor(vt)).numpy().mean(0)
    ratio = np.round((cv / np.maximum(cr, 1e-9)).astype(float), 2).tolist()
    return dict(zip(CONTACT_NAMES, ratio, strict=True))


def score(real, virt, model: str) -> tuple[dict, dict]:
    """Per object: the bundled model's top-1 on ``virt``, curve distances, contact
    descriptors and spread ratio; and the model's raw output."""
    out = predict_dataset(load_bundle(resolve_model(model)), virt, top=3)
    knows = {m: set(c) for m, c in out["model"]["classes"].items()}
    # the Bayesian product is over the objects both networks know
    knows["bayesian"] = knows.get("tactile", set()) & knows.get("kinesthetic", set())
    per_object: dict[str, dict] = {}
    for obj in sorted(set(virt.labels.tolist())):
        gs = [g for g in out["grasps"] if g["label"] == obj]
        row: dict = {"n": len(gs)}
        for name in CLASSIFIERS:
            # an object a classifier was not trained on has no top-1 to count
            got = [g[name][0][0] for g in gs if name in g and obj in knows.get(name, ())]
            if got:
                row[name] = sum(x == obj for x in got) / len(got)
                row[f"{name}_predicted"] = sorted(set(got))
        r = real.kinesthetic[real.labels == obj].mean(0)
        v = virt.kinesthetic[virt.labels == obj].mean(0)
        chans = KINESTHETIC_CHANNELS
        row["mean_abs_diff_deg"] = dict(
            zip(chans, np.abs(r - v).mean(0).round(2).tolist(), strict=True)
        )
        row["real_final_deg"] = dict(zip(chans, r[-1].round(1).tolist(), strict=True))
        row["virtual_final_deg"] = dict(zip(chans, v[-1].round(1).tolist(), strict=True))
        contact = _contact(real, virt, obj)
        if contact is not None:
            row["contact_virtual_over_real"] = contact
        row["spread_virtual_over_real"] = spread_ratio(real, virt, obj)
        per_object[obj] = row
    return per_object, out


def summary(per_object: dict, out: dict) -> dict:
    objects = sorted(per_object)
    total = {
        n: round(float(np.mean([per_object[o][n] for o in objects if n in per_object[o]])), 3)
        for n in CLASSIFIERS
        if any(n in per_object[o] for o in objects)
    }
    spreads = [per_object[o]["spread_virtual_over_real"] for o in objects]
    spreads = [x for x in spreads if x is not None]
    ratios = [
        per_object[o]["contact_virtual_over_real"]
        for o in objects
        if "contact_virtual_over_real" in per_object[o]
    ]
    return {
        "objects": len(objects),
        "top1_mean_over_objects": total,
        "accuracy_over_grasps": out["accuracy"],
        "spread_ratio_within_0.5_2": sum(0.5 <= x <= 2.0 for x in spreads),
        "spread_ratio_of": len(spreads),
        "contact_virtual_over_real_median": (
            {k: round(float(np.median([r[k] for r in ratios])), 2) for k in CONTACT_NAMES}
            if ratios
            else {}
        ),
    }


def plot(real, virt, per_object: dict, png: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objects = sorted(per_object)
    cols = 4
    rows = int(np.ceil(len(objects) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3 * rows), squeeze=False)
    colours = ["C0", "C1", "C2", "C3"]
    t = np.arange(41)
    for ax, obj in zip(axes.ravel(), objects, strict=False):
        for data, ls, tag in ((real, "-", "real"), (virt, "--", "virtual")):
            k = data.kinesthetic[data.labels == obj]
            for c in range(4):
                ax.plot(
                    t,
                    k[:, :, c].mean(0),
                    ls,
                    color=colours[c],
                    label=f"{KINESTHETIC_CHANNELS[c]} {tag}",
                )
                if tag == "real":
                    lo, hi = np.percentile(k[:, :, c], [10, 90], axis=0)
                    ax.fill_between(t, lo, hi, color=colours[c], alpha=0.15)
        b = per_object[obj].get("kinesthetic")
        ax.set_title(
            f"{obj} (virtual kin. top-1 {100 * b:.0f} %)" if b is not None else obj, fontsize=9
        )
        ax.set_xlabel("squeeze sample")
        ax.set_ylabel("angle (deg)")
    for ax in axes.ravel()[len(objects) :]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=6, ncol=2)
    fig.suptitle(
        "joint angles over the squeeze: real (solid, published grasps, band 10-90 %) "
        "vs virtual (dashed, haptic twin generate)"
    )
    fig.tight_layout(rect=(0, 0, 1, 0.985))
    fig.savefig(png, dpi=70)


def collect_virtual(real, args) -> dict:
    """One full-length grasp of each of the first objects through the byte-level rig,
    scored like the generated ones; a grasp the busy machine makes fail is listed."""
    from haptic.virtual.objects import PUBLISHED_NAMES

    t = time.monotonic()
    failed = {}
    for i, obj in enumerate(PUBLISHED_NAMES[: args.collect_objects]):
        cmd = ["collect", "--virtual", "--object", obj, "--grasps", "1", "--yes"]
        cmd += ["--seed", str(args.seed + 1 + i), "--out", args.collect, "--json"]
        r = run_haptic(cmd, must=False)
        if "error" in r:
            failed[obj] = r["error"]
    if len(failed) == args.collect_objects:
        return {"failed": failed}
    cv = load_arrays(args.collect)
    c_obj, c_out = score(real, cv, args.model)
    keep = ("n", *CLASSIFIERS)
    return {
        **summary(c_obj, c_out),
        "grasps": len(cv),
        "wall_s": round(time.monotonic() - t, 1),
        "failed": failed,
        "per_object": {o: {k: r[k] for k in keep if k in r} for o, r in c_obj.items()},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real", required=True)
    ap.add_argument("--virtual", default=None, help="a dataset of virtual grasps to score")
    ap.add_argument("--generate", default=None, help="make them here with 'haptic twin generate'")
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--grasps", type=int, default=5)
    ap.add_argument("--collect", default=None, help="also record through 'collect --virtual'")
    ap.add_argument("--collect-objects", type=int, default=4)
    ap.add_argument("--model", default="lhf")
    ap.add_argument("--png", default=None)
    args = ap.parse_args()
    result: dict = {"model": args.model}
    if args.generate:
        result["generate"] = run_haptic(
            [
                "twin",
                "generate",
                "--object",
                "all",
                "--grasps",
                str(args.grasps),
                "--seed",
                str(args.seed),
                "-o",
                args.generate,
                "--json",
            ]
        )
        args.virtual = args.generate
    if not args.virtual:
        raise SystemExit("give --virtual D or --generate D")
    real, virt = load_arrays(args.real), load_arrays(args.virtual)
    per_object, out = score(real, virt, args.model)
    result.update(virtual_grasps=len(virt), **summary(per_object, out))
    if args.collect:
        result["collect_virtual"] = collect_virtual(real, args)
    if args.png:
        plot(real, virt, per_object, args.png)
    result.update(per_object=per_object, png=args.png, load_average=list(os.getloadavg()))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()

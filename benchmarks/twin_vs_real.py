"""The virtual gripper against the real one (issue 11): the bundled model on virtual grasps.

Loads the published grasps (``haptic import lhf``) and a dataset of virtual grasps
(``haptic collect --virtual --object X --grasps 5 --yes`` per object), prints ONE JSON object
with the bundled model's top-1 per object and classifier on the virtual grasps, and the mean
kinesthetic curves' distance real - virtual per channel; writes a PNG of the real and virtual
joint-angle curves (mean and the 10-90 % band over grasps) per object.

    python benchmarks/twin_vs_real.py --real lhf --virtual twin --png docs/figures/twin_vs_real.png
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np
import torch

from haptic.classify.bundle import load_bundle, resolve_model
from haptic.classify.deploy import predict_dataset
from haptic.classify.inputs import _tactile_contact_raw
from haptic.dataset.arrays import load_arrays
from haptic.grasp import KINESTHETIC_CHANNELS

#: the eight descriptors of ``tactile_contact``, in its order
CONTACT_NAMES = ("minor_spread", "major_spread", "ratio", "total", "area", "peak", "p90", "mean")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real", required=True)
    ap.add_argument("--virtual", required=True)
    ap.add_argument("--model", default="lhf")
    ap.add_argument("--png", default=None)
    args = ap.parse_args()
    real, virt = load_arrays(args.real), load_arrays(args.virtual)
    out = predict_dataset(load_bundle(resolve_model(args.model)), virt, top=3)
    objects = sorted(set(virt.labels.tolist()))
    knows = {m: set(c) for m, c in out["model"]["classes"].items()}
    # the Bayesian product is over the objects both networks know
    knows["bayesian"] = knows.get("tactile", set()) & knows.get("kinesthetic", set())
    per_object: dict[str, dict] = {}
    for obj in objects:
        gs = [g for g in out["grasps"] if g["label"] == obj]
        row = {"n": len(gs)}
        for name in ("bayesian", "tactile", "kinesthetic"):
            # an object a classifier was not trained on has no top-1 to count
            got = [g[name][0][0] for g in gs if name in g and obj in knows.get(name, ())]
            if got:
                row[name] = sum(x == obj for x in got) / len(got)
                row[f"{name}_predicted"] = sorted(set(got))
        r = real.kinesthetic[real.labels == obj]
        v = virt.kinesthetic[virt.labels == obj]
        row["mean_abs_diff_deg"] = dict(
            zip(
                KINESTHETIC_CHANNELS,
                np.abs(r.mean(0) - v.mean(0)).mean(0).round(2).tolist(),
                strict=True,
            )
        )
        row["real_final_deg"] = dict(
            zip(KINESTHETIC_CHANNELS, r.mean(0)[-1].round(1).tolist(), strict=True)
        )
        row["virtual_final_deg"] = dict(
            zip(KINESTHETIC_CHANNELS, v.mean(0)[-1].round(1).tolist(), strict=True)
        )
        rt = real.tactile[(real.labels == obj) & real.has_tactile]
        vt = virt.tactile[(virt.labels == obj) & virt.has_tactile]
        if len(rt) and len(vt):
            # the default tactile network's own inputs: how far the twin's contact patch is
            # from the real one, descriptor by descriptor (virtual / real of the means)
            cr = _tactile_contact_raw(torch.as_tensor(rt)).numpy().mean(0)
            cv = _tactile_contact_raw(torch.as_tensor(vt)).numpy().mean(0)
            row["contact_virtual_over_real"] = dict(
                zip(
                    CONTACT_NAMES,
                    np.round((cv / np.maximum(cr, 1e-9)).astype(float), 2).tolist(),
                    strict=True,
                )
            )
        per_object[obj] = row
    if args.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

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
                    lo, hi = np.percentile(k[:, :, c], [10, 90], axis=0)
                    ax.fill_between(t, lo, hi, color=colours[c], alpha=0.12)
            b = per_object[obj].get("bayesian")
            ax.set_title(
                f"{obj} (virtual top-1 Bayesian {100 * b:.0f} %)" if b is not None else obj,
                fontsize=9,
            )
            ax.set_xlabel("squeeze sample")
            ax.set_ylabel("angle (deg)")
        for ax in axes.ravel()[len(objects) :]:
            ax.axis("off")
        axes[0, 0].legend(fontsize=6, ncol=2)
        fig.suptitle(
            "joint angles over the squeeze: real (solid, published grasps) vs virtual "
            "(dashed, haptic collect --virtual); band 10-90 %"
        )
        fig.tight_layout(rect=(0, 0, 1, 0.985))  # room for the suptitle
        fig.savefig(args.png, dpi=80)
    total = {
        n: float(np.mean([per_object[o][n] for o in objects if n in per_object[o]]))
        for n in ("bayesian", "tactile", "kinesthetic")
    }
    ratios = [
        per_object[o]["contact_virtual_over_real"]
        for o in objects
        if "contact_virtual_over_real" in per_object[o]
    ]
    contact_median = (
        {k: round(float(np.median([r[k] for r in ratios])), 2) for k in CONTACT_NAMES}
        if ratios
        else {}
    )
    print(
        json.dumps(
            {
                "model": args.model,
                "objects": len(objects),
                "virtual_grasps": len(virt),
                "top1_mean_over_objects": total,
                "contact_virtual_over_real_median": contact_median,
                "accuracy_over_grasps": out["accuracy"],
                "per_object": per_object,
                "png": args.png,
                "load_average": list(os.getloadavg()),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()

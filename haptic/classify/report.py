"""The evaluation report: mean confusion matrices (the paper's Fig. 5), the box plot of the
per-repetition rates (Fig. 7) and a JSON with every repetition's seed and results."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from ..errors import HapticError
from ..writes import temp_name, write_error
from .evaluate import Evaluation

TITLES = {"tactile": "Tactile", "kinesthetic": "Kinesthetic", "neural": "Neural fusion",
          "bayesian": "Bayesian fusion", "loglinear": "Log-linear fusion",
          "kinesthetic_fused_objects": "Kinesthetic (fused objects)"}
CONFUSION_ORDER = ("tactile", "kinesthetic", "neural", "bayesian", "loglinear")


def _pretty(label: str) -> str:
    return label.replace("_", " ").strip()


def write_report(ev: Evaluation, out_dir: str | os.PathLike, extra: dict | None = None) -> dict[str, str]:
    """Write ``confusion.png``, ``rates.png`` and ``evaluation.json``; return their paths.

    The files are made in a temporary folder inside ``out_dir`` and moved into place only
    once all are written, so a full disk or a quota leaves no half of a report."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        stage = out / temp_name("report")
        stage.mkdir()
    except OSError as exc:
        raise write_error(out, exc, HapticError, "the report folder") from None
    try:
        staged = _write_report_into(ev, stage, extra)
        final = {k: str(out / Path(p).name) for k, p in staged.items()}
        for k, p in staged.items():
            os.replace(p, final[k])
        return final
    except OSError as exc:
        raise write_error(out, exc, HapticError, "the report into") from None
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _write_report_into(ev: Evaluation, out: Path, extra: dict | None) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = {}
    names = [n for n in CONFUSION_ORDER if n in ev.names()]

    # --- Fig. 5: mean row-normalised confusion per classifier ---------------------------
    cols = 2 if len(names) <= 4 else 3
    rows = int(np.ceil(len(names) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(7.5 * cols, 7.0 * rows), squeeze=False)
    summary = ev.summary()
    for ax in axes.flat[len(names):]:
        ax.axis("off")
    for ax, name in zip(axes.flat, names, strict=False):
        classes, m = ev.mean_confusion(name)
        im = ax.imshow(m * 100, vmin=0, vmax=100, cmap="Blues")
        k = len(classes)
        ax.set_xticks(range(k), [_pretty(c) for c in classes], rotation=90, fontsize=6)
        ax.set_yticks(range(k), [_pretty(c) for c in classes], fontsize=6)
        ax.set_xlabel("predicted object")
        ax.set_ylabel("true object")
        ax.set_title(f"{TITLES.get(name, name)}: {summary[name]['mean'] * 100:.1f} % "
                     f"({k} objects)")
        if k <= 24:
            for i in range(k):
                for j in range(k):
                    if m[i, j] >= 0.005:
                        ax.text(j, i, f"{m[i, j] * 100:.0f}", ha="center", va="center", fontsize=4.5,
                                color="white" if m[i, j] > 0.5 else "black")
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="% of the true object's grasps")
    fig.suptitle(f"Mean confusion over {len(ev.repetitions)} repetitions, preset {ev.preset}, "
                 f"{split_words(ev)}")
    fig.tight_layout()
    paths["confusion"] = str(out / "confusion.png")
    fig.savefig(paths["confusion"], dpi=130)
    plt.close(fig)

    # --- Fig. 7: per-repetition recognition rates -----------------------------------------
    box = [n for n in ev.names()]
    fig, ax = plt.subplots(figsize=(1.6 * len(box) + 2, 4.8))
    data = [ev.rates(n) * 100 for n in box]
    ax.boxplot(data, showmeans=True)
    ax.set_xticks(range(1, len(box) + 1), [TITLES.get(n, n).replace(" (", "\n(") for n in box],
                  fontsize=8)
    rng = np.random.default_rng(0)
    for i, d in enumerate(data, start=1):
        ax.scatter(i + rng.uniform(-0.12, 0.12, len(d)), d, s=8, alpha=0.5, color="tab:gray")
    ax.set_ylabel("recognition rate (%)")
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(f"Recognition rate over {len(ev.repetitions)} repetitions (preset {ev.preset}, "
                 f"{split_words(ev)})")
    fig.tight_layout()
    paths["rates"] = str(out / "rates.png")
    fig.savefig(paths["rates"], dpi=130)
    plt.close(fig)

    paths["json"] = str(out / "evaluation.json")
    doc = ev.to_dict()
    if extra:
        doc.update(extra)
    with open(paths["json"], "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1)
        fh.write("\n")
    return paths


def split_words(ev) -> str:
    """How the evaluation split its grasps, for figure titles."""
    sp = getattr(ev, "split", None) or {}
    if sp.get("split") == "grouped":
        return f"grouped split by {sp['group_by']}, test share {sp['test_share']:g}"
    return f"{ev.train_per_class} training grasps per object"

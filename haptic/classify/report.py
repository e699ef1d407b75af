"""The evaluation report: mean confusion matrices (the paper's Fig. 5), the box plot of the
per-repetition rates (Fig. 7) and a JSON with every repetition's seed and results."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from ..errors import HapticError
from ..text import figure_text
from ..writes import temp_name, write_error
from .evaluate import Evaluation

TITLES = {
    "tactile": "Tactile",
    "kinesthetic": "Kinesthetic",
    "neural": "Neural fusion",
    "bayesian": "Bayesian fusion",
    "loglinear": "Log-linear fusion",
    "kinesthetic_fused_objects": "Kinesthetic (fused objects)",
}
CONFUSION_ORDER = ("tactile", "kinesthetic", "neural", "bayesian", "loglinear")


#: a journal's column width (IEEE: 3.5 in) and page width (7.16 in)
COLUMN_IN = 3.5
PAGE_IN = 7.16
#: figure formats written side by side: PNG to look at, PDF (vector) for the paper
FORMATS = ("png", "pdf")
#: below this many repetitions a box plot is degenerate: the rates are shown as points
MIN_BOX = 5
_STYLE = {
    "font.size": 6,
    "axes.titlesize": 6.5,
    "axes.labelsize": 6,
    "xtick.labelsize": 4.5,
    "ytick.labelsize": 4.5,
    "legend.fontsize": 5.5,
    "pdf.fonttype": 42,
    "font.family": "DejaVu Sans",
}


def evaluation_from_json(path: str | os.PathLike) -> Evaluation:
    """The :class:`Evaluation` an ``evaluation.json`` was written from (to redraw its figures)."""
    from .evaluate import ClassifierResult, Repetition

    doc = json.loads(Path(path).read_text(encoding="utf-8"))
    ev = Evaluation(
        doc["preset"],
        doc["train_per_class"],
        doc["seed"],
        doc["dataset_fingerprint"],
        split=doc.get("split") or {},
    )
    for r in doc["repetitions"]:
        ev.repetitions.append(
            Repetition(
                r["seed"],
                r["seconds"],
                {
                    n: ClassifierResult(
                        v["classes"], v["accuracy"], v["n"], np.array(v["confusion"])
                    )
                    for n, v in r["results"].items()
                },
                dict(r.get("leaked") or {}),
                tuple(r.get("train_only") or ()),
            )
        )
    return ev


def _save(fig, out: Path, stem: str, paths: dict[str, str], key: str, dpi: int = 300) -> None:
    for fmt in FORMATS:
        p = out / f"{stem}.{fmt}"
        # tight: the matrices are square, so the figure is as wide as asked and no taller
        # than its content
        fig.savefig(p, dpi=dpi, bbox_inches="tight", pad_inches=0.03)
        paths[key if fmt == "png" else f"{key}_{fmt}"] = str(p)


def _matrix(ax, classes: list[str], m: np.ndarray, *, numbers: bool, ylabels: bool = True):
    """One mean confusion matrix, object names as written (no underscore rewriting)."""
    im = ax.imshow(m * 100, vmin=0, vmax=100, cmap="Blues", interpolation="nearest")
    k = len(classes)
    names = [figure_text(c, 40) for c in classes]  # a dataset's labels: never mathtext
    ax.set_xticks(range(k), names, rotation=90)
    ax.set_yticks(range(k), names if ylabels else [])
    ax.tick_params(length=1.5, width=0.4, pad=1)
    for sp in ax.spines.values():
        sp.set_linewidth(0.4)
    if numbers:
        for i in range(k):
            for j in range(k):
                if m[i, j] >= 0.005:
                    ax.text(
                        j,
                        i,
                        f"{m[i, j] * 100:.0f}",
                        ha="center",
                        va="center",
                        fontsize=4,
                        color="white" if m[i, j] > 0.5 else "black",
                    )
    return im


def _title(ev: Evaluation, name: str, summary: dict) -> str:
    k = len(ev.mean_confusion(name)[0])
    tested = summary[name].get("n_classes", k)
    # under the grouped split, objects with a single group are trained on but never tested
    head = f"{TITLES.get(name, name)}: {summary[name]['mean'] * 100:.1f} %"
    if tested == k:
        return f"{head} ({k} objects)"
    return f"{head}\n({tested} of {k} objects tested)"  # two lines: panels sit side by side


def write_report(
    ev: Evaluation, out_dir: str | os.PathLike, extra: dict | None = None
) -> dict[str, str]:
    """Write the figures (PNG and PDF) and ``evaluation.json``; return their paths.

    ``confusion_<classifier>``: one mean confusion matrix at column width;
    ``confusion``: all of them on one page-wide figure; ``rates``: the per-repetition rates.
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

    paths: dict[str, str] = {}
    names = [n for n in CONFUSION_ORDER if n in ev.names()]
    summary = ev.summary()
    what = (
        f"mean over {len(ev.repetitions)} repetition{'s' if len(ev.repetitions) != 1 else ''}, "
        f"preset {ev.preset}, {split_words(ev)}"
    )
    with plt.rc_context(_STYLE):
        # --- Fig. 5, one classifier per figure, at column width ----------------------------
        for name in names:
            classes, m = ev.mean_confusion(name)
            fig, ax = plt.subplots(figsize=(COLUMN_IN, COLUMN_IN + 0.2), layout="constrained")
            im = _matrix(ax, classes, m, numbers=len(classes) <= 12)
            ax.set_xlabel("predicted object")
            ax.set_ylabel("true object")
            ax.set_title(f"{_title(ev, name, summary)}\n{what}", fontsize=5.5)
            cb = fig.colorbar(im, ax=ax, fraction=0.04, pad=0.02, shrink=0.8)
            cb.set_label("% of the true object's test grasps", fontsize=5)
            cb.ax.tick_params(labelsize=4.5, length=1.5, width=0.4)
            cb.outline.set_linewidth(0.4)
            _save(fig, out, f"confusion_{name}", paths, f"confusion_{name}")
            plt.close(fig)

        # --- all of them on one page-wide figure: no empty panels ----------------------------
        if names:
            top = [n for n in names if n in ("tactile", "kinesthetic")]
            bottom = [n for n in names if n not in top]
            rows = [r for r in (top, bottom) if r]
            heights = [3.0 if len(r) <= 2 else 2.3 for r in rows]
            fig = plt.figure(figsize=(PAGE_IN, sum(heights) + 0.9), layout="constrained")
            # 6 columns: two panels of 3 on the modality row, three of 2 on the fusion row
            gs = fig.add_gridspec(len(rows), 6, height_ratios=heights)
            im, first_row = None, []
            for r, row in enumerate(rows):
                span = 6 // len(row)
                shared = len({tuple(ev.mean_confusion(n)[0]) for n in row}) == 1
                for j, name in enumerate(row):
                    ax = fig.add_subplot(gs[r, j * span : (j + 1) * span])
                    classes, m = ev.mean_confusion(name)
                    im = _matrix(ax, classes, m, numbers=False, ylabels=not shared or j == 0)
                    ax.set_title(_title(ev, name, summary))
                    ax.set_xlabel("predicted object")
                    if j == 0:
                        ax.set_ylabel("true object")
                    if r == 0:
                        first_row.append(ax)
            cb = fig.colorbar(im, ax=first_row, fraction=0.02, pad=0.01, shrink=0.6)
            cb.set_label("% of the true object's test grasps")
            cb.ax.tick_params(labelsize=5)
            fig.suptitle(f"Mean confusion matrices ({what})", fontsize=7)
            _save(fig, out, "confusion", paths, "confusion")
            plt.close(fig)

        # --- Fig. 7: per-repetition recognition rates ----------------------------------------
        box = list(ev.names())
        data = [ev.rates(n) * 100 for n in box]
        fig, ax = plt.subplots(figsize=(COLUMN_IN, 2.4), layout="constrained")
        few = len(ev.repetitions) < MIN_BOX
        if not few:
            ax.boxplot(
                data,
                widths=0.55,
                showmeans=True,
                flierprops={"markersize": 2},
                meanprops={"markersize": 3},
                medianprops={"linewidth": 0.8},
                boxprops={"linewidth": 0.6},
                whiskerprops={"linewidth": 0.6},
                capprops={"linewidth": 0.6},
            )
        rng = np.random.default_rng(0)
        for i, d in enumerate(data, start=1):
            jitter = rng.uniform(-0.12, 0.12, len(d)) if len(d) > 1 else np.zeros(len(d))
            ax.scatter(
                i + jitter,
                d,
                s=9 if few else 4,
                alpha=0.9 if few else 0.5,
                color="tab:blue" if few else "tab:gray",
                zorder=3,
                linewidths=0,
            )
            if few:
                ax.hlines(d.mean(), i - 0.25, i + 0.25, color="black", linewidth=0.8)
        ax.set_xticks(
            range(1, len(box) + 1),
            [TITLES.get(n, n).replace(" (", "\n(").replace(" fusion", "\nfusion") for n in box],
            fontsize=5,
        )
        ax.set_xlim(0.4, len(box) + 0.6)
        ax.set_ylabel("recognition rate (%)")
        ax.grid(axis="y", alpha=0.3, linewidth=0.4)
        key = "dots: the repetitions, bars: their mean" if few else "dots: the repetitions"
        ax.set_title(
            f"Recognition rate per repetition ({len(ev.repetitions)} repetitions, "
            f"preset {ev.preset},\n{split_words(ev)}; {key})",
            fontsize=6,
        )
        _save(fig, out, "rates", paths, "rates")
        plt.close(fig)

        from .anytime_report import draw_anytime

        draw_anytime(
            ev.anytime_curve(), out, lambda f, stem: _save(f, out, stem, paths, stem), what, TITLES
        )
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

"""``haptic show``: one grasp as in the paper's Fig. 2, a strip of tactile frames over the
joint-angle curves. Matplotlib with the Agg backend (no display needed)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import DatasetError
from ..grasp import KINESTHETIC_CHANNELS, Grasp
from ..text import figure_text
from ..writes import output_path

#: tactile frames shown in the strip (of the 21 resampled ones)
STRIP_FRAMES = 11
_CHANNEL_LABELS = {
    "theta_2l": r"$\theta_{2l}$ distal left",
    "theta_2r": r"$\theta_{2r}$ distal right",
    "theta_al": r"$\theta_{al}$ actuated left",
    "theta_ar": r"$\theta_{ar}$ actuated right",
}


def grasp_figure(grasp: Grasp, out: str | os.PathLike, *, dpi: int = 120) -> Path:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    has_t, has_k = grasp.tactile is not None, grasp.kinesthetic is not None
    duration = grasp.resample.get("window_duration_s") if isinstance(grasp.resample, dict) else None
    # resample_json is the file's own text: use it only where it is a plausible duration
    if (
        isinstance(duration, bool)
        or not isinstance(duration, (int, float))
        or not 0 < duration < 1e6
    ):
        duration = None
    group = grasp.provenance.get("group") if isinstance(grasp.provenance, dict) else None
    n_strip = STRIP_FRAMES if has_t else 0
    fig = plt.figure(figsize=(12, 5.6 if has_t and has_k else 3.8), layout="constrained")
    rows = [0.9, 1.0] if has_t and has_k else [1.0]
    gs = fig.add_gridspec(
        len(rows),
        max(n_strip, 1) + (1 if has_t else 0),
        height_ratios=rows,
        width_ratios=[1] * max(n_strip, 1) + ([0.08] if has_t else []),
    )
    # the file's own text, shortened: a label of 500,000 characters stalls the layout
    title = f"{figure_text(grasp.label)}  |  grasp {figure_text(grasp.uuid)}"
    sub = (
        f"source: {figure_text(grasp.source)}"
        + (f", {figure_text(group)}" if group else "")
        + (f", session {figure_text(grasp.session_id)}" if grasp.session_id else "")
    )
    stop = grasp.early_stop
    if stop is not None:  # the steps after the stop were never recorded: NaN, not drawn
        top, p = stop.top
        sub += (
            f"\nstopped when sure at {100 * stop.fraction:.0f} % of the squeeze "
            f"({figure_text(top)} {100 * p:.0f} %)"
        )
    fig.suptitle(f"{title}\n{sub}", fontsize=11)
    row = 0
    if has_t:
        tac = np.asarray(grasp.tactile, dtype=np.float32)
        last = (stop.tactile_steps if stop is not None else tac.shape[0]) - 1
        idx = np.linspace(0, last, n_strip).round().astype(int)
        # the grasp's own range: on a fixed 0..255 scale a grasp peaking at 54 looks black
        lo, hi = float(tac[: last + 1].min()), float(tac[: last + 1].max())
        if hi <= lo:
            hi = lo + 1.0
        im = None
        for j, t in enumerate(idx):
            ax = fig.add_subplot(gs[row, j])
            # shown upright: the sensor's 50-sensel (long) axis along the finger, vertically
            im = ax.imshow(
                tac[t].T,
                cmap="inferno",
                vmin=lo,
                vmax=hi,
                origin="lower",
                interpolation="nearest",
                aspect="equal",
            )
            ax.set_xticks([])
            ax.set_yticks([])
            digits = 1 if duration and duration >= 5 else 2
            when = f"{t / (tac.shape[0] - 1) * duration:.{digits}f} s" if duration else f"step {t}"
            ax.set_title(when, fontsize=8)
            if j == 0:
                ax.set_ylabel("col (50, along the finger)", fontsize=7)
                ax.set_xlabel("row (28)", fontsize=7)
        cax = fig.add_subplot(gs[row, n_strip])
        cb = fig.colorbar(im, cax=cax)
        cb.set_label(
            f"pressure, raw units\n(this grasp: {lo:.0f} to {hi:.0f} of 0..255)", fontsize=8
        )
        row += 1
    if has_k:
        kin = np.asarray(grasp.kinesthetic, dtype=np.float32)
        ax = fig.add_subplot(gs[row, :n_strip] if has_t else gs[row, 0])
        x = np.linspace(0, duration, kin.shape[0]) if duration else np.arange(kin.shape[0])
        for k, ch in enumerate(KINESTHETIC_CHANNELS):
            ax.plot(x, kin[:, k], marker=".", markersize=3, label=_CHANNEL_LABELS[ch])
        ax.set_xlabel("time in the squeeze (s)" if duration else "resampled step (of 41)")
        ax.set_ylabel("joint angle (deg)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8, ncol=2)
    if not (has_t or has_k):
        fig.text(0.5, 0.5, "this grasp holds no resampled arrays", ha="center")
    out = Path(out)
    try:
        with output_path(out, DatasetError, "the figure") as tmp:
            fig.savefig(tmp, dpi=dpi, format="png")
    finally:
        plt.close(fig)
    return out

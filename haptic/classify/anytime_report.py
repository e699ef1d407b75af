"""The anytime figure of an evaluation: recognition rate against the share of the squeeze
(and its seconds) per classifier."""

from __future__ import annotations

from pathlib import Path

COLUMN_IN = 3.5


def draw_anytime(curve: list[dict], out: Path, save, what: str, titles: dict) -> bool:
    """Draw ``anytime.png``/``.pdf`` from :meth:`Evaluation.anytime_curve` (or the ``anytime``
    key of an ``evaluate --json``) through ``save(fig, stem)``; False for an empty curve."""
    import matplotlib.pyplot as plt

    if not curve:
        return False
    fig, ax = plt.subplots(figsize=(COLUMN_IN, 2.4), layout="constrained")
    fr = [c["fraction"] for c in curve]
    for name in curve[0]["rates"]:
        if name == "kinesthetic_fused_objects":
            continue
        ax.plot(
            fr,
            [100 * c["rates"][name] for c in curve],
            marker="o",
            markersize=2.5,
            linewidth=0.9,
            label=titles.get(name, name),
        )
    ax.set_xlabel("share of the squeeze window scored")
    ax.set_ylabel("recognition rate (%)")
    ax.set_xlim(0, 1.02)
    ax.grid(alpha=0.3, linewidth=0.4)
    window = curve[-1]["seconds"]
    top = ax.secondary_xaxis("top", functions=(lambda f: f * window, lambda s: s / window))
    top.set_xlabel("seconds into the squeeze (the default EP's window)")
    ax.legend(loc="lower right")
    ax.set_title(f"Recognition from a prefix of the squeeze ({what})", fontsize=5.5)
    save(fig, "anytime")
    plt.close(fig)
    return True

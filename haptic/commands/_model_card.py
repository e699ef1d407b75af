"""What ``haptic model info`` prints: a model card, every value of it the bundle's own text."""

from __future__ import annotations

from ..text import markup


def print_model_card(card: dict) -> None:
    """Shown, never interpreted as markup, and shortened: a bundle is a file like any other."""
    from rich.console import Console

    console = Console()
    console.print(
        f"[bold]{markup(card['model'])}[/] ({markup(card['file'])}, "
        f"{card['size_bytes'] / 1e6:.1f} MB)",
        highlight=False,
    )
    console.print(
        f"preset {markup(card['preset'])}, seed {markup(card['seed'])}, "
        f"{markup(card['n_train'])} training grasps, made by haptic "
        f"{markup(card['haptic_version'], 40)}",
        highlight=False,
    )
    console.print(
        f"training data: dataset fingerprint {markup(str(card['dataset_fingerprint'])[:12])}..., "
        f"training fingerprint {markup(str(card['train_fingerprint'])[:12])}...",
        highlight=False,
    )
    if card.get("recipe"):
        commands = " && ".join(str(c) for c in card["recipe"]["commands"])
        console.print("made with: " + markup(commands, 1000), highlight=False)
    for m, cl in card["classes"].items():
        console.print(
            f"{markup(m)} ({len(cl)} objects): {_names(cl)}",
            highlight=False,
        )
    for split, rates in (card.get("evaluated") or {}).items():
        console.print(
            f"evaluated, {markup(split)}: "
            + ", ".join(
                f"{markup(k)} {v:.2f} %" for k, v in rates.items() if isinstance(v, (int, float))
            ),
            highlight=False,
        )


#: class names listed per classifier; a forged bundle may hold any number
_MAX_NAMES = 200


def _names(classes) -> str:
    shown = ", ".join(markup(c) for c in classes[:_MAX_NAMES])
    more = len(classes) - _MAX_NAMES
    return shown + (f" and {more} more" if more > 0 else "")

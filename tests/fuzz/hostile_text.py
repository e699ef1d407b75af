"""Strings a file can carry that a printer must show as they are.

Each :class:`Hostile` value carries a short random token; after a command ran, the token
tells whether the value reached the output, and the literal (or the absence of raw control
characters) whether it was printed as data."""

from __future__ import annotations

import random
from dataclasses import dataclass


@dataclass(frozen=True)
class Hostile:
    value: str
    token: str
    kind: str  #: markup (must appear literally), control (no raw ESC/CR), plain

    def describe(self) -> str:
        v = (
            self.value
            if len(self.value) < 60
            else f"{self.value[:20]!r}... ({len(self.value)} chars)"
        )
        return f"{self.kind} text {v!r}"


def hostile_text(rng: random.Random) -> Hostile:
    tok = f"FZ{rng.randrange(16**4):04x}"
    choices = [
        (f"[red]{tok}[/red]", "markup"),
        (f"[bold]{tok}", "markup"),
        (f"[link=x]{tok}[/link]", "markup"),
        (f"{tok}[/]", "markup"),
        (f"[/]{tok}", "markup"),
        (f"{tok}\x1b[2J", "control"),
        (f"{tok}\rOK", "control"),
        (f"{tok}\x1b]8;;http://x\x1b\\", "control"),
        (tok + "x" * rng.choice((10_000, 500_000)), "plain"),
        (tok + "9" * 30_000, "plain"),
        (f"{tok}\u202e\u00b2", "plain"),
    ]
    value, kind = rng.choice(choices)
    return Hostile(value, tok, kind)


def check_output(h: Hostile, text: str) -> str | None:
    """The invariant a hostile string breaks in one command's output, or None."""
    if h.token not in text:
        return None
    if h.kind == "markup" and not _shown_literally(h, text):
        return "markup interpreted"
    if h.kind == "control" and ("\x1b" in text or "\r" in text):
        return "control characters printed raw"
    return None


def _shown_literally(h: Hostile, text: str) -> bool:
    """The value appears whole, or cut by a display limit (a table column, a shortened id)
    after at least one character of the markup that follows the token: interpreted markup
    would leave none of it, nor any of the markup before the token."""
    if h.value in text:
        return True
    pre, _, post = h.value.partition(h.token)
    start = 0
    while (i := text.find(h.token, start)) >= 0:
        start = i + 1
        if pre and text[max(0, i - len(pre)) : i] != pre:
            continue
        after = text[i + len(h.token) :]
        if post and any(after.startswith(post[:k]) for k in range(1, len(post) + 1)):
            return True
    return False

"""The page frame and small HTML pieces; every text passes :func:`~.safe.esc`."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from .safe import esc, script_json

#: the served pages also get it as a header (with frame-ancestors, which a meta tag cannot set);
#: the tag keeps the rule for pages opened from a --static folder
META_CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
    "base-uri 'none'; form-action 'none'"
)


def page(
    title: str,
    body: str,
    *,
    up: str,
    data: Any = None,
    nav: Iterable[tuple[str, str]] = (),
    refresh: int = 0,
) -> str:
    """A whole page. ``up`` is the way from the page to the site's root ("" or "../"), so the
    same pages work served and as a folder of files."""
    links = " ".join(f'<a href="{esc(up + href)}">{esc(text)}</a>' for href, text in nav)
    head_refresh = f'<meta http-equiv="refresh" content="{int(refresh)}">' if refresh else ""
    payload = (
        ""
        if data is None
        else f'<script type="application/json" id="page-data">{script_json(data)}</script>'
    )
    return (
        '<!doctype html>\n<html lang="en"><head><meta charset="utf-8">'
        f'<meta http-equiv="Content-Security-Policy" content="{META_CSP}">'
        '<meta name="viewport" content="width=device-width, initial-scale=1"><link rel="icon" href="data:,">'
        f"{head_refresh}<title>{esc(title)}</title>"
        f'<link rel="stylesheet" href="{esc(up)}static/style.css"></head>\n'
        f"<body><nav>{links}</nav>\n<main>{body}</main>\n{payload}"
        f'<script src="{esc(up)}static/app.js"></script></body></html>\n'
    )


def table(
    head: Iterable[str],
    rows: Iterable[Iterable[Any]],
    *,
    cls: str = "",
    raw_cols: frozenset = frozenset(),
) -> str:
    """A table of escaped cells; the columns in ``raw_cols`` hold HTML this module built."""
    head = list(head)
    th = "".join(f"<th>{esc(h)}</th>" for h in head)
    thead = f"<thead><tr>{th}</tr></thead>" if any(head) else ""
    body = []
    for r in rows:
        cells = "".join(f"<td>{c if i in raw_cols else esc(c)}</td>" for i, c in enumerate(r))
        body.append(f"<tr>{cells}</tr>")
    c = f' class="{esc(cls)}"' if cls else ""
    return f"<table{c}>{thead}<tbody>{''.join(body)}</tbody></table>"


def link(href: str, text: Any) -> str:
    return f'<a href="{esc(href)}">{esc(text)}</a>'


def counts(d: dict) -> str:
    return ", ".join(f"{esc(k)} {int(v)}" for k, v in d.items()) or "none"


def pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f}%"

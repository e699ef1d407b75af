"""Text from a file is data, never markup: escaping for HTML text and for inline JSON."""

from __future__ import annotations

import html
import json
import math
from typing import Any

# characters that could end a <script> element or start a comment or entity inside it, and
# the two line separators that old JavaScript parsers treat as line ends
_JSON_ESCAPES = {
    ord("<"): "\\u003c",
    ord(">"): "\\u003e",
    ord("&"): "\\u0026",
    0x2028: "\\u2028",
    0x2029: "\\u2029",
}


def esc(value: Any) -> str:
    """HTML text or attribute value (quotes escaped too)."""
    return html.escape("" if value is None else str(value), quote=True)


def _finite(o: Any) -> Any:
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {str(k): _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def script_json(obj: Any) -> str:
    """JSON safe inside ``<script type="application/json">`` (NaN becomes null: JSON has none)."""
    text = json.dumps(_finite(obj), ensure_ascii=False, separators=(",", ":"), allow_nan=False)
    return text.translate(_JSON_ESCAPES)

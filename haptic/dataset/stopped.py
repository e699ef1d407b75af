"""A grasp stopped early, as the dataset reads it: ``stop_json`` checked within bounds, and
the resampled arrays checked against the steps it says were recorded.

The attribute is text from a file: every key is required, every number is bounded and
finite, the class names are bounded text, and the posterior has one probability per class;
anything else is a ``stop.invalid`` problem, never a traceback. Its arrays hold finite
values in the recorded rows and NaN in every row after them (``stop.steps`` otherwise),
which is how a reader tells a step never recorded from a sensor dropout.
"""

from __future__ import annotations

import json
import math

import numpy as np

from ..grasp import EarlyStop, Grasp
from . import guarded as G
from . import limits as L
from . import schema as S
from .guarded import Problem, ProblemError

_HINT = "the file's stop_json attribute was edited or damaged; record the grasp again"


def _bad(message: str) -> ProblemError:
    return ProblemError(Problem("stop.invalid", message, _HINT))


def _int(obj: dict, key: str, lo: int, hi: int) -> int:
    v = obj[key]
    if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
        raise _bad(f"stop_json {key} is {str(v)[:40]!r}, expected an integer in {lo}..{hi}")
    return v


def _prob(v, what: str, *, low_open: bool = False) -> float:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if not ok or not (0.0 < v <= 1.0 if low_open else 0.0 <= v <= 1.0):
        interval = "(0, 1]" if low_open else "[0, 1]"
        raise _bad(f"stop_json {what} is {str(v)[:40]!r}, expected a number in {interval}")
    return float(v)


def parse_stop(text: str) -> EarlyStop:
    """The :class:`EarlyStop` of a ``stop_json`` text (read within its bound); ProblemError."""
    try:
        obj = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        raise _bad("stop_json is not valid JSON") from None
    if not isinstance(obj, dict):
        raise _bad("stop_json is not a JSON object")
    missing = [k for k in S.STOP_KEYS if k not in obj]
    if missing:
        raise _bad(f"stop_json lacks {', '.join(missing)}")
    classes, post = obj["classes"], obj["posterior"]
    if not isinstance(classes, list) or not 1 <= len(classes) <= S.MAX_STOP_CLASSES:
        raise _bad(f"stop_json classes is not a list of 1..{S.MAX_STOP_CLASSES} names")
    if not all(isinstance(c, str) and len(c.encode()) <= L.MAX_TEXT_BYTES for c in classes):
        raise _bad(
            f"stop_json classes holds a value that is not a name of at most {L.MAX_TEXT_BYTES} bytes"
        )
    if not isinstance(post, list) or len(post) != len(classes):
        raise _bad(f"stop_json posterior is not a list of {len(classes)} probabilities")
    return EarlyStop(
        fraction=_prob(obj["fraction"], "fraction"),
        kinesthetic_steps=_int(obj, "kinesthetic_steps", 1, S.KINESTHETIC_STEPS),
        tactile_steps=_int(obj, "tactile_steps", 0, S.TACTILE_STEPS),
        classes=tuple(classes),
        posterior=tuple(_prob(p, "posterior value") for p in post),
        threshold=_prob(obj["threshold"], "threshold", low_open=True),
    )


def read_stop(f, version: int) -> EarlyStop | None:
    """The stop record of an open grasp file, checked against its schema version."""
    text = G.attr_str(f, S.ATTR_STOP, "", limit=L.MAX_ATTR_BYTES)
    has = G.has_attr(f, S.ATTR_STOP)
    if has and version < S.SCHEMA_VERSION_STOPPED:
        raise ProblemError(
            Problem(
                "stop.version",
                f"the grasp has {S.ATTR_STOP} but schema version {version} "
                f"(a stopped grasp is version {S.SCHEMA_VERSION_STOPPED} or later)",
                _HINT,
            )
        )
    return parse_stop(text) if has else None


def stop_problems(g: Grasp) -> list[Problem]:
    """Recorded rows finite, every row after them NaN; the steps within each array."""
    stop = g.early_stop
    if stop is None:
        return []
    out = []
    for name, arr, k in (
        (S.DS_KINESTHETIC, g.kinesthetic, stop.kinesthetic_steps),
        (S.DS_TACTILE, g.tactile, stop.tactile_steps),
    ):
        if arr is None:
            continue
        a = np.asarray(arr)
        if not 1 <= k <= a.shape[0]:
            out.append(Problem("stop.steps", f"{name}: {k} recorded steps of {a.shape[0]}", _HINT))
        elif not np.all(np.isfinite(a[:k])) or not np.all(np.isnan(a[k:])):
            out.append(
                Problem(
                    "stop.steps",
                    f"{name} of a grasp stopped after {k} steps does not hold finite values "
                    f"in rows 0..{k - 1} and NaN after them",
                    _HINT,
                )
            )
    return out


def recorded(arr: np.ndarray, g: Grasp, name: str) -> np.ndarray:
    """The rows of a resampled array that were recorded (all of them for a full grasp)."""
    stop = g.early_stop
    if stop is None:
        return arr
    return arr[: stop.kinesthetic_steps if name == S.DS_KINESTHETIC else stop.tactile_steps]

"""An evaluation report (``haptic evaluate --report R``) as the evaluation page shows it."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from ..errors import DatasetError


@dataclass
class EvaluationView:
    path: Path
    preset: str
    split: str
    repetitions: int
    summary: dict  #: classifier -> mean, std, ci95, recall per object, ...
    confusion: dict  #: classifier -> {"classes": [...], "matrix": [[share]]}
    rates: dict  #: classifier -> [rate per repetition]
    leaked: dict  #: modality -> most test grasps with a copy in training
    train_only: list


def _num(x) -> float | None:
    return float(x) if x is not None and math.isfinite(float(x)) else None


def load_evaluation(path: str | Path) -> EvaluationView:
    """Read ``evaluation.json`` (or the report folder holding it) with the evaluate library."""
    from ..classify.report import evaluation_from_json, split_words

    p = Path(path)
    if p.is_dir():
        p = p / "evaluation.json"
    if not p.is_file():
        raise DatasetError(
            f"no evaluation report at {path}",
            hint="give the folder 'haptic evaluate D --report R' wrote, or its evaluation.json",
        )
    try:
        ev = evaluation_from_json(p)
        summary = ev.summary()
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise DatasetError(
            f"{p}: not an evaluation report ({type(exc).__name__}: {exc})",
            hint="give the evaluation.json that 'haptic evaluate --report' wrote",
        ) from None
    confusion = {}
    for name in ev.names():
        classes, m = ev.mean_confusion(name)
        confusion[name] = {"classes": list(classes), "matrix": [[_num(v) for v in r] for r in m]}
    return EvaluationView(
        path=p,
        preset=ev.preset,
        split=split_words(ev),
        repetitions=len(ev.repetitions),
        summary=json.loads(json.dumps(summary, default=float).replace("NaN", "null")),
        confusion=confusion,
        rates={n: [float(x) for x in ev.rates(n)] for n in ev.names()},
        leaked=ev.leaked(),
        train_only=ev.train_only(),
    )

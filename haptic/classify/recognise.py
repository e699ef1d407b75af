"""Recognition of single grasps with a loaded model: for ``collect --model`` and ``predict``.

A :class:`Recogniser` loads the bundle once; :meth:`Recogniser.recognise` gives, for one
grasp, the top classes of every classifier that applies and says whether the model knows
the grasp's object at all. :func:`write_prediction` stores that record as
``<dataset>/predictions/<grasp file stem>.json`` (atomic, beside the grasp, never in it).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..errors import ModelError
from .bundle import load_bundle, resolve_model, trained_set_from_state

PREDICTIONS_DIR = "predictions"
#: classifiers in the order a technician reads them: the fusion first
SHOWN = ("bayesian", "tactile", "kinesthetic")


class Recogniser:
    def __init__(self, model: str | os.PathLike, top: int = 3) -> None:
        self.path = resolve_model(model)
        self.bundle = load_bundle(self.path)
        self.ts = trained_set_from_state(self.bundle)
        self.top = int(top)
        self.known = sorted({c for clf in self.ts.base.values() for c in clf.classes})

    @property
    def name(self) -> str:
        return str(model_name(self.path))

    def recognise(self, grasp) -> dict:
        from ..dataset.arrays import arrays_from_grasps

        a = arrays_from_grasps([grasp])
        posts = self.ts.predict(a, np.arange(1))
        out = {
            "grasp_id": grasp.uuid,
            "label": grasp.label,
            "known": grasp.label in self.known,
            "model": self.name,
            "model_fingerprint": self.bundle.train_fingerprint,
        }
        for name, post in posts.items():
            if len(post.rows):
                order = np.argsort(-post.proba[0], kind="stable")[: self.top]
                out[name] = [[post.classes[j], float(post.proba[0, j])] for j in order]
        return out


def model_name(path: Path) -> str:
    from .bundle import BUNDLED_MODELS

    for name, p in BUNDLED_MODELS.items():
        if Path(p).resolve() == Path(path).resolve():
            return name
    return str(path)


def describe(rec: dict, width: int | None = None) -> str:
    """One line: "bayesian sponge_smooth 81% / sponge_tube 9% ...; tactile ..."; unknown said."""
    parts = []
    for name in SHOWN:
        if name in rec:
            parts.append(f"{name} " + " / ".join(f"{c} {100 * p:.0f}%" for c, p in rec[name]))
    head = "" if rec.get("known", True) else f"object {rec['label']} is unknown to the model; "
    return head + ("; ".join(parts) if parts else "no classifier applies to this grasp")


def write_prediction(
    dataset_dir: str | os.PathLike, grasp_path: str | os.PathLike, rec: dict
) -> Path:
    """``predictions/<grasp stem>.json``, written atomically (a crash leaves no half file)."""
    d = Path(dataset_dir) / PREDICTIONS_DIR
    d.mkdir(exist_ok=True)
    stem = Path(grasp_path).name.rsplit(".", 1)[0]
    final = d / f"{stem}.json"
    tmp = d / f".{stem}.json.tmp"
    try:
        tmp.write_text(
            json.dumps({**rec, "grasp_file": Path(grasp_path).name}, indent=1), encoding="utf-8"
        )
        os.replace(tmp, final)
    except OSError as exc:
        raise ModelError(f"cannot write the prediction {final}: {exc.strerror or exc}") from None
    return final

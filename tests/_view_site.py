"""A small dataset and evaluation report for the view tests: synthetic grasps with raw
streams, two of them labelled with markup that must render as text."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

XSS_LABELS = ("<img src=x onerror=alert(1)>", "</script><script>window.__xss=1</script>")


def make_dataset(root: Path) -> Path:
    from haptic.dataset.store import DatasetStore
    from haptic.dataset.synthetic import synthetic_grasp

    store = DatasetStore(root)
    labels = ("sponge_tube", "sponge_tube", "ball", *XSS_LABELS)
    for i, label in enumerate(labels):
        g = synthetic_grasp("ball", seed=i, ep_s=1.0)
        g = dataclasses.replace(
            g,
            label=label,
            session_id="s<1>" if i % 2 else "s2",
            operator="op<b>x</b>",
            notes={"note": "</script><img src=x onerror=window.__xss=2>"},
        )
        store.write(g)
    return root


def make_report(root: Path) -> Path:
    """An evaluation.json as 'haptic evaluate --report' writes it (two repetitions)."""
    from haptic.classify.evaluate import ClassifierResult, Evaluation, Repetition

    classes = ["ball", "sponge_tube", XSS_LABELS[0]]
    ev = Evaluation("test", 2, 0, "f" * 16)
    for seed, diag in ((1, 4), (2, 3)):
        m = np.array([[diag, 4 - diag, 0], [0, 4, 0], [1, 0, 3]])
        res = {
            n: ClassifierResult(classes, float(np.trace(m) / m.sum()), int(m.sum()), m)
            for n in ("tactile", "kinesthetic", "bayesian")
        }
        ev.repetitions.append(Repetition(seed, 0.1, res, {"tactile": seed - 1}))
    root.mkdir(parents=True, exist_ok=True)
    (root / "evaluation.json").write_text(json.dumps(ev.to_dict()), encoding="utf-8")
    return root


_SHARED: dict = {}


def shared_site(tmp_path_factory):
    """One validated catalog and evaluation for all the view test modules of a run (the
    dataset and its validation are the slow part of their set-up)."""
    if not _SHARED:
        from haptic.view.catalog import Catalog
        from haptic.view.evaluation_view import load_evaluation

        root = tmp_path_factory.mktemp("view")
        catalog = Catalog(make_dataset(root / "d"))
        catalog.validate_now()
        _SHARED["site"] = (catalog, load_evaluation(make_report(root / "r")))
    return _SHARED["site"]

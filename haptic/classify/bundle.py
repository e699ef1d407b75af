"""Model bundles: a trained set saved as tensors and plain values only.

Saved with ``torch.save`` and loaded with ``torch.load(..., weights_only=True)``, which
refuses anything but tensors, numbers, strings, lists and dicts, so loading a bundle from a
stranger cannot run code. Layout (all keys plain):

``format``, ``bundle_version``, ``haptic_version``, ``torch_version``, ``preset`` (name) and
``preset_config`` (the preset as a dict), ``seed``, ``train_per_class`` (or -1 for all),
``dataset_fingerprint`` (the whole dataset's), ``train_fingerprint`` (the training grasps'),
``train_grasp_ids``, ``base`` and ``neural_base`` (modality -> classifier state: arch,
hyperparameters, input-transform statistics, class names, network tensors), ``fusion``
(fuser name -> class lists and tensors).
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path

import numpy as np
import torch

from .. import __version__
from ..errors import ModelError
from .fusion import BayesianFusion, LogLinearFusion, NeuralFusion
from .models import FusionMLP
from .pipeline import TrainedSet
from .train import ModalityClassifier

BUNDLE_FORMAT = "haptic-model-bundle"
BUNDLE_VERSION = 1


def training_fingerprint(arrays, rows: np.ndarray) -> str:
    """SHA-256 over the training rows, the same row hashing as the dataset fingerprint."""
    from ..dataset.arrays import fingerprint_of, row_sha256

    return fingerprint_of([
        row_sha256(str(arrays.grasp_ids[i]), str(arrays.labels[i]),
                   arrays.kinesthetic[i] if arrays.has_kinesthetic[i] else None,
                   arrays.tactile[i] if arrays.has_tactile[i] else None)
        for i in rows])


def _fuser_state(f) -> dict:
    st = {"classes_a": list(f.classes_a_), "classes_b": list(f.classes_b_)}
    if isinstance(f, BayesianFusion):
        st["prior"] = torch.tensor(f.prior_)
    elif isinstance(f, LogLinearFusion):
        st["weights"] = torch.tensor(f.weights_)
    elif isinstance(f, NeuralFusion):
        st["hidden"] = int(f.hidden)
        st["state"] = {k: v.detach().clone() for k, v in f.net_.state_dict().items()}
    return st


def bundle_state(ts: TrainedSet, *, preset_config: dict, seed: int, train_per_class: int | None,
                 dataset_fingerprint: str, train_fingerprint: str, train_grasp_ids) -> dict:
    fusion = {}
    for name in ("bayesian", "neural", "loglinear"):
        f = getattr(ts, name)
        if f is not None:
            fusion[name] = _fuser_state(f)
    return {
        "format": BUNDLE_FORMAT, "bundle_version": BUNDLE_VERSION,
        "haptic_version": __version__, "torch_version": str(torch.__version__),
        "preset": ts.preset, "preset_config": preset_config, "seed": int(seed),
        "train_per_class": -1 if train_per_class is None else int(train_per_class),
        "dataset_fingerprint": str(dataset_fingerprint), "train_fingerprint": str(train_fingerprint),
        "train_grasp_ids": [str(g) for g in train_grasp_ids],
        "base": {m: c.state() for m, c in ts.base.items()},
        "neural_base": {m: c.state() for m, c in ts.neural_base.items()},
        "fusion": fusion,
    }


def save_bundle(path: str | os.PathLike, state: dict) -> None:
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    try:
        torch.save(state, tmp)
        os.replace(tmp, p)
    except (OSError, RuntimeError) as exc:
        why = getattr(exc, "strerror", None) or str(exc)
        raise ModelError(f"cannot write the model bundle {p}: {why}",
                         hint="check that the folder exists and is writable") from None
    finally:
        if tmp.exists():
            tmp.unlink()


def load_bundle(path: str | os.PathLike) -> dict:
    """The bundle's plain state, checked for format and version (no code runs while loading)."""
    p = Path(path)
    if not p.is_file():
        raise ModelError(f"model bundle {p} does not exist", hint="make one with 'haptic train'")
    try:
        st = torch.load(p, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, zipfile.BadZipFile, EOFError, ValueError,
            AttributeError, TypeError) as exc:
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        # torch's refusal explains itself in its "WeightsUnpickler error" line
        first = next((ln for ln in lines if "Unpickler error" in ln), lines[0] if lines else
                     type(exc).__name__)
        raise ModelError(f"{p}: not a loadable haptic model bundle ({first[:160]})",
                         hint="bundles hold only tensors and plain values; make one with "
                              "'haptic train'") from None
    if not isinstance(st, dict) or st.get("format") != BUNDLE_FORMAT:
        raise ModelError(f"{p}: not a haptic model bundle", hint="make one with 'haptic train'")
    v = st.get("bundle_version")
    if v != BUNDLE_VERSION:
        raise ModelError(f"{p}: model bundle version {v}, this haptic {__version__} reads version "
                         f"{BUNDLE_VERSION}",
                         hint=f"retrain with this version (the bundle was made by haptic "
                              f"{st.get('haptic_version', '?')})")
    return st


def trained_set_from_state(st: dict) -> TrainedSet:
    try:
        ts = TrainedSet(str(st["preset"]))
        for key in ("base", "neural_base"):
            for m, cst in st[key].items():
                getattr(ts, key)[m] = ModalityClassifier.from_state(cst)
        fz = st["fusion"]
        if "bayesian" in fz:
            b = BayesianFusion(prior=fz["bayesian"]["prior"].double().numpy().tolist())
            ts.bayesian = b.fit(classes_a=fz["bayesian"]["classes_a"], classes_b=fz["bayesian"]["classes_b"])
        if "loglinear" in fz:
            lg = LogLinearFusion()
            lg._setup(fz["loglinear"]["classes_a"], fz["loglinear"]["classes_b"])
            lg.weights_ = fz["loglinear"]["weights"].double().numpy()
            ts.loglinear = lg
        if "neural" in fz:
            nf = NeuralFusion(hidden=int(fz["neural"]["hidden"]))
            nf._setup(fz["neural"]["classes_a"], fz["neural"]["classes_b"])
            nf.net_ = FusionMLP(len(nf.classes_), nf.hidden)
            nf.net_.load_state_dict(fz["neural"]["state"])
            nf.net_.eval()
            ts.neural = nf
    except ModelError:
        raise
    except (KeyError, TypeError, AttributeError, RuntimeError, ValueError) as exc:
        raise ModelError(f"model bundle is damaged ({type(exc).__name__}: {exc})",
                         hint="retrain it with 'haptic train'") from None
    return ts


# --- bundled models: a name instead of a path ------------------------------------------------

#: models shipped inside the package (haptic/models/), by the name ``--model`` accepts
BUNDLED_MODELS = {"lhf": Path(__file__).resolve().parent.parent / "models" / "lhf.pt"}


def resolve_model(name_or_path: str | os.PathLike) -> Path:
    """An existing file as given; else a bundled model's name (``lhf``); else a clear error."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    key = os.fspath(name_or_path)
    if key in BUNDLED_MODELS:
        q = BUNDLED_MODELS[key]
        if not q.is_file():
            raise ModelError(f"the bundled model {key!r} is missing from this installation ({q})",
                             hint="reinstall haptic, or give a model file made by 'haptic train'")
        return q
    raise ModelError(f"model {key} does not exist",
                     hint=f"give a model file made by 'haptic train' or a bundled model: "
                          f"{', '.join(BUNDLED_MODELS)}")


def recipe_of(path: str | os.PathLike) -> dict | None:
    """The recipe card shipped beside a bundle (``<stem>.json``), if any."""
    import json

    q = Path(path).with_suffix(".json")
    if not q.is_file():
        return None
    try:
        return json.loads(q.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ModelError(f"{q}: unreadable model recipe ({exc})") from None


def model_card(path: str | os.PathLike, st: dict) -> dict:
    """What ``haptic model info`` prints: the bundle's own facts, plus its recipe's rates."""
    recipe = recipe_of(path) or {}
    return {
        "model": next((n for n, p in BUNDLED_MODELS.items() if p.resolve() == Path(path).resolve()),
                      Path(path).name),
        "file": str(path), "size_bytes": Path(path).stat().st_size,
        "preset": st.get("preset"), "seed": st.get("seed"),
        "haptic_version": st.get("haptic_version"), "torch_version": st.get("torch_version"),
        "train_per_class": st.get("train_per_class"),
        "n_train": len(st.get("train_grasp_ids", [])),
        "dataset_fingerprint": st.get("dataset_fingerprint", ""),
        "train_fingerprint": st.get("train_fingerprint", ""),
        "classes": {m: list(c["classes"]) for m, c in st.get("base", {}).items()},
        "fusers": sorted(st.get("fusion", {})),
        "recipe": recipe.get("recipe"), "evaluated": recipe.get("evaluated"),
    }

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

The archive carries an integrity seal (:mod:`.bundle_integrity`, docs/bundles.md): a
SHA-256 of every entry and of the whole file, checked before ``torch.load`` reads anything.

In memory a bundle is a :class:`ModelBundle`; the dict above exists only at the
save/load boundary (:meth:`ModelBundle.to_dict`, :meth:`ModelBundle.from_dict`), so the
files, the shipped ``lhf.pt`` included, keep their layout.
"""

from __future__ import annotations

import io
import os
import pickle
import zipfile
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import torch

from .. import __version__
from ..errors import ModelError
from ..writes import output_path
from .bundle_integrity import ZIP_ERRORS, check_crcs, is_sealed, seal, verify
from .fusion import BayesianFusion, LogLinearFusion, NeuralFusion
from .models import FusionMLP
from .pipeline import TrainedSet
from .train import ModalityClassifier

BUNDLE_FORMAT = "haptic-model-bundle"
BUNDLE_VERSION = 1


@dataclass
class ModelBundle:
    """A trained set as saved: the state of every classifier and fuser, and how it was made.

    Classifier and fuser states stay plain dicts of tensors and values (their owners,
    :meth:`ModalityClassifier.state` and :func:`_fuser_state`, define them); everything
    else is a typed field. :func:`trained_set_from_state` turns it into a predictor.
    """

    preset: str  #: the preset's name
    preset_config: dict  #: the preset as :meth:`Preset.to_dict` gives it
    seed: int  #: the seed training (and the --train-per-class draw) used
    train_per_class: int  #: training grasps per object, -1 for every grasp
    dataset_fingerprint: str  #: SHA-256 of the whole dataset trained from
    train_fingerprint: str  #: SHA-256 of the training grasps only
    train_grasp_ids: list[str]  #: the grasps it was trained on (``predict --only-unseen``)
    base: dict[str, dict]  #: modality -> classifier state (the classifiers that are fused)
    neural_base: dict[str, dict]  #: modality -> classifier state feeding the neural fuser
    fusion: dict[str, dict]  #: fuser name (bayesian, neural, loglinear) -> fuser state
    haptic_version: str = __version__  #: the haptic that trained it
    torch_version: str = field(default_factory=lambda: str(torch.__version__))

    @property
    def classes(self) -> dict[str, list[str]]:
        """Modality -> the objects its classifier knows."""
        return {m: list(c["classes"]) for m, c in self.base.items()}

    def to_dict(self) -> dict:
        """The on-disk layout (module docstring), keys in the order bundles have always had."""
        return {
            "format": BUNDLE_FORMAT,
            "bundle_version": BUNDLE_VERSION,
            "haptic_version": self.haptic_version,
            "torch_version": self.torch_version,
            **{
                f.name: getattr(self, f.name)
                for f in fields(self)
                if f.name not in ("haptic_version", "torch_version")
            },
        }

    @classmethod
    def from_dict(cls, st: dict) -> ModelBundle:
        """From a loaded dict whose types :func:`load_bundle` has checked."""
        return cls(**{f.name: st[f.name] for f in fields(cls)})

    def __getitem__(self, key: str):
        """Read access by the on-disk key names, for scripts written against the dict."""
        if key in self.__dataclass_fields__:
            return getattr(self, key)
        if key in ("format", "bundle_version"):
            return self.to_dict()[key]
        raise KeyError(key)


def training_fingerprint(arrays, rows: np.ndarray) -> str:
    """SHA-256 over the training rows, the same row hashing as the dataset fingerprint."""
    from ..dataset.arrays import fingerprint_of, row_hashes

    return fingerprint_of(row_hashes(arrays, rows))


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


def bundle_state(
    ts: TrainedSet,
    *,
    preset_config: dict,
    seed: int,
    train_per_class: int | None,
    dataset_fingerprint: str,
    train_fingerprint: str,
    train_grasp_ids,
) -> ModelBundle:
    fusion = {}
    for name in ("bayesian", "neural", "loglinear"):
        f = getattr(ts, name)
        if f is not None:
            fusion[name] = _fuser_state(f)
    return ModelBundle(
        preset=ts.preset,
        preset_config=preset_config,
        seed=int(seed),
        train_per_class=-1 if train_per_class is None else int(train_per_class),
        dataset_fingerprint=str(dataset_fingerprint),
        train_fingerprint=str(train_fingerprint),
        train_grasp_ids=[str(g) for g in train_grasp_ids],
        base={m: c.state() for m, c in ts.base.items()},
        neural_base={m: c.state() for m, c in ts.neural_base.items()},
        fusion=fusion,
    )


def save_bundle(path: str | os.PathLike, bundle: ModelBundle) -> None:
    p = Path(path)
    # torch.save writes through its own C++ writer, which reports a full disk as a
    # RuntimeError; the bytes are made in memory and written with plain writes instead
    state = bundle.to_dict()
    try:
        _check_sizes(p, state)  # never write a bundle that loading would refuse
    except ModelError as exc:
        raise ModelError(
            f"{p}: cannot write the model bundle: {exc.message.split(': ', 1)[-1]}",
            hint="shorten the labels (or names) that are this long, and train again",
        ) from None
    buf = io.BytesIO()
    torch.save(state, buf)
    sealed = seal(buf.getvalue())
    with output_path(p, ModelError, "the model bundle") as tmp:
        with open(tmp, "xb") as fh:
            fh.write(sealed)


def check_archive(p: Path) -> None:
    """The archive's size, entry count and declared sizes, from the zip's central directory
    only (nothing is inflated): torch.save writes stored (uncompressed) entries, so an entry
    that inflates, or sizes over the limits in haptic.dataset.limits, are refused before
    torch.load sees the file."""
    from ..dataset import limits as L

    size = p.stat().st_size
    if size > L.MAX_BUNDLE_BYTES:
        raise ModelError(
            f"{p}: {size} bytes, more than a model bundle may hold ({L.MAX_BUNDLE_BYTES})"
        )
    try:
        with zipfile.ZipFile(p) as z:
            infos = z.infolist()
    except ZIP_ERRORS:  # a flipped version field gives NotImplementedError, for one
        raise ModelError(
            f"{p}: not a loadable haptic model bundle (not a zip archive)",
            hint="make one with 'haptic train'",
        ) from None
    if len(infos) > L.MAX_BUNDLE_ENTRIES:
        raise ModelError(
            f"{p}: the archive has {len(infos)} entries (a bundle has at most {L.MAX_BUNDLE_ENTRIES})"
        )
    declared = 0
    pickles = [i for i in infos if i.filename.endswith("/data.pkl") or i.filename == "data.pkl"]
    for i in infos:
        if i.compress_type != zipfile.ZIP_STORED or i.file_size != i.compress_size:
            raise ModelError(
                f"{p}: archive entry {i.filename[:80]!r} is compressed ({i.compress_size} bytes "
                f"inflating to {i.file_size}); haptic train writes none",
                hint="not a bundle made by 'haptic train'",
            )
        declared += i.file_size
    if declared > L.MAX_BUNDLE_BYTES:
        raise ModelError(
            f"{p}: the archive declares {declared} bytes (a bundle has at most {L.MAX_BUNDLE_BYTES})"
        )
    if len(pickles) != 1:
        raise ModelError(
            f"{p}: not a model bundle (the archive holds {len(pickles)} data.pkl entries, not 1)",
            hint="make one with 'haptic train'",
        )
    if pickles[0].file_size > L.MAX_BUNDLE_PICKLE_BYTES:
        raise ModelError(
            f"{p}: the bundle's index is {pickles[0].file_size} bytes "
            f"(at most {L.MAX_BUNDLE_PICKLE_BYTES})"
        )


def _load_error(p: Path, exc: BaseException) -> ModelError:
    # torch's own text asks the reader to file an issue or to allow more globals with
    # weights_only=False: advice that must not reach a user holding a stranger's file
    if isinstance(exc, pickle.UnpicklingError) or "Unpickler" in str(exc):
        why = "it holds Python objects other than tensors and plain values; refused, nothing in it ran"
    else:
        why = f"{type(exc).__name__} while reading it"
    return ModelError(
        f"{p}: not a loadable haptic model bundle ({why})",
        hint="bundles hold only tensors and plain values; make one with 'haptic train'",
    )


def load_bundle(path: str | os.PathLike, *, unsealed_ok: bool = False) -> ModelBundle:
    """The bundle, checked before and after loading (no code runs while
    loading): the archive (:func:`check_archive`), its integrity seal (every entry's CRC-32
    and SHA-256, and the whole file's, :mod:`.bundle_integrity`), then format, version, the
    sizes and types of the state, and a dry run of every classifier and fuser on one
    all-zero grasp. ``unsealed_ok`` lets a bundle without a seal through on its CRC-32s
    alone (``haptic model resave``); a bundle with a seal that fails is refused always."""
    p = Path(path)
    if not p.is_file():
        raise ModelError(f"model bundle {p} does not exist", hint="make one with 'haptic train'")
    check_archive(p)
    if unsealed_ok and not is_sealed(p):
        check_crcs(p)
    else:
        verify(p)
    try:
        st = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 -- any failure to unpickle a stranger's file is that file's fault
        raise _load_error(p, exc) from None
    if not isinstance(st, dict) or st.get("format") != BUNDLE_FORMAT:
        raise ModelError(f"{p}: not a haptic model bundle", hint="make one with 'haptic train'")
    v = st.get("bundle_version")
    if v != BUNDLE_VERSION:
        raise ModelError(
            f"{p}: model bundle version {str(v)[:20]}, this haptic {__version__} reads version "
            f"{BUNDLE_VERSION}",
            hint=f"retrain with this version (the bundle was made by haptic "
            f"{str(st.get('haptic_version', '?'))[:20]})",
        )
    _check_sizes(p, st)
    _check_state(p, st)
    return ModelBundle.from_dict(st)


def resave_bundle(src: str | os.PathLike, dst: str | os.PathLike) -> ModelBundle:
    """A bundle re-saved with this haptic's seal: every check of :func:`load_bundle`, with an
    unsealed bundle (from an earlier haptic) checked on its zip CRC-32s. The weights and
    every value are kept as they are; nothing is retrained."""
    bundle = load_bundle(src, unsealed_ok=True)
    save_bundle(dst, bundle)
    return bundle


def _check_sizes(p: Path, st) -> None:
    """Every string, list and table of the loaded state within the limits of
    haptic.dataset.limits, before anything reads or prints them; tensors are sized by
    the archive's limits already."""
    from ..dataset import limits as L

    nodes = 0
    stack = [(st, "the bundle", 0)]
    while stack:
        x, where, depth = stack.pop()
        nodes += 1
        if nodes > L.MAX_BUNDLE_VALUES:
            raise ModelError(
                f"{p}: the model bundle holds more than {L.MAX_BUNDLE_VALUES} values "
                "besides its tensors; haptic train writes a few thousand",
                hint="not a bundle made by 'haptic train'",
            )
        if depth > L.MAX_BUNDLE_DEPTH:
            raise ModelError(
                f"{p}: the model bundle nests deeper than {L.MAX_BUNDLE_DEPTH} levels at {where}",
                hint="not a bundle made by 'haptic train'",
            )
        if isinstance(x, str):
            if len(x) > L.MAX_BUNDLE_STR_CHARS:
                raise ModelError(
                    f"{p}: {where} of the model bundle is a string of {len(x)} characters "
                    f"(at most {L.MAX_BUNDLE_STR_CHARS})",
                    hint="not a bundle made by 'haptic train'",
                )
        elif isinstance(x, (list, tuple, dict)):
            if len(x) > L.MAX_BUNDLE_LIST_ITEMS:
                raise ModelError(
                    f"{p}: {where} of the model bundle holds {len(x)} items "
                    f"(at most {L.MAX_BUNDLE_LIST_ITEMS})",
                    hint="not a bundle made by 'haptic train'",
                )
            if isinstance(x, dict):
                for k, v in x.items():
                    name = str(k)[:40] if isinstance(k, str) else type(k).__name__
                    stack.append((k, f"a key in {where}", depth + 1))
                    stack.append((v, name if depth == 0 else f"{where}.{name}", depth + 1))
            else:
                stack.extend((v, f"an item of {where}", depth + 1) for v in x)


def _check_state(p: Path, st: dict) -> None:
    def bad(what: str) -> ModelError:
        what = " ".join(what.replace("model bundle: ", "").split())[:200]
        return ModelError(
            f"{p}: the model bundle is damaged ({what})", hint="retrain it with 'haptic train'"
        )

    ids = st.get("train_grasp_ids")
    if not isinstance(ids, list) or not all(isinstance(g, str) for g in ids):
        raise bad("train_grasp_ids is not a list of grasp ids")
    if not isinstance(st.get("preset"), str):
        raise bad("preset is not a name")
    for key in ("haptic_version", "torch_version", "dataset_fingerprint", "train_fingerprint"):
        if not isinstance(st.get(key), str):
            raise bad(f"{key} is not a string")
    for key in ("seed", "train_per_class"):
        if type(st.get(key)) is not int:
            raise bad(f"{key} is not an integer")
    if not isinstance(st.get("preset_config"), dict):
        raise bad("preset_config is not a table")
    for key in ("base", "neural_base", "fusion"):
        if not isinstance(st.get(key), dict):
            raise bad(f"{key} is not a table")
    if not st["base"] or not set(st["base"]) <= {"tactile", "kinesthetic"}:
        raise bad(f"base holds {', '.join(map(str, st['base'])) or 'no'} classifiers")
    try:
        ts = _trained_set(st)
        _dry_run(ts)
    except ModelError as exc:
        raise bad(exc.message.removeprefix("model bundle is damaged ").strip("()")) from None
    except Exception as exc:  # noqa: BLE001 -- whatever a forged tensor makes torch or numpy raise
        first = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), "")
        raise bad(f"{type(exc).__name__}: {first[:120]}") from None


def _dry_run(ts: TrainedSet) -> None:
    """One all-zero grasp through every classifier and fuser: shapes and state must fit."""
    from ..dataset.arrays import GraspArrays
    from ..dataset.schema import KINESTHETIC_SHAPE, TACTILE_SHAPE

    one = np.ones(1, dtype=bool)
    a = GraspArrays(
        grasp_ids=np.array(["dry-run"]),
        labels=np.array([""]),
        kinesthetic=np.zeros((1, *KINESTHETIC_SHAPE), np.float32),
        has_kinesthetic=one,
        tactile=np.zeros((1, *TACTILE_SHAPE), np.float32),
        has_tactile=one,
        sources=np.array(["virtual"]),
        groups=np.array(["dry-run"]),
        fingerprint="",
    )
    for name, post in ts.predict(a, np.arange(1)).items():
        proba = np.asarray(post.proba)
        if proba.shape != (1, len(post.classes)) or not np.all(np.isfinite(proba)):
            raise ModelError(
                f"the {name} classifier gives posteriors of shape {proba.shape} for "
                f"{len(post.classes)} classes"
            )


def trained_set_from_state(bundle: ModelBundle) -> TrainedSet:
    """The bundle's classifiers and fusers, ready to predict."""
    return _trained_set(
        {
            "preset": bundle.preset,
            "base": bundle.base,
            "neural_base": bundle.neural_base,
            "fusion": bundle.fusion,
        }
    )


def _trained_set(st: dict) -> TrainedSet:
    # on the raw dict: load_bundle's dry run comes before the bundle is built
    try:
        ts = TrainedSet(str(st["preset"]))
        for key in ("base", "neural_base"):
            for m, cst in st[key].items():
                getattr(ts, key)[m] = ModalityClassifier.from_state(cst)
        fz = st["fusion"]
        if "bayesian" in fz:
            b = BayesianFusion(prior=fz["bayesian"]["prior"].double().numpy().tolist())
            ts.bayesian = b.fit(
                classes_a=fz["bayesian"]["classes_a"], classes_b=fz["bayesian"]["classes_b"]
            )
        if "loglinear" in fz:
            lg = LogLinearFusion()
            lg._setup(fz["loglinear"]["classes_a"], fz["loglinear"]["classes_b"])
            lg.weights_ = fz["loglinear"]["weights"].double().numpy()
            if lg.weights_.shape != (2,) or not np.all(np.isfinite(lg.weights_)):
                raise ModelError(
                    f"model bundle is damaged (log-linear weights of shape {lg.weights_.shape}, "
                    "expected 2)"
                )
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
        raise ModelError(
            f"model bundle is damaged ({type(exc).__name__}: {exc})",
            hint="retrain it with 'haptic train'",
        ) from None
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
            raise ModelError(
                f"the bundled model {key!r} is missing from this installation ({q})",
                hint="reinstall haptic, or give a model file made by 'haptic train'",
            )
        return q
    raise ModelError(
        f"model {key} does not exist",
        hint=f"give a model file made by 'haptic train' or a bundled model: "
        f"{', '.join(BUNDLED_MODELS)}",
    )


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


def model_card(path: str | os.PathLike, bundle: ModelBundle) -> dict:
    """What ``haptic model info`` prints: the bundle's own facts, plus its recipe's rates."""
    recipe = recipe_of(path) or {}
    return {
        "model": next(
            (n for n, p in BUNDLED_MODELS.items() if p.resolve() == Path(path).resolve()),
            Path(path).name,
        ),
        "file": str(path),
        "size_bytes": Path(path).stat().st_size,
        "preset": bundle.preset,
        "seed": bundle.seed,
        "haptic_version": bundle.haptic_version,
        "torch_version": bundle.torch_version,
        "train_per_class": bundle.train_per_class,
        "n_train": len(bundle.train_grasp_ids),
        "dataset_fingerprint": bundle.dataset_fingerprint,
        "train_fingerprint": bundle.train_fingerprint,
        "classes": bundle.classes,
        "fusers": sorted(bundle.fusion),
        "recipe": recipe.get("recipe"),
        "evaluated": recipe.get("evaluated"),
    }

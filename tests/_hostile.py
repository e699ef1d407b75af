"""A generator of hostile inputs: damaged or forged grasp files, packed files and bundles.

Each case is built from a good file by one edit a hostile (or unlucky) user could make, and
stands for a class of bad input (see docs/dataset.md, "Bad input"). ``python tests/_hostile.py
WORK`` builds every case under WORK, runs every reading command over them in this one
process (click's CliRunner) and prints one JSON object: per case and command the exit code,
stdout and stderr, and the seconds it took. tests/test_hostile_inputs.py runs it as a
subprocess so that the peak memory of all of it together is measured from outside.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import sys
import time
import zipfile
from pathlib import Path

import h5py
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

GOOD_PER_CLASS = 2


# --------------------------------------------------------------------------- grasp files
def _good_grasp_bytes(seed: int, label: str) -> bytes:
    from haptic.dataset.hdf5io import encode_grasp
    from haptic.dataset.synthetic import synthetic_grasp

    return encode_grasp(synthetic_grasp(label, seed=seed, ep_s=1.0))


def _edit(data: bytes, fn, libver=None) -> bytes:
    buf = io.BytesIO(data)
    with h5py.File(buf, "r+", libver=libver) as f:
        fn(f)
    return buf.getvalue()


def _replace(path: str, make):
    def fn(f):
        parent, name = path.rsplit("/", 1)
        del f[parent][name]
        make(f[parent], name)

    return fn


def _ds(value, **kw):
    return lambda g, name: g.create_dataset(name, data=value, **kw)


def _declared(shape, dtype="f4", chunks=None):
    # a dataset that declares its shape and stores nothing: a file of a few KB
    return lambda g, name: g.create_dataset(
        name, shape=shape, dtype=dtype, chunks=chunks or (1, *shape[1:]), compression="gzip"
    )


def _attr(name, value):
    def fn(f):
        f.attrs[name] = value

    return fn


def _huge_attribute(data: bytes) -> bytes:
    # a 4 MB attribute needs the dense attribute storage of a newer file format
    src, buf = h5py.File(io.BytesIO(data), "r"), io.BytesIO()
    with src, h5py.File(buf, "w", libver="latest") as f:
        for k in src:
            src.copy(src[k], f, name=k)
        for k, v in src.attrs.items():
            f.attrs[k] = v
        f.attrs.create("notes_json", np.zeros(2**19, "f8"))
    return buf.getvalue()


def _compound():
    dt = np.dtype([("a", "f4"), ("b", "f4"), ("c", "f4"), ("d", "f4")])
    return np.zeros(41, dtype=dt)


K, T = "resampled/kinesthetic", "resampled/tactile"

#: name -> edit of a good grasp file (bytes -> bytes); the class each stands for is in the name
GRASP_CASES = {
    "kin_shape_40x4": lambda d: _edit(d, _replace(K, _ds(np.zeros((40, 4), "f4")))),
    "kin_1d": lambda d: _edit(d, _replace(K, _ds(np.zeros(164, "f4")))),
    "kin_scalar": lambda d: _edit(d, _replace(K, _ds(np.float32(3.0)))),
    "kin_string": lambda d: _edit(d, _replace(K, _ds("forty-one by four"))),
    "kin_string_array": lambda d: _edit(d, _replace(K, _ds(np.full((41, 4), "x", dtype="S1")))),
    "kin_compound": lambda d: _edit(d, _replace(K, _ds(_compound()))),
    "kin_float64": lambda d: _edit(d, _replace(K, _ds(np.zeros((41, 4), "f8")))),
    "kin_nan": lambda d: _edit(d, _replace(K, _ds(np.full((41, 4), np.nan, "f4")))),
    "kin_declared_1e9x4": lambda d: _edit(d, _replace(K, _declared((10**9, 4)))),
    "kin_declared_not_stored": lambda d: _edit(d, _replace(K, _declared((41, 4), chunks=(1, 4)))),
    "tac_shape_21x28x49": lambda d: _edit(d, _replace(T, _ds(np.zeros((21, 28, 49), "f4")))),
    "tac_uint8": lambda d: _edit(d, _replace(T, _ds(np.zeros((21, 28, 50), "u1")))),
    "tac_declared_1e6x28x50": lambda d: _edit(d, _replace(T, _declared((10**6, 28, 50)))),
    "tac_out_of_range": lambda d: _edit(d, _replace(T, _ds(np.full((21, 28, 50), 300, "f4")))),
    "softlink_loop": lambda d: _edit(
        d, _replace(K, lambda g, n: g.__setitem__(n, h5py.SoftLink(f"/{K}")))
    ),
    "softlink_group_loop": lambda d: _edit(
        d,
        lambda f: (
            f.__delitem__("resampled"),
            f.__setitem__("resampled", h5py.SoftLink("/resampled")),
        ),
    ),
    "external_link": lambda d: _edit(
        d, _replace(T, lambda g, n: g.__setitem__(n, h5py.ExternalLink("/etc/hostname", "/x")))
    ),
    "no_modality": lambda d: _edit(
        d,
        lambda f: (
            f["resampled"].__delitem__("kinesthetic"),
            f["resampled"].__delitem__("tactile"),
            f.attrs.__setitem__("modalities", ""),
        ),
    ),
    "raw_frames_declared_1e7": lambda d: _edit(
        d, _replace("raw/tactile/frames", _declared((10**7, 28, 50), "u1"))
    ),
    "raw_t_s_string": lambda d: _edit(d, _replace("raw/servos/t_s", _ds("soon"))),
    "schema_version_abc": lambda d: _edit(d, _attr("schema_version", "abc")),
    "schema_version_huge": lambda d: _edit(d, _attr("schema_version", 10**15)),
    "format_other": lambda d: _edit(d, _attr("format", "not-haptic")),
    "huge_attribute": lambda d: _huge_attribute(d),
    "truncated": lambda d: d[: len(d) // 2],
    "not_hdf5_text": lambda d: b"hello\n",
    "empty_file": lambda d: b"",
}
#: cases a command reads without error, by design (documented in docs/dataset.md)
#: show draws what it can read: NaN, out-of-range tactile, or "no resampled arrays"
SHOW_READS = {"kin_nan", "tac_out_of_range", "no_modality"}
#: info reads attributes and shapes only, so it counts these as grasps (validate finds them)
INFO_READS = SHOW_READS


def build_grasp_cases(root: Path) -> dict[str, tuple[Path, str]]:
    """case -> (dataset directory holding good grasps and the bad file, bad file name)."""
    good = {
        f"{label}--good{i}-{label}.h5": _good_grasp_bytes(10 * i + k, label)
        for k, label in enumerate(("sponge", "ball"))
        for i in range(GOOD_PER_CLASS)
    }
    base = _good_grasp_bytes(99, "cube")
    out = {}
    for name, make in GRASP_CASES.items():
        d = root / "grasps" / name
        d.mkdir(parents=True)
        for fname, data in good.items():
            (d / fname).write_bytes(data)
        bad = f"cube--bad-{name}.h5"
        (d / bad).write_bytes(make(base))
        out[name] = (d, bad)
    return out


# --------------------------------------------------------------------------- packed files
def _pack_edit(src: Path, dst: Path, fn) -> None:
    shutil.copyfile(src, dst)
    with h5py.File(dst, "r+") as f:
        fn(f)


def _declare_rows(n: int):
    def fn(f):
        for name in list(f.keys()):
            if name == "manifest":
                continue
            shape = f[name].shape
            dtype = f[name].dtype
            del f[name]
            f.create_dataset(name, shape=(n, *shape[1:]), dtype=dtype, chunks=(1, *shape[1:]))
        for name in list(f["manifest"].keys()):
            del f["manifest"][name]
            f["manifest"].create_dataset(
                name, shape=(n,), dtype=h5py.string_dtype(), chunks=(1024,)
            )

    return fn


def _ids_only(n: int):
    def fn(f):
        del f["grasp_ids"]
        f.create_dataset("grasp_ids", shape=(n,), dtype=h5py.string_dtype(), chunks=(4096,))

    return fn


def _edit_row(f):
    k = f["kinesthetic"][()]
    k[0, 0, 0] += 1.0
    f["kinesthetic"][...] = k


def _row_sha(f):
    m = f["manifest/row_sha256"][()]
    m[0] = b"0" * 64
    f["manifest/row_sha256"][...] = m


def _short_labels(f):
    labels = f["labels"][()]
    del f["labels"]
    f.create_dataset("labels", data=labels[:-1])


def _ids_group(f):
    del f["grasp_ids"]
    f.create_group("grasp_ids")


def reseal_pack(f) -> None:
    """Recompute every digest of an open, edited packed file (its field and row SHA-256,
    fingerprint and header digest), as a forger would: the pack is self-consistent again."""
    import numpy as np

    from haptic.dataset import schema as S
    from haptic.dataset.arrays import data_field_digests, fingerprint_of, row_sha256_of
    from haptic.dataset.packcheck import (
        header_sha256,
        hex_digests,
        pack_field_digests,
        pack_row_sha256,
        raw_digest,
        read_columns,
    )

    c = read_columns(f)
    kin, tac = f[S.PACKED_KINESTHETIC][()], f[S.PACKED_TACTILE][()]
    field_sha, row_sha, data_hashes = [], [], []
    for i, uid in enumerate(c.ids):
        data = data_field_digests(
            uid,
            c.labels[i],
            c.sources[i],
            c.groups[i],
            kin[i] if c.has_k[i] else None,
            tac[i] if c.has_t[i] else None,
        )
        digests = data + pack_field_digests(c.files[i], c.file_sha[i], raw_digest(f, uid, ""))
        field_sha.append(hex_digests(digests))
        row_sha.append(pack_row_sha256(digests))
        data_hashes.append(row_sha256_of(data))
    m = f[S.GROUP_MANIFEST]
    for name, data in (
        (S.MANIFEST_ROW_SHA256, np.array(row_sha, dtype=object)),
        (S.MANIFEST_FIELD_SHA256, np.stack(field_sha)),
    ):
        del m[name]
        m.create_dataset(
            name, data=data, dtype=h5py.string_dtype() if data.dtype == object else None
        )
    f.attrs[S.ATTR_FINGERPRINT] = fingerprint_of(data_hashes)
    f.attrs[S.ATTR_HEADER_SHA256] = header_sha256(f)


def _escape_manifest(big: Path):
    def fn(f):
        names = f["manifest/file_name"][()]
        names[0] = b"../../../../etc/passwd"
        names[1] = big.name.encode()
        del f["manifest/file_name"]
        f["manifest"].create_dataset(
            "file_name", data=names.astype(object), dtype=h5py.string_dtype()
        )
        f.attrs["source_path"] = str(big.parent)
        # the names are what is under test, not the digests: a forger recomputes those
        reseal_pack(f)

    return fn


PACK_CASES = {
    "row_sha256_wrong": lambda big: _row_sha,
    "fingerprint_wrong": lambda big: _attr("fingerprint", "0" * 64),
    "data_edited": lambda big: _edit_row,
    "schema_version_abc": lambda big: _attr("schema_version", "abc"),
    "labels_short": lambda big: _short_labels,
    "grasp_ids_group": lambda big: _ids_group,
    "rows_declared_1e6": lambda big: _declare_rows(10**6),
    "ids_declared_1e8": lambda big: _ids_only(10**8),
}
#: cases info describes rather than refuses: none (it checks every row like the others)
PACK_INFO_READS: set[str] = set()


def build_pack_cases(root: Path, good_dir: Path) -> tuple[Path, dict[str, Path]]:
    from haptic.dataset.pack import pack_dataset

    d = root / "packs"
    d.mkdir(parents=True)
    good = d / "good.h5"
    pack_dataset(good_dir, good)
    src = root / "packsrc"
    src.mkdir()
    big = src / "huge--sparse.h5"
    with open(big, "wb") as fh:  # 20 GB that occupies nothing: reading it would
        fh.truncate(20 * 2**30)
    out = {}
    for name, make in PACK_CASES.items():
        p = d / f"{name}.h5"
        _pack_edit(good, p, make(big))
        out[name] = p
    p = d / "manifest_escapes.h5"
    _pack_edit(good, p, _escape_manifest(big))
    out["manifest_escapes"] = p
    raw = good.read_bytes()
    (d / "truncated.h5").write_bytes(raw[: len(raw) // 3])
    out["truncated"] = d / "truncated.h5"
    return good, out


# --------------------------------------------------------------------------- model bundles
def _retouch(state: dict, fn) -> dict:
    import copy

    st = copy.deepcopy(state)
    fn(st)
    return st


def _zip_bomb(p: Path, inflated: int = 256 * 2**20) -> None:
    with zipfile.ZipFile(p, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        with z.open("bomb/data.pkl", "w", force_zip64=True) as fh:
            block = bytes(2**20)
            for _ in range(inflated // len(block)):
                fh.write(block)


def _code_pickle(p: Path) -> None:

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned > pwned.txt",))

    _save_sealed({"format": "haptic-model-bundle", "x": Evil()}, p)


def _save_sealed(obj, p: Path) -> None:
    # sealed, so that each case reaches the check it is about, past the integrity seal
    from _sealed import torch_save_sealed

    torch_save_sealed(obj, p)


def _first_classifier(st, key="kinesthetic"):
    return st["base"][key]


BUNDLE_CASES = {
    "text_5_bytes": lambda p, st: p.write_bytes(b"hello"),
    "empty": lambda p, st: p.write_bytes(b""),
    "zip_bomb": lambda p, st: _zip_bomb(p),
    "pickled_code": lambda p, st: _code_pickle(p),
    "not_a_bundle": lambda p, st: _save_sealed({"a": 1}, p),
    "transform_state_empty": lambda p, st: _save_sealed(
        _retouch(st, lambda s: _first_classifier(s)["transform_state"].clear()), p
    ),
    "transform_state_shape": lambda p, st: _save_sealed(
        _retouch(
            st,
            lambda s: _first_classifier(s)["transform_state"].update(
                {
                    k: __import__("torch").zeros(3, 5)
                    for k in _first_classifier(s)["transform_state"]
                }
            ),
        ),
        p,
    ),
    "train_grasp_ids_int": lambda p, st: _save_sealed(
        _retouch(st, lambda s: s.__setitem__("train_grasp_ids", [1, 2, 3])), p
    ),
    "loglinear_weights_3": lambda p, st: _save_sealed(
        _retouch(
            st,
            lambda s: s["fusion"]["loglinear"].__setitem__("weights", __import__("torch").ones(3)),
        ),
        p,
    ),
    "net_tensor_shape": lambda p, st: _save_sealed(
        _retouch(
            st,
            # the first tensor with more than one row, cut to one (a 1-element tensor, such as
            # the nearest-neighbour network's temperature, would not change)
            lambda s: _first_classifier(s, "tactile")["nets"][0].update(
                [
                    next(
                        (k, v[:1])
                        for k, v in _first_classifier(s, "tactile")["nets"][0].items()
                        if v.dim() and len(v) > 1
                    )
                ]
            ),
        ),
        p,
    ),
    "classes_not_list": lambda p, st: _save_sealed(
        _retouch(st, lambda s: _first_classifier(s).__setitem__("classes", 7)), p
    ),
    "truncated": lambda p, st: p.write_bytes(p.with_name("good.pt").read_bytes()[:4000]),
}


def _tiny_preset():
    """The default preset cut to one epoch and one network: a real bundle in a second."""
    from dataclasses import replace

    from haptic.classify.presets import DEFAULT

    def cut(spec):
        return replace(
            spec, config=replace(spec.config, epochs=1, ensemble=1, min_steps_per_class=0.0)
        )

    return replace(
        DEFAULT,
        tactile=cut(DEFAULT.tactile),
        kinesthetic=cut(DEFAULT.kinesthetic),
        fusion=replace(DEFAULT.fusion, epochs=1),
    )


def build_bundle_cases(root: Path) -> tuple[Path, Path, dict[str, Path]]:
    """(good bundle, the toy dataset it predicts, case -> bundle)."""
    import torch
    from _classify_toy import toy_arrays, write_dataset

    from haptic.classify.bundle import save_bundle
    from haptic.classify.deploy import train_bundle
    from haptic.dataset.arrays import load_arrays

    d = root / "bundles"
    d.mkdir(parents=True)
    data = root / "toy"
    write_dataset(toy_arrays(2, 4, seed=0, tactile_classes=2), data)
    good = d / "good.pt"
    save_bundle(good, train_bundle(load_arrays(data), _tiny_preset(), train_per_class=None, seed=0))
    st = torch.load(good, weights_only=True)
    out = {}
    for name, make in BUNDLE_CASES.items():
        p = d / f"{name}.pt"
        make(p, st)
        out[name] = p
    return good, data, out


# --------------------------------------------------------------------------- running
def _invoke(args: list[str]) -> dict:
    from click.testing import CliRunner

    from haptic.cli import cli

    t0, c0 = time.perf_counter(), time.process_time()
    res = CliRunner().invoke(cli, [str(a) for a in args])
    out = {
        "args": [str(a) for a in args],
        "code": res.exit_code,
        "stdout": res.stdout,
        "stderr": res.stderr,
        "seconds": time.perf_counter() - t0,
        # what bounds the work; wall time on a shared machine measures the neighbours too
        "cpu_seconds": time.process_time() - c0,
    }
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        import traceback

        out["exception"] = "".join(traceback.format_exception(res.exception))[-2000:]
    return out


def run_all(work: Path) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    grasp_cases = build_grasp_cases(work)
    first_dir = next(iter(grasp_cases.values()))[0]
    good_dir = work / "gooddata"
    good_dir.mkdir()
    for p in first_dir.glob("*--good*.h5"):
        shutil.copy(p, good_dir / p.name)
    good_pack, pack_cases = build_pack_cases(work, good_dir)
    good_bundle, toy, bundle_cases = build_bundle_cases(work)
    results: dict[str, dict] = {"grasp": {}, "pack": {}, "bundle": {}}
    out = work / "out"
    out.mkdir()
    quick = ["--repeats", "1", "--train-per-class", "1"]
    for name, (d, bad) in grasp_cases.items():
        r = results["grasp"][name] = {"file": bad}
        r["validate"] = _invoke(["validate", d, "--no-resample-check"])
        r["info"] = _invoke(["info", d, "--json"])
        r["show"] = _invoke(["show", d, bad, "-o", out / f"{name}.png"])
        r["pack"] = _invoke(["pack", d, "-o", out / f"{name}.h5"])
        r["pack_skip"] = _invoke(
            ["pack", d, "-o", out / f"{name}-skip.h5", "--skip-invalid", "--json"]
        )
        r["train"] = _invoke(["train", d, "-o", out / f"{name}.pt"])
        r["evaluate"] = _invoke(["evaluate", d, *quick])
        r["predict"] = _invoke(["predict", good_bundle, d])
        r["predict_file"] = _invoke(["predict", good_bundle, d / bad])
        r["predict_skip"] = _invoke(["predict", good_bundle, d, "--skip-invalid", "--json"])
        r["left_behind"] = sorted(
            p.name
            for p in out.iterdir()
            if p.name.startswith(name + ".") or p.name.startswith(".tmp-")
        )
    with h5py.File(good_pack, "r") as f:
        some_id = f["grasp_ids"][0].decode()
    for name, p in pack_cases.items():
        r = results["pack"][name] = {"file": p.name}
        r["validate"] = _invoke(["validate", p])
        r["info"] = _invoke(["info", p, "--json"])
        if name == "manifest_escapes":
            continue  # its rows are intact: the other commands would read it like a good pack
        r["show"] = _invoke(["show", p, some_id, "-o", out / f"pack-{name}.png"])
        r["train"] = _invoke(["train", p, "-o", out / f"pack-{name}.pt"])
        r["evaluate"] = _invoke(["evaluate", p, *quick])
        r["predict"] = _invoke(["predict", good_bundle, p])
    results["pack"]["good"] = {
        "file": good_pack.name,
        "validate": _invoke(["validate", good_pack]),
        "info": _invoke(["info", good_pack, "--json"]),
    }
    for name, p in bundle_cases.items():
        results["bundle"][name] = {"file": p.name, "predict": _invoke(["predict", p, toy])}
    results["bundle"]["good"] = {
        "file": good_bundle.name,
        "predict": _invoke(["predict", good_bundle, toy]),
    }
    results["pwned"] = any(Path(x).exists() for x in ("pwned.txt", work / "pwned.txt"))
    return results


if __name__ == "__main__":
    os.environ.setdefault("COLUMNS", "200")
    work = Path(sys.argv[1])
    os.chdir(work.parent)
    t0 = time.perf_counter()
    res = run_all(work)
    res["seconds"] = time.perf_counter() - t0
    sys.stdout.write(json.dumps(res) + "\n")

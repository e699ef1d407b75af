"""Structure-level mutators of grasp files and packed files, through h5py.

Each takes the good file's bytes and a seeded ``random.Random`` and returns a
:class:`Mutant`. They make files a careless or hostile writer could make with plain h5py:
attribute values of the wrong type, huge, with NUL, markup or control characters; datasets
that declare huge shapes; links; extra groups; other schema versions; and, for packs,
columns rewritten with the row hashes and fingerprint left as they were.
"""

from __future__ import annotations

import io
import json
import random
from dataclasses import dataclass, field

import h5py
import numpy as np

from .hostile_text import Hostile, hostile_text

S_ATTRS = ("label", "uuid", "source", "session_id", "operator", "software_version", "modalities")
JSON_ATTRS = ("resample_json", "ep_json", "rig_json", "provenance_json", "notes_json")
K, T = "resampled/kinesthetic", "resampled/tactile"
RAW = (
    "raw/servos/t_s",
    "raw/servos/position_deg",
    "raw/potentiometers/t_s",
    "raw/potentiometers/angle_deg",
    "raw/tactile/frames",
    "raw/tactile/t_s",
    "raw/commands/t_s",
)
PACK_COLUMNS = ("labels", "groups", "sources", "grasp_ids", "manifest/file_name")
PACK_FLAGS = ("has_tactile", "has_kinesthetic")


@dataclass
class Mutant:
    data: bytes
    what: str
    hostile: Hostile | None = None
    #: what the mutation touched that only some commands read (e.g. "groups": evaluate)
    touches: set[str] = field(default_factory=set)


def _edit(data: bytes, fn, libver=None) -> bytes:
    buf = io.BytesIO(data)
    with h5py.File(buf, "r+", libver=libver) as f:
        fn(f)
    return buf.getvalue()


def _rebuilt_latest(data: bytes, fn) -> bytes:
    """A copy in the newest file format (dense attribute storage holds values over 64 KiB)."""
    src, buf = h5py.File(io.BytesIO(data), "r"), io.BytesIO()
    with src, h5py.File(buf, "w", libver="latest") as f:
        for k in src:
            src.copy(src[k], f, name=k)
        for k, v in src.attrs.items():
            f.attrs[k] = v
        fn(f)
    return buf.getvalue()


def _odd_value(rng: random.Random):
    """(value, description, hostile or None): an attribute value a writer should not write."""
    pick = rng.randrange(10)
    if pick < 4:
        h = hostile_text(rng)
        return h.value, h.describe(), h
    values = [
        (np.int64(7), "the integer 7"),
        (1.5, "the float 1.5"),
        (np.arange(3), "an array [0 1 2]"),
        (np.void(b"\xff\xfe\x00\x01"), "opaque bytes"),
        (np.array(b"lab\x00el", dtype="S6"), "bytes with an embedded NUL"),
        (np.array(b"\xff\xfeabc", dtype="S5"), "bytes that are not UTF-8"),
        (np.array(["a", "b"], dtype=h5py.string_dtype()), "an array of two strings"),
        ("", "an empty string"),
    ]
    v, d = rng.choice(values)
    return v, d, None


def _set_attr(f, path: str, name: str, value) -> None:
    obj = f[path]
    if name in obj.attrs:
        del obj.attrs[name]
    obj.attrs[name] = value


def _is_huge(value) -> bool:
    return isinstance(value, str) and len(value.encode("utf-8", "surrogatepass")) > 60_000


def _attr_mutant(data: bytes, path: str, name: str, value, what: str, h=None) -> Mutant:
    fn = lambda f: _set_attr(f, path, name, value)  # noqa: E731
    out = _rebuilt_latest(data, fn) if _is_huge(value) else _edit(data, fn)
    return Mutant(out, what, h)


# --------------------------------------------------------------------------- grasp files
def g_string_attr(data: bytes, rng: random.Random) -> Mutant:
    name = rng.choice(S_ATTRS)
    value, d, h = _odd_value(rng)
    return _attr_mutant(data, "/", name, value, f"attribute {name} = {d}", h)


def g_schema_version(data: bytes, rng: random.Random) -> Mutant:
    value = rng.choice(
        (0, 2, -1, 1.5, 1.0, "1", "abc", 10**15, np.array([1, 1]), np.float32("nan"), True)
    )
    return _attr_mutant(data, "/", "schema_version", value, f"schema_version = {value!r}")


def g_format(data: bytes, rng: random.Random) -> Mutant:
    value = rng.choice(("haptic-packed", "haptic-grasp ", "HAPTIC-GRASP", "", "[red]x[/red]"))
    return _attr_mutant(data, "/", "format", value, f"format = {value!r}")


def g_json_attr(data: bytes, rng: random.Random) -> Mutant:
    # the resampling counts decide what the reader allocates: drawn more often
    name = "resample_json" if rng.random() < 0.4 else rng.choice(JSON_ATTRS)
    with h5py.File(io.BytesIO(data), "r") as f:
        raw = f.attrs.get(name, "{}")
    doc = json.loads(raw if isinstance(raw, str) else raw.decode())
    h = None
    pick = 3 if name == "resample_json" and rng.random() < 0.5 else rng.randrange(9)
    if pick == 0:
        text, d = "{", "invalid JSON"
    elif pick == 1:
        text, d = "[" * 100_000 + "]" * 100_000, "JSON nested 100,000 deep"
    elif pick == 2:
        text, d = json.dumps([1, 2]), "a JSON list"
    elif pick == 3 and name == "resample_json":
        key = rng.choice(("tactile_steps", "kinesthetic_steps", "servo_samples", "tactile_frames"))
        value = rng.choice((100_000, 10**8, -1, 0, 1.5, "41", None))
        doc[key] = value
        text, d = json.dumps(doc), f"{key}: {value!r}"
    elif pick == 4:
        key = rng.choice(("grasp_number", "group", "files", "method"))
        value = rng.choice(("\u00b2", -1, 10**30, [1], {"a": 1}, None))
        doc[key] = value
        text, d = json.dumps(doc), f"{key}: {value!r}"
    else:
        h = hostile_text(rng)
        key = rng.choice(list(doc) or ["group"])
        doc[key] = h.value
        text, d = json.dumps(doc), f"{key}: {h.describe()}"
    return _attr_mutant(data, "/", name, text, f"attribute {name}: {d}", h)


def _declared(g, name, shape, dtype, chunks=None):
    g.create_dataset(
        name, shape=shape, dtype=dtype, chunks=chunks or (1, *shape[1:]), compression="gzip"
    )


def _replace_ds(f, path: str, make) -> None:
    parent, name = path.rsplit("/", 1)
    if name in f[parent]:
        del f[parent][name]
    make(f[parent], name)


def g_dataset(data: bytes, rng: random.Random) -> Mutant:
    path = rng.choice((K, T, *RAW))
    with h5py.File(io.BytesIO(data), "r") as f:
        if path not in f:
            return g_string_attr(data, rng)
        shape, dtype = f[path].shape, f[path].dtype
    pick = rng.randrange(10)
    n = 10 ** rng.choice((6, 7, 8, 9))
    if pick == 0:
        make, d = lambda g, k: _declared(g, k, (n, *shape[1:]), dtype), f"declared {n} rows"
    elif pick == 1:
        make = lambda g, k: g.create_dataset(k, data=np.full(shape, np.nan, "f4"))  # noqa: E731
        d = "all NaN"
    elif pick == 2:
        make, d = lambda g, k: g.create_dataset(k, data=np.float32(3.0)), "a scalar"
    elif pick == 3:
        make, d = lambda g, k: g.create_dataset(k, data="forty-one"), "a string"
    elif pick == 4:
        cut = tuple(max(0, s - 1) for s in shape)
        make, d = lambda g, k: g.create_dataset(k, data=np.zeros(cut, dtype)), f"shape {cut}"
    elif pick == 5:
        make, d = lambda g, k: g.create_dataset(k, data=np.zeros(shape, "f8")), "float64"
    elif pick == 6:

        def make(g, k):
            g.create_dataset(k, data=np.full(shape, 1e30, "f4") if dtype.kind == "f" else 0)

        d = "values 1e30"
    elif pick == 7:

        def make(g, k):
            with h5py.File(io.BytesIO(data), "r") as src:
                a = src[path][()]
            g.create_dataset(k, data=a[::-1].copy() if a.ndim else a)

        d = "reversed (non-monotonic times)"
    elif pick == 8:
        make, d = lambda g, k: g.__setitem__(k, h5py.SoftLink("/" + path)), "a soft link to itself"
    else:
        make = lambda g, k: g.__setitem__(k, h5py.ExternalLink("/etc/hostname", "/x"))  # noqa: E731
        d = "an external link to /etc/hostname"
    return Mutant(_edit(data, lambda f: _replace_ds(f, path, make)), f"dataset {path}: {d}")


#: (seed file's hash, paths) -> mutant: writing 10^6 x 16 zeros through gzip takes a second
#: per dataset, and a campaign draws the same few again
_ZEROS_CACHE: dict[tuple[int, tuple[str, ...]], bytes] = {}


def g_stored_zeros(data: bytes, rng: random.Random) -> Mutant:
    """Raw streams of 10^6 x 16 float64 zeros, stored (not only declared): a few KB gzipped
    each; one of them, or every one (the per-file total the limits must bound)."""
    paths = (rng.choice(RAW),) if rng.random() < 0.5 else RAW
    key = (hash(data), paths)
    if key not in _ZEROS_CACHE:

        def make(g, k):
            d = g.create_dataset(
                k, shape=(10**6, 16), dtype="f8", chunks=(2**16, 16), compression="gzip"
            )
            block = np.zeros((2**16, 16), "f8")
            for i in range(0, 10**6, 2**16):
                d[i : i + 2**16] = block[: 10**6 - i]

        def fn(f):
            for path in paths:
                _replace_ds(f, path, make)

        _ZEROS_CACHE[key] = _edit(data, fn)
    what = paths[0] if len(paths) == 1 else f"all {len(paths)} raw streams"
    return Mutant(_ZEROS_CACHE[key], f"dataset {what}: 10^6 x 16 zeros")


def g_structure(data: bytes, rng: random.Random) -> Mutant:
    pick = rng.randrange(6)
    if pick == 0:

        def fn(f):
            del f["resampled"]
            f["resampled"] = h5py.SoftLink("/resampled")

        d = "group resampled a soft link to itself"
    elif pick == 1:

        def fn(f):
            g = f
            for i in range(200):
                g = g.create_group(f"n{i}")

        d = "200 nested groups"
    elif pick == 2:

        def fn(f):
            f["resampled"]["extra"] = f[K]
            f.create_group("resampled/more")

        d = "extra hard link and group under resampled"
    elif pick == 3:
        target = rng.choice(("resampled", "raw", K, T, "raw/tactile"))

        def fn(f):
            del f[target]

        d = f"{target} deleted"
    elif pick == 4:

        def fn(f):
            f[T] = f[K] if T not in f else f[T]
            del f[K]
            f[K] = h5py.SoftLink("/" + T)

        d = "kinesthetic a link to tactile"
    else:

        def fn(f):
            for i in range(2000):
                f.attrs[f"extra_{i}"] = i

        d = "2000 extra attributes"
    return Mutant(_edit(data, fn), d)


GRASP_MUTATORS = (
    (g_string_attr, 4),
    (g_json_attr, 3),
    (g_schema_version, 1),
    (g_format, 1),
    (g_dataset, 4),
    (g_stored_zeros, 1),
    (g_structure, 2),
)


# --------------------------------------------------------------------------- packed files
def p_column(data: bytes, rng: random.Random) -> Mutant:
    """A column rewritten as h5py writes it; row hashes and fingerprint left as they are."""
    col = rng.choice(PACK_COLUMNS)
    with h5py.File(io.BytesIO(data), "r") as f:
        values = [v.decode() if isinstance(v, bytes) else str(v) for v in f[col][()]]
    before = list(values)
    h = None
    pick = rng.randrange(4)
    i = rng.randrange(len(values))
    if pick == 0:
        values = [values[0]] * len(values)
        d = f"every row's {col} set to the first row's"
    elif pick == 1:
        values = values[::-1]
        d = f"{col} reversed"
    elif pick == 2:
        values[i] = values[(i + 1) % len(values)]
        d = f"row {i}'s {col} copied from row {(i + 1) % len(values)}"
    else:
        h = hostile_text(rng)
        values[i] = h.value
        d = f"row {i}'s {col} = {h.describe()}"

    def fn(f):
        parent, name = col.rsplit("/", 1) if "/" in col else ("/", col)
        del f[parent][name]
        f[parent].create_dataset(
            name, data=np.array(values, dtype=object), dtype=h5py.string_dtype()
        )

    # a rewrite that leaves every value as it was (all sources "virtual") changes nothing
    return Mutant(_edit(data, fn), d, h, touches={col} if values != before else set())


def p_flags(data: bytes, rng: random.Random) -> Mutant:
    col = rng.choice(PACK_FLAGS)
    i = rng.randrange(5)

    def fn(f):
        a = f[col][()]
        a[i % len(a)] = not a[i % len(a)]
        f[col][...] = a

    return Mutant(_edit(data, fn), f"{col}[{i}] flipped", touches={col})


def p_payload(data: bytes, rng: random.Random) -> Mutant:
    col = rng.choice(("kinesthetic", "tactile"))
    delta = rng.choice((1.0, 1e-3, -50.0))

    def fn(f):
        a = f[col][()]
        idx = tuple(rng.randrange(s) for s in a.shape)
        a[idx] += delta
        f[col][...] = a

    return Mutant(_edit(data, fn), f"one {col} value changed by {delta}", touches={col})


def p_attr(data: bytes, rng: random.Random) -> Mutant:
    name = rng.choice(("fingerprint", "schema_version", "grasps", "format", "raw_streams_included"))
    value = rng.choice((0, -1, 10**12, 1.5, "abc", "0" * 64, True, np.arange(2)))
    if rng.random() < 0.3:
        h = hostile_text(rng)
        return _attr_mutant(data, "/", name, h.value, f"attribute {name} = {h.describe()}", h)
    return _attr_mutant(data, "/", name, value, f"attribute {name} = {value!r}")


def p_rows(data: bytes, rng: random.Random) -> Mutant:
    """The first row duplicated in every column, its hash copied, the fingerprint recomputed."""
    from haptic.dataset.arrays import fingerprint_of

    def fn(f):
        for name in (
            "grasp_ids",
            "labels",
            "sources",
            "groups",
            "kinesthetic",
            "tactile",
            *PACK_FLAGS,
        ):
            _append_first(f, name)
        for name in ("file_name", "file_sha256", "row_sha256"):
            _append_first(f, f"manifest/{name}")
        f.attrs["fingerprint"] = fingerprint_of(
            [v.decode() if isinstance(v, bytes) else v for v in f["manifest/row_sha256"][()]]
        )
        f.attrs["grasps"] = len(f["grasp_ids"])

    return Mutant(_edit(data, fn), "row 0 duplicated, fingerprint recomputed", touches={"rows"})


def _append_first(f, name: str) -> None:
    a = f[name][()]
    a = np.concatenate([a, a[:1]])
    parent, leaf = name.rsplit("/", 1) if "/" in name else ("/", name)
    attrs = dict(f[name].attrs)
    del f[parent][leaf]
    if a.dtype == object:
        d = f[parent].create_dataset(leaf, data=a, dtype=h5py.string_dtype())
    else:
        d = f[parent].create_dataset(leaf, data=a, compression="gzip")
    for k, v in attrs.items():
        d.attrs[k] = v


def p_declared(data: bytes, rng: random.Random) -> Mutant:
    name = rng.choice(("grasp_ids", "labels", "kinesthetic", "tactile", "manifest/row_sha256"))
    n = 10 ** rng.choice((6, 8))

    def fn(f):
        shape, dtype = f[name].shape, f[name].dtype
        parent, leaf = name.rsplit("/", 1) if "/" in name else ("/", name)
        del f[parent][leaf]
        _declared(f[parent], leaf, (n, *shape[1:]), dtype, chunks=(min(n, 1024), *shape[1:]))

    return Mutant(_edit(data, fn), f"{name} declares {n} rows")


PACK_MUTATORS = (
    (p_column, 5),
    (p_flags, 1),
    (p_payload, 2),
    (p_attr, 2),
    (p_rows, 1),
    (p_declared, 1),
    (g_structure, 1),
)


def pick(mutators, rng: random.Random):
    fns, weights = zip(*mutators, strict=True)
    return rng.choices(fns, weights=weights)[0]

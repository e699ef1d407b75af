"""A packed file with any byte of its payload changed is refused by every command that loads it.

The mutants flip one byte inside the stored data of every dataset of a small pack (located
from HDF5's own storage metadata) and inside every string of its global heaps (where the
ids, labels, sources, groups and manifest strings live), then run validate, info, show,
predict, train and evaluate on each, in-process.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io
from click.testing import CliRunner

from haptic.cli import cli
from haptic.dataset import schema as S
from haptic.dataset.pack import pack_dataset
from haptic.dataset.packcheck import read_columns
from haptic.dataset.store import DatasetStore
from haptic.dataset.synthetic import synthetic_grasp

sys.path.insert(0, str(Path(__file__).resolve().parent))


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("packint")


@pytest.fixture(scope="module")
def source(work) -> Path:
    store = DatasetStore(work / "d")
    for i in range(3):
        store.write(synthetic_grasp(("ball", "cup")[i % 2], seed=i, with_tactile=i != 2))
    return store.path


@pytest.fixture(scope="module")
def good(work, source) -> Path:
    out = work / "good.h5"
    pack_dataset(source, out, raw=True)
    return out


@pytest.fixture(scope="module")
def bundle(work) -> Path:
    from _classify_toy import toy_arrays, write_dataset
    from _hostile import _tiny_preset

    from haptic.classify.bundle import save_bundle
    from haptic.classify.deploy import train_bundle
    from haptic.dataset.arrays import load_arrays

    data = work / "toy"
    write_dataset(toy_arrays(2, 3, seed=0), data)
    out = work / "toy.pt"
    save_bundle(out, train_bundle(load_arrays(data), _tiny_preset(), train_per_class=None, seed=0))
    return out


def _commands(pack: Path, bundle: Path, out: Path) -> dict[str, list[str]]:
    return {
        "validate": ["validate", str(pack)],
        "info": ["info", str(pack), "--json"],
        "show": ["show", str(pack), "-o", str(out / "x.png")],
        "predict": ["predict", str(bundle), str(pack)],
        "train": ["train", str(pack), "-o", str(out / "m.pt"), "--preset", "nearest"],
        "evaluate": ["evaluate", str(pack), "--repeats", "1", "--train-per-class", "1"],
    }


def _refused(args: list[str], name: str) -> str:
    r = CliRunner().invoke(cli, args)
    assert r.exception is None or isinstance(r.exception, SystemExit), (args, r.exception)
    assert r.exit_code == 1, (args, r.output[-600:])
    assert "Traceback" not in r.output
    if args[0] == "validate":
        return r.stdout
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and name in lines[0], lines
    return lines[0]


# --------------------------------------------------------------------------- where the bytes are
def _storage(path: Path) -> list[tuple[str, int, int]]:
    """(dataset, file offset, stored bytes) of every stored block of every dataset."""
    out: list[tuple[str, int, int]] = []

    def visit(name, obj):
        if not isinstance(obj, h5py.Dataset):
            return
        if obj.chunks is None:
            off = obj.id.get_offset()
            if off is not None:
                out.append((name, off, obj.id.get_storage_size()))
        else:
            for k in range(obj.id.get_num_chunks()):
                info = obj.id.get_chunk_info(k)
                out.append((f"{name}#{k}", info.byte_offset, info.size))

    with h5py.File(path, "r") as f:
        f.visititems(visit)
    return out


def _heap_objects(data: bytes) -> list[tuple[int, int]]:
    """(offset, size) of every object of every global heap collection (the vlen strings)."""
    out = []
    pos = data.find(b"GCOL")
    while pos >= 0:
        size = int.from_bytes(data[pos + 8 : pos + 16], "little")
        p, end = pos + 16, pos + size
        while p + 16 <= end:
            index = int.from_bytes(data[p : p + 2], "little")
            osize = int.from_bytes(data[p + 8 : p + 16], "little")
            if index == 0:  # the free space closes the collection
                break
            out.append((p + 16, osize))
            p += 16 + (osize + 7) // 8 * 8
        pos = data.find(b"GCOL", pos + 4)
    return out


def _mutants(good: Path, d: Path) -> dict[str, Path]:
    data = good.read_bytes()
    spots: dict[str, int] = {}
    first_raw = _first_raw(good)
    for name, off, size in _storage(good):
        # raw streams: three kinds of raw dataset of one grasp (they are all hashed alike)
        if name.startswith(f"{S.PACKED_RAW}/") and not any(
            name.startswith(f"{S.PACKED_RAW}/{first_raw}/{x}") for x in _RAW_SAMPLED
        ):
            continue
        spots[name] = off + size // 2
    for k, (off, size) in enumerate(_heap_objects(data)):
        if size:
            spots[f"heap{k}"] = off + size // 2
    out = {}
    for key, at in spots.items():
        b = bytearray(data)
        b[at] ^= 0x01
        p = d / f"m{len(out)}.h5"
        p.write_bytes(bytes(b))
        out[key] = p
    return out


_RAW_SAMPLED = ("tactile/frames", "servos/t_s", "potentiometers/counts")


def _first_raw(good: Path) -> str:
    with h5py.File(good, "r") as f:
        return sorted(f[S.PACKED_RAW].keys())[0]


# --------------------------------------------------------------------------- the tests
def test_good_pack_is_read_by_every_command(good, bundle, work):
    out = work / "good-out"
    out.mkdir()
    for name, args in _commands(good, bundle, out).items():
        if name in ("train", "evaluate"):
            continue  # training is covered elsewhere; here the pack must only load
        r = CliRunner().invoke(cli, args)
        assert r.exit_code == 0, (name, r.output[-600:])


def test_any_flipped_payload_byte_is_refused_by_every_command(good, bundle, work):
    d = work / "mutants"
    d.mkdir()
    mutants = _mutants(good, d)
    regions = {k.split("#")[0] for k in mutants}
    # every payload dataset of the pack is hit, and the strings in the heap
    for name in (*S.PACKED_DATA_FIELDS, "manifest/field_sha256", "manifest/row_sha256"):
        assert name in regions, (name, sorted(regions))
    assert any(k.startswith("raw/") for k in regions)
    assert sum(k.startswith("heap") for k in mutants) >= 7 * 3  # 7 string columns x 3 rows
    assert sum(k.startswith("raw/") for k in regions) == len(_RAW_SAMPLED)
    out = work / "mut-out"
    out.mkdir()
    for key, p in mutants.items():
        for cmd, args in _commands(p, bundle, out).items():
            try:
                _refused(args, p.name)
            except AssertionError as exc:
                raise AssertionError(f"{key} ({p.name}), {cmd}: {exc}") from None


def _rewrite(path: Path, edit) -> None:
    """Edit the columns of a pack, then recompute every digest and the fingerprint, as a
    forger (or a buggy tool) would: the pack is self-consistent again."""
    from _hostile import reseal_pack

    with h5py.File(path, "r+") as f:
        c = read_columns(f)
        kin, tac = f[S.PACKED_KINESTHETIC][()], f[S.PACKED_TACTILE][()]
        edit(c, kin, tac)
        vlen = h5py.string_dtype("utf-8")
        for name, values in (
            (S.PACKED_GRASP_IDS, c.ids),
            (S.PACKED_LABELS, c.labels),
            (S.PACKED_SOURCES, c.sources),
            (S.PACKED_GROUPS, c.groups),
            (f"{S.GROUP_MANIFEST}/{S.MANIFEST_FILES}", c.files),
            (f"{S.GROUP_MANIFEST}/{S.MANIFEST_FILE_SHA256}", c.file_sha),
        ):
            del f[name]
            f.create_dataset(name, data=np.array(values, dtype=object), dtype=vlen)
        f[S.PACKED_HAS_KINESTHETIC][...] = c.has_k
        f[S.PACKED_HAS_TACTILE][...] = c.has_t
        f[S.PACKED_KINESTHETIC][...] = kin
        f[S.PACKED_TACTILE][...] = tac
        reseal_pack(f)


def test_a_forged_consistent_pack_still_loads(good, work):
    """The rewriting helper below is sound: with nothing edited, the pack still loads."""
    p = work / "same.h5"
    p.write_bytes(good.read_bytes())
    _rewrite(p, lambda c, kin, tac: None)
    r = CliRunner().invoke(cli, ["info", str(p), "--json"])
    assert r.exit_code == 0, r.output


def test_edited_groups_are_refused_naming_row_and_field(good, bundle, work):
    p = work / "groups.h5"
    p.write_bytes(good.read_bytes())
    with h5py.File(p, "r+") as f:
        g = f[S.PACKED_GROUPS][()]
        g[1] = b"someone-else/7"
        del f[S.PACKED_GROUPS]
        f.create_dataset(S.PACKED_GROUPS, data=g.astype(object), dtype=h5py.string_dtype())
        uid = f[S.PACKED_GRASP_IDS][1].decode()
    out = work / "groups-out"
    out.mkdir()
    for cmd, args in _commands(p, bundle, out).items():
        line = _refused(args, p.name)
        assert "pack.hash_mismatch" in line, (cmd, line)
        if cmd != "validate":
            assert f"row 1 (grasp {uid})" in line and "groups does not match" in line, line


def test_duplicated_row_with_recomputed_hashes_is_refused_everywhere(good, bundle, work):
    p = work / "dup.h5"
    p.write_bytes(good.read_bytes())

    def duplicate_row_0(c, kin, tac):
        for col in (c.ids, c.labels, c.sources, c.groups, c.files, c.file_sha):
            col[1] = col[0]
        c.has_k[1], c.has_t[1] = c.has_k[0], c.has_t[0]
        kin[1], tac[1] = kin[0], tac[0]

    with h5py.File(p, "r+") as f:  # the raw streams belong to ids; drop the orphan
        uid1 = f[S.PACKED_GRASP_IDS][1].decode()
        del f[f"{S.PACKED_RAW}/{uid1}"]
    _rewrite(p, duplicate_row_0)
    out = work / "dup-out"
    out.mkdir()
    for cmd, args in _commands(p, bundle, out).items():
        assert "duplicate.uuid" in _refused(args, p.name), cmd


def test_an_older_pack_is_refused_with_a_hint_to_pack_again(good, bundle, work):
    p = work / "v1.h5"
    p.write_bytes(good.read_bytes())
    with h5py.File(p, "r+") as f:
        f.attrs[S.ATTR_SCHEMA_VERSION] = 1
    out = work / "v1-out"
    out.mkdir()
    for cmd, args in _commands(p, bundle, out).items():
        line = _refused(args, p.name)
        assert "schema.old_pack" in line and "haptic pack" in line, (cmd, line)


def test_control_characters_in_a_pack_are_refused(good, bundle, work):
    p = work / "esc.h5"
    p.write_bytes(good.read_bytes())

    def escape_label(c, kin, tac):
        c.labels[0] = "ball\x1b[2J"

    _rewrite(p, escape_label)
    out = work / "esc-out"
    out.mkdir()
    for cmd, args in _commands(p, bundle, out).items():
        assert "text.control" in _refused(args, p.name), cmd


def _set_attr(path: Path, name: str, value) -> None:
    with h5py.File(path, "r+") as f:
        f.attrs[name] = value


@pytest.mark.parametrize(
    "attr, value, code",
    [
        (S.ATTR_LABEL, np.bytes_(b"ba\x00ll"), "name.control"),
        (S.ATTR_UUID, np.bytes_(b"12\x0034"), "text.control"),
    ],
)
def test_pack_refuses_a_nul_in_a_label_or_id_in_one_line(work, attr, value, code):
    d = work / f"nul-{attr}"
    store = DatasetStore(d)
    store.write(synthetic_grasp("ball", seed=0))
    bad = store.write(synthetic_grasp("cup", seed=1))
    _set_attr(bad, attr, value)
    line = _refused(["pack", str(d), "-o", str(work / f"nul-{attr}.h5")], bad.name)
    assert code in line and "'\\x00'" in line, line
    assert not (work / f"nul-{attr}.h5").exists()
    r = CliRunner().invoke(
        cli, ["pack", str(d), "-o", str(work / f"nul-{attr}-skip.h5"), "--skip-invalid"]
    )
    assert r.exit_code == 0 and bad.name in r.stderr, r.output
    _refused(["train", str(d), "-o", str(work / "nul.pt"), "--preset", "nearest"], bad.name)
    assert code in _refused(["validate", str(d), "--no-resample-check"], bad.name)


def test_pack_refuses_a_nul_in_a_group_in_one_line(work):
    d = work / "nul-group"
    store = DatasetStore(d)
    store.write(synthetic_grasp("ball", seed=0))
    g = synthetic_grasp("cup", seed=1)
    g.provenance = {**(g.provenance or {}), "group": "cup/\x001"}
    bad = store.write(g)
    line = _refused(["pack", str(d), "-o", str(work / "nul-group.h5")], bad.name)
    assert "text.control" in line and "group" in line, line


# --------------------------------------------------------------------------- import lhf budget
def _tag(mdtype: int, nbytes: int) -> bytes:
    return struct.pack("<II", mdtype, nbytes)


def _pad8(b: bytes) -> bytes:
    return b + bytes(-len(b) % 8)


def _mat_v5_zeros(path: Path, var: str, dims: tuple[int, ...], data_mib: int) -> None:
    """A compressed level 5 .mat file whose double variable ``var`` declares ``dims`` and
    inflates to ``data_mib`` MiB of zeros. The zlib stream is built from one compressed MiB
    repeated (each MiB ends in a full flush, so its bytes do not depend on what came
    before): a 1 GB variable is written in well under a second and ~1 MB."""
    data_bytes = data_mib * 2**20
    name = var.encode()
    head = _tag(6, 8) + struct.pack("<II", 6, 0)  # array flags: mxDOUBLE_CLASS
    head += _tag(5, 4 * len(dims)) + _pad8(struct.pack(f"<{len(dims)}i", *dims))
    head += _tag(1, len(name)) + _pad8(name)
    head += _tag(9, data_bytes)  # miDOUBLE
    matrix = _tag(14, len(head) + data_bytes) + head
    c = zlib.compressobj(9)
    start = c.compress(matrix) + c.flush(zlib.Z_FULL_FLUSH)
    block = bytes(2**20)
    one = c.compress(block) + c.flush(zlib.Z_FULL_FLUSH)
    assert c.compress(block) + c.flush(zlib.Z_FULL_FLUSH) == one
    adler = zlib.adler32(matrix)
    for _ in range(data_mib):
        adler = zlib.adler32(block, adler)
    # a final empty stored block, then the zlib trailer
    body = start + one * data_mib + b"\x01\x00\x00\xff\xff" + struct.pack(">I", adler)
    header = b"MATLAB 5.0 MAT-file, written by a test".ljust(116, b" ") + bytes(8)
    header += struct.pack("<H", 0x0100) + b"IM"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(header + _tag(15, len(body)) + body)


def test_the_crafted_mat_writer_is_read_by_scipy(tmp_path):
    p = tmp_path / "small.mat"
    _mat_v5_zeros(p, "frames2", (4, 8, 8192), 2)
    a = scipy.io.loadmat(p)["frames2"]
    assert a.shape == (4, 8, 8192) and a.dtype == np.float64 and not a.any()


#: the import's peak resident memory on a bomb (the process itself needs ~150 MB)
MAX_IMPORT_RSS_BYTES = 400 * 2**20
_MEASURE = """
import json, resource, subprocess, sys
p = subprocess.run(sys.argv[1:], capture_output=True, text=True, timeout=600)
print(json.dumps({"code": p.returncode, "stdout": p.stdout, "stderr": p.stderr,
                  "rss_kib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}))
"""


@pytest.mark.parametrize(
    "dims, reason",
    [
        ((64, 32, 65536), "frames2 has shape (64, 32, 65536), expected (50, 28, 21)"),
        # the dimensions are right, but its data runs on: bounded by counting, not trusting
        ((50, 28, 21), "frames2 inflates to more than"),
    ],
)
def test_import_lhf_refuses_a_mat_bomb_before_inflating_it(tmp_path, dims, reason):
    src = tmp_path / "lhf"
    (src / "Kinesthetic-Data" / "cube_").mkdir(parents=True)
    scipy.io.savemat(
        src / "Kinesthetic-Data" / "cube_" / "cube_1.mat", {"datos2": np.ones((4, 41))}
    )
    bomb = src / "Tactile_Data_Norm" / "cube_" / "cube_1.mat"
    _mat_v5_zeros(bomb, "frames2", dims, 1024)  # 1 GiB inflated, ~1 MB on disk
    assert bomb.stat().st_size < 2 * 2**20
    cmd = [sys.executable, "-m", "haptic", "import", "lhf", str(src), "-o", str(tmp_path / "d")]
    proc = subprocess.run(
        [sys.executable, "-c", _MEASURE, *cmd, "--json"],
        capture_output=True,
        text=True,
        timeout=900,
    )
    res = json.loads(proc.stdout)
    assert res["code"] == 0 and "Traceback" not in res["stderr"], res["stderr"][-2000:]
    report = json.loads(res["stdout"])
    assert report["imported"] == 1 and report["kinesthetic_only"] == 1, report
    skipped = {s["path"]: s["reason"] for s in report["skipped"]}
    assert reason in skipped["Tactile_Data_Norm/cube_/cube_1.mat"], skipped
    assert res["rss_kib"] * 1024 < MAX_IMPORT_RSS_BYTES, res["rss_kib"]


def test_import_lhf_skips_a_v73_file_without_reading_it(tmp_path):
    src = tmp_path / "lhf"
    kdir = src / "Kinesthetic-Data" / "cube_"
    kdir.mkdir(parents=True)
    with h5py.File(kdir / "cube_1.mat", "w", userblock_size=512) as f:
        f.create_dataset("datos2", data=np.ones((41, 4)))
    with open(kdir / "cube_1.mat", "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file".ljust(128, b" "))
    scipy.io.savemat(kdir / "cube_2.mat", {"datos2": np.ones((4, 41))})
    r = CliRunner().invoke(cli, ["import", "lhf", str(src), "-o", str(tmp_path / "d"), "--json"])
    assert r.exit_code == 0, r.output
    report = json.loads(r.stdout)
    skipped = {s["path"]: s["reason"] for s in report["skipped"]}
    assert "v7.3" in skipped["Kinesthetic-Data/cube_/cube_1.mat"] and report["imported"] == 1

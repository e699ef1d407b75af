"""The checked reader's guards and budgets: damaged metadata, files that declare far more than
they store, counts in attributes, long strings, and raw streams that validate calls errors.

Every reading command must answer such a file with one line and exit 1 (or, where the file
is valid, its right output), never a traceback; memory is measured from outside, as the
peak resident size of the command run in a child process (os.wait4), never by timing.
"""

from __future__ import annotations

import io
import json
import os
import random
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _hostile as H  # noqa: E402
from _peak import LAUNCHER  # noqa: E402

from haptic.cli import cli  # noqa: E402

MAX_RSS_BYTES = 2**30
HAPTIC = [sys.executable, "-m", "haptic"]
BAD = "cube--bad.h5"


# --------------------------------------------------------------------------- generators
def _heap_length_damaged(data: bytes) -> bytes:
    """The first global heap's first object claims 2^40 bytes: its strings cannot be read."""
    b = bytearray(data)
    i = b.find(b"GCOL")
    assert i > 0, "no global heap in the file"
    b[i + 24 : i + 32] = (2**40).to_bytes(8, "little")
    return bytes(b)


def _flipped(data: bytes, seed: int, flips: int = 100) -> bytes:
    rng, b = random.Random(seed), bytearray(data)
    for _ in range(flips):
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    return bytes(b)


def _resample_json(**changes):
    def fn(f):
        params = json.loads(f.attrs["resample_json"])
        params.update(changes)
        f.attrs["resample_json"] = json.dumps(params)

    return fn


def _raw_everywhere(f):
    # every raw dataset at (10^6, 16) float64 of gzipped zeros: each under the per-dataset
    # limit (128 MB), 2.2 GB together, in a file of ~2 MB
    zeros = np.zeros((10**6, 16))
    for group in list(f["raw"].keys()):
        for name in list(f["raw"][group].keys()):
            del f["raw"][group][name]
            f["raw"][group].create_dataset(name, data=zeros, chunks=(2**16, 16), compression="gzip")


def _long_label(data: bytes) -> bytes:
    # a 10 MB attribute needs the dense attribute storage of a newer file format
    src, buf = h5py.File(io.BytesIO(data), "r"), io.BytesIO()
    with src, h5py.File(buf, "w", libver="latest") as f:
        for k in src:
            src.copy(src[k], f, name=k)
        for k, v in src.attrs.items():
            f.attrs[k] = v
        f.attrs["label"] = "x" * 10**7
    return buf.getvalue()


def _raw_edit(path: str, change):
    def fn(f):
        a = f[path][()]
        change(a)
        f[path][...] = a

    return fn


def _raw_nan(a):
    a[5, 0] = np.nan


def _raw_time_back(a):
    a[6] = a[4]


@pytest.fixture(scope="module")
def good_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("good")
    for k, label in enumerate(("sponge", "ball")):
        for i in range(3):
            (d / f"{label}--g{i}-{label}.h5").write_bytes(H._good_grasp_bytes(10 * i + k, label))
    return d


@pytest.fixture(scope="module")
def cube() -> bytes:
    return H._good_grasp_bytes(99, "cube")


def _dataset_with(good_dir: Path, tmp: Path, bad: bytes) -> Path:
    d = tmp / "data"
    shutil.copytree(good_dir, d)
    (d / BAD).write_bytes(bad)
    return d


# --------------------------------------------------------------------------- running
def _invoke(args) -> tuple[int, str, str]:
    res = CliRunner().invoke(cli, [str(a) for a in args])
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        import traceback

        pytest.fail("".join(traceback.format_exception(res.exception))[-3000:])
    return res.exit_code, res.stdout, res.stderr


def _one_line(args, *names: str) -> str:
    code, out, err = _invoke(args)
    assert "Traceback" not in out + err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 1 and len(lines) == 1, (args, code, out[-500:], lines)
    assert lines[0].startswith("error: "), lines
    for n in names:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def _child(args, cwd: Path) -> tuple[int, str, str, int]:
    """(exit code, stdout, stderr, peak RSS in bytes) of ``haptic ARGS`` in a child process."""
    out, err = cwd / "child.out", cwd / "child.err"
    with open(out, "w") as fo, open(err, "w") as fe:
        proc = subprocess.Popen(
            [sys.executable, "-c", LAUNCHER, str(cwd / "child.rss"), *HAPTIC, *map(str, args)],
            stdout=fo,
            stderr=fe,
            cwd=cwd,
            env={**os.environ, "COLUMNS": "200"},
        )
        # a hang detector only (generous): the child is killed, the test then fails on it
        timer = threading.Timer(900, proc.kill)
        timer.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        finally:
            timer.cancel()
        proc.returncode = os.waitstatus_to_exitcode(status)
    del usage  # the launcher's own figure holds the test process's size (see tests/_peak.py)
    return proc.returncode, out.read_text(), err.read_text(), int((cwd / "child.rss").read_text())


# --------------------------------------------------------------------------- damage
@pytest.fixture(scope="module")
def damaged_pack(good_dir, tmp_path_factory) -> Path:
    from haptic.dataset.pack import pack_dataset

    d = tmp_path_factory.mktemp("pack")
    pack_dataset(good_dir, d / "good.h5")
    p = d / "damaged.h5"
    p.write_bytes(_heap_length_damaged((d / "good.h5").read_bytes()))
    return p


@pytest.mark.parametrize("command", ["info", "show", "train", "evaluate", "predict"])
def test_a_pack_whose_string_heap_is_damaged_is_one_line(damaged_pack, tmp_path, command):
    args = {
        "info": ["info", damaged_pack],
        "show": ["show", damaged_pack, "-o", tmp_path / "x.png"],
        "train": ["train", damaged_pack, "-o", tmp_path / "x.pt"],
        "evaluate": ["evaluate", damaged_pack, "--repeats", "1", "--train-per-class", "1"],
        "predict": ["predict", "lhf", damaged_pack],
    }[command]
    _one_line(args, str(damaged_pack), "[file.damaged]")
    assert not list(tmp_path.iterdir())


def _reference_length_damaged(data: bytes) -> bytes:
    """A variable-length string's reference (length, heap address, index) that points at the
    first global heap claims 2^30 characters: HDF5 sizes its buffer from that length."""
    b = bytearray(data)
    heap = b.find(b"GCOL")
    ref = b.find(heap.to_bytes(8, "little"))
    assert 4 <= ref < heap, "no reference to the global heap before it"
    b[ref - 4 : ref] = (2**30).to_bytes(4, "little")
    return bytes(b)


@pytest.mark.parametrize("command", ["info", "validate"])
def test_a_string_reference_that_claims_a_gigabyte_costs_no_gigabyte(good_dir, tmp_path, command):
    from haptic.dataset.pack import pack_dataset

    pack_dataset(good_dir, tmp_path / "good.h5")
    p = tmp_path / "ref.h5"
    p.write_bytes(_reference_length_damaged((tmp_path / "good.h5").read_bytes()))
    code, out, err, peak = _child([command, p], tmp_path)
    assert code == 1 and "Traceback" not in out + err
    assert "file.damaged" in out + err
    assert peak < 400 * 2**20, peak


def test_a_grasp_whose_string_heap_is_damaged_is_one_line(good_dir, cube, tmp_path):
    d = _dataset_with(good_dir, tmp_path, _heap_length_damaged(cube))
    for args in (
        ["predict", "lhf", d],
        ["predict", "lhf", d / BAD],
        ["train", d, "-o", tmp_path / "x.pt"],
        ["info", d / BAD],
    ):
        _one_line(args, BAD)
    code, out, err = _invoke(["predict", "lhf", d, "--skip-invalid", "--json"])
    assert code == 0 and BAD in err and json.loads(out)["grasps"]


#: seeds of 100 bit flips that gave h5py's RuntimeError ("bad heap free list", "bad symbol
#: table", "wrong B-tree signature"), OSError or OverflowError tracebacks in show, export
#: and pack of a grasp file
FLIP_SEEDS = (2, 4, 6, 12, 18, 20, 28, 32, 36)


@pytest.mark.parametrize("seed", FLIP_SEEDS)
def test_flipped_bytes_in_a_grasp_file_never_give_a_traceback(good_dir, cube, tmp_path, seed):
    d = _dataset_with(good_dir, tmp_path, _flipped(cube, seed))
    out = tmp_path / "out"
    out.mkdir()
    for args in (
        ["show", d, BAD, "-o", out / "x.png"],
        ["export", d, "--format", "lhf", "-o", out / "lhf"],
        ["pack", d, "-o", out / "p.h5"],
        ["predict", "lhf", d / BAD],
        ["info", d],
    ):
        code, stdout, err = _invoke(args)
        assert "Traceback" not in stdout + err
        if code != 0:
            lines = [ln for ln in err.splitlines() if ln.strip()]
            assert code == 1 and len(lines) == 1 and lines[0].startswith("error: "), (args, err)
    # validate reports the damage as a finding of that file (its report is on stdout)
    code, stdout, _ = _invoke(["validate", d, "--no-resample-check", "--json"])
    assert code == 1 and BAD in json.loads(stdout)["files_with_errors"]


def test_a_zeroed_block_in_a_grasp_file_never_gives_a_traceback(good_dir, cube, tmp_path):
    d = _dataset_with(good_dir, tmp_path, cube)
    for offset in range(0, len(cube) - 4096, 3 * 4096):
        b = bytearray(cube)
        b[offset : offset + 4096] = bytes(4096)
        (d / BAD).write_bytes(bytes(b))
        for args in (["show", d, BAD, "-o", tmp_path / "x.png"], ["predict", "lhf", d / BAD]):
            code, stdout, err = _invoke(args)
            assert "Traceback" not in stdout + err
            assert code in (0, 1) and len(err.strip().splitlines()) <= 1, (offset, args, err)


def test_export_renumbers_a_grasp_number_that_is_not_ascii_digits(good_dir, cube, tmp_path):
    bad = H._edit(cube, H._attr("provenance_json", json.dumps({"grasp_number": "²"})))
    d = _dataset_with(good_dir, tmp_path, bad)
    code, out, err = _invoke(["export", d, "--format", "lhf", "-o", tmp_path / "lhf", "--json"])
    assert code == 0, err
    assert json.loads(out)["renumbered"] == 7
    assert (tmp_path / "lhf" / "Kinesthetic-Data" / "cube_" / "cube_1.mat").is_file()


# --------------------------------------------------------------------------- budgets
@pytest.mark.parametrize(
    "changes",
    [{"tactile_steps": 100_000}, {"kinesthetic_steps": 1e8}, {"tactile_steps": 2.5}],
    ids=["tactile_steps_1e5", "kinesthetic_steps_1e8", "tactile_steps_fraction"],
)
def test_resample_step_counts_are_bounded_before_validate_allocates(
    good_dir, cube, tmp_path, changes
):
    d = _dataset_with(good_dir, tmp_path, H._edit(cube, _resample_json(**changes)))
    code, out, err, rss = _child(["validate", d, "--json"], tmp_path)
    assert code == 1, err[-2000:]
    found = [f for f in json.loads(out)["findings"] if f["file"] == BAD]
    errors = [f for f in found if f["severity"] == "error"]
    assert [f["code"] for f in errors] == ["resample.params"]
    assert next(iter(changes)) in errors[0]["message"]
    assert rss < MAX_RSS_BYTES, rss


def test_one_budget_for_all_the_datasets_of_a_grasp_file(good_dir, cube, tmp_path):
    bad = H._edit(cube, _raw_everywhere)
    assert len(bad) < 4 * 2**20
    d = _dataset_with(good_dir, tmp_path, bad)
    code, out, err, rss = _child(["validate", d, "--json"], tmp_path)
    assert code == 1, err[-2000:]
    codes = {
        f["code"]
        for f in json.loads(out)["findings"]
        if f["file"] == BAD and f["severity"] == "error"
    }
    assert codes == {"file.budget"}
    assert rss < MAX_RSS_BYTES, rss
    for args in (["pack", d, "-o", tmp_path / "p.h5"], ["train", d, "-o", tmp_path / "m.pt"]):
        code, out, err, rss = _child(args, tmp_path)
        lines = err.strip().splitlines()
        assert code == 1 and len(lines) == 1 and "[file.budget]" in lines[0], err[-2000:]
        assert BAD in lines[0]
        assert rss < MAX_RSS_BYTES, (args, rss)


def test_a_10_mb_string_attribute_is_refused_without_decoding(good_dir, cube, tmp_path):
    d = _dataset_with(good_dir, tmp_path, _long_label(cube))
    code, out, err, rss = _child(["validate", d, "--json"], tmp_path)
    assert code == 1, err[-2000:]
    found = [f for f in json.loads(out)["findings"] if f["file"] == BAD]
    errors = [f for f in found if f["severity"] == "error"]
    assert [f["code"] for f in errors] == ["schema.attrs"] and "'label'" in errors[0]["message"]
    assert rss < MAX_RSS_BYTES, rss
    _one_line(["show", d, BAD, "-o", tmp_path / "x.png"], BAD, "[schema.attrs]")
    _one_line(["train", d, "-o", tmp_path / "m.pt"], BAD, "[schema.attrs]")
    code, out, _ = _invoke(["info", d, "--json"])
    assert code == 0 and json.loads(out)["unreadable"] == [BAD]


def test_a_pack_over_the_budget_is_refused_from_its_metadata(good_dir, tmp_path):
    from haptic.dataset import limits as L

    p = tmp_path / "big.h5"
    # 2300 rows of tactile declare 270 MB: over the documented 256 MiB, under the row limit
    rows = 2300
    assert rows <= L.MAX_PACK_ROWS
    H._pack_edit(_packed(good_dir, tmp_path), p, _stored_rows(rows))
    assert p.stat().st_size < 10 * 2**20
    code, out, err = _invoke(["validate", p, "--json"])
    assert code == 1 and [f["code"] for f in json.loads(out)["findings"]] == ["file.budget"]
    _one_line(["info", p], str(p), "[file.budget]")
    _one_line(["show", p, "-o", tmp_path / "x.png"], str(p), "[file.budget]")


def _stored_rows(n: int):
    """Every row dataset of a pack at ``n`` rows, all stored (gzipped zeros, a few MB): what
    it declares is over the budget, though under the row limit."""

    def fn(f):
        for path in [k for k in f if k != "manifest"] + [f"manifest/{k}" for k in f["manifest"]]:
            old = f[path]
            shape, dtype = (n, *old.shape[1:]), old.dtype
            del f[path]
            if h5py.check_string_dtype(dtype) is not None and dtype.kind == "O":
                f.create_dataset(path, data=np.array(["x"] * n, dtype=object), dtype=dtype)
                continue
            ds = f.create_dataset(
                path, shape=shape, dtype=dtype, chunks=(8, *shape[1:]), compression="gzip"
            )
            block = np.zeros((256, *shape[1:]), dtype=dtype)
            for start in range(0, n, 256):
                ds[start : start + 256] = block[: n - start]

    return fn


def _packed(good_dir: Path, tmp: Path) -> Path:
    from haptic.dataset.pack import pack_dataset

    p = tmp / "good.h5"
    pack_dataset(good_dir, p)
    return p


# --------------------------------------------------------------------------- versions, raw
def test_a_float_schema_version_is_refused(good_dir, cube, tmp_path):
    d = _dataset_with(good_dir, tmp_path, H._edit(cube, H._attr("schema_version", 1.5)))
    code, out, _ = _invoke(["validate", d, "--no-resample-check", "--json"])
    found = [
        f for f in json.loads(out)["findings"] if f["file"] == BAD and f["severity"] == "error"
    ]
    assert code == 1 and [f["code"] for f in found] == ["schema.invalid"]
    assert "1.5" in found[0]["message"]
    _one_line(["train", d, "-o", tmp_path / "m.pt"], BAD, "[schema.invalid]")
    p = _packed(good_dir, tmp_path)
    with h5py.File(p, "r+") as f:
        f.attrs["schema_version"] = 1.5
    _one_line(["info", p], str(p), "[schema.invalid]")


@pytest.mark.parametrize(
    ("edit", "code"),
    [
        (_raw_edit("raw/servos/position_deg", _raw_nan), "raw.nonfinite"),
        (_raw_edit("raw/potentiometers/t_s", _raw_time_back), "raw.time_not_increasing"),
    ],
    ids=["nan", "time_back"],
)
def test_pack_train_evaluate_refuse_raw_streams_that_validate_calls_errors(
    good_dir, cube, tmp_path, edit, code
):
    d = _dataset_with(good_dir, tmp_path, H._edit(cube, edit))
    rc, out, _ = _invoke(["validate", d, "--no-resample-check", "--json"])
    assert rc == 1 and code in {f["code"] for f in json.loads(out)["findings"]}
    for args in (
        ["pack", d, "-o", tmp_path / "p.h5"],
        ["train", d, "-o", tmp_path / "m.pt"],
        ["evaluate", d, "--repeats", "1", "--train-per-class", "1"],
        ["predict", "lhf", d / BAD],
    ):
        _one_line(args, BAD, f"[{code}]")
    rc, out, err = _invoke(["pack", d, "-o", tmp_path / "p.h5", "--skip-invalid", "--json"])
    assert rc == 0 and BAD in err
    assert json.loads(out)["grasps"] == 6


def test_pack_refuses_to_write_what_its_readers_would_refuse(good_dir, tmp_path, monkeypatch):
    from haptic.dataset import pack
    from haptic.dataset.reader import budget_problem, declared_bytes, packed_declared_bytes

    p = _packed(good_dir, tmp_path)
    with h5py.File(p, "r") as f:
        datasets = [f[k] for k in f if k != "manifest"] + [f["manifest"][k] for k in f["manifest"]]
        assert sum(declared_bytes(ds) for ds in datasets) == packed_declared_bytes(6)
        assert budget_problem(datasets) is None
    monkeypatch.setattr(pack, "MAX_DECLARED_BYTES", packed_declared_bytes(5))
    code, out, err = _invoke(["pack", good_dir, "-o", tmp_path / "p2.h5"])
    assert code == 1 and "6 grasps are more than one packed file may hold" in err
    assert not (tmp_path / "p2.h5").exists()


def test_the_writer_refuses_a_label_its_readers_would_refuse(tmp_path):
    from dataclasses import replace

    from haptic.dataset.hdf5io import encode_grasp
    from haptic.dataset.reader import read_grasp
    from haptic.dataset.synthetic import synthetic_grasp
    from haptic.errors import DatasetError

    n = 16_384  # limits.MAX_TEXT_BYTES
    g = synthetic_grasp("cube", seed=1, ep_s=1.0)
    with pytest.raises(DatasetError, match=f"longer than {n} bytes"):
        encode_grasp(replace(g, label="x" * (n + 1)))
    p = tmp_path / "cube.h5"
    p.write_bytes(encode_grasp(replace(g, label="é" * (n // 2))))
    assert read_grasp(p).label == "é" * (n // 2)

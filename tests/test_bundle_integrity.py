"""A model bundle with any byte changed is refused before torch.load sees it, by every command
that loads one; bundles of an earlier haptic (no seal) are refused with the way to re-save
them; the metadata strings and lists of a bundle are bounded."""

from __future__ import annotations

import io
import struct
import zipfile

import numpy as np
import pytest
import torch
from _sealed import torch_save_sealed
from click.testing import CliRunner

from haptic.classify import bundle as bundle_mod
from haptic.classify.bundle import load_bundle, save_bundle
from haptic.cli import cli
from haptic.errors import ModelError


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A real (tiny) bundle, the toy dataset it predicts, and its loaded state."""
    from _classify_toy import toy_arrays, write_dataset
    from _hostile import _tiny_preset

    from haptic.classify.deploy import train_bundle
    from haptic.dataset.arrays import load_arrays

    root = tmp_path_factory.mktemp("integrity")
    data = root / "toy"
    write_dataset(toy_arrays(2, 4, seed=0, tactile_classes=2), data)
    good = root / "good.pt"
    save_bundle(good, train_bundle(load_arrays(data), _tiny_preset(), train_per_class=None, seed=0))
    return good, data, torch.load(good, weights_only=True)


def _layout(raw: bytes) -> dict[str, tuple[int, int, int]]:
    """Entry name -> (local header offset, data offset, data size), from the zip itself."""
    out = {}
    with zipfile.ZipFile(io.BytesIO(raw)) as z:
        for i in z.infolist():
            n, m = struct.unpack("<HH", raw[i.header_offset + 26 : i.header_offset + 30])
            out[i.filename] = (i.header_offset, i.header_offset + 30 + n + m, i.file_size)
    return out


def _mutants(raw: bytes, seed: int = 0) -> list[tuple[str, bytes]]:
    """Byte flips inside every entry (first, middle, last byte), in every local header, over
    the central directory and end record, zeroed 4 KiB blocks and seeded random flips."""
    rng = np.random.default_rng(seed)
    layout = _layout(raw)
    offsets: list[tuple[str, int]] = []
    for name, (hdr, data, size) in layout.items():
        if size:
            offsets += [(f"{name} data", data + k) for k in {0, size // 2, size - 1}]
        offsets += [(f"{name} local header", hdr + k) for k in (14, 30)]
    cd_start = raw.find(b"PK\x01\x02", max(d + s for _, d, s in layout.values()))
    offsets += [("central directory/end record", o) for o in range(cd_start, len(raw), 13)]
    offsets += [("anywhere", int(o)) for o in rng.integers(0, len(raw), 40)]
    out = []
    for what, o in offsets:
        b = bytearray(raw)
        b[o] ^= 1 << int(rng.integers(8))
        out.append((f"bit flip at {o} ({what})", bytes(b)))
    for o in (0, len(raw) // 2, max(len(raw) - 4096, 0)):
        b = bytearray(raw)
        b[o : o + 4096] = bytes(len(b[o : o + 4096]))
        if bytes(b) != raw:
            out.append((f"4 KiB zeroed at {o}", bytes(b)))
    for k in range(10):
        b = bytearray(raw)
        for o in rng.integers(0, len(raw), 100):
            b[o] ^= 0xFF
        out.append((f"100 random bytes flipped (run {k})", bytes(b)))
    return out


def test_every_changed_byte_is_refused_before_torch_load(made, tmp_path, monkeypatch):
    good, _, _ = made
    raw = good.read_bytes()
    load_bundle(good)  # the intact bundle loads
    seen = []
    real_load = torch.load

    def spy(*a, **k):
        seen.append(a[0])
        return real_load(*a, **k)

    monkeypatch.setattr(bundle_mod.torch, "load", spy)
    mutants = _mutants(raw)
    assert len(mutants) > 100
    p = tmp_path / "bad.pt"
    for what, data in mutants:
        p.write_bytes(data)
        with pytest.raises(ModelError) as exc:
            load_bundle(p)
        assert str(p) in exc.value.message, what
        assert "\n" not in str(exc.value), what
    assert seen == []  # not one mutant reached torch.load


def test_the_error_names_the_damaged_entry(made, tmp_path):
    good, _, _ = made
    raw = good.read_bytes()
    for name, (_, data, size) in _layout(raw).items():
        if not size:
            continue
        b = bytearray(raw)
        b[data + size // 2] ^= 0x10
        p = tmp_path / "bad.pt"
        p.write_bytes(bytes(b))
        with pytest.raises(ModelError, match="damaged") as exc:
            load_bundle(p)
        assert repr(name) in exc.value.message


def _run(*args):
    res = CliRunner().invoke(cli, [str(a) for a in args])
    return res.exit_code, res.output, res


@pytest.mark.parametrize("pick", ["data.pkl", "tensor", "record", "directory", "zeroed"])
def test_every_loading_command_refuses_a_damaged_bundle(made, tmp_path, pick):
    good, data, _ = made
    raw = bytearray(good.read_bytes())
    layout = _layout(bytes(raw))
    if pick == "zeroed":
        raw[len(raw) // 2 : len(raw) // 2 + 4096] = bytes(4096)
    elif pick == "directory":
        raw[raw.rfind(b"PK\x01\x02") + 12] ^= 0x01  # the last entry's date in the directory
    else:
        name = {
            "data.pkl": next(n for n in layout if n.endswith("data.pkl")),
            "tensor": next(n for n in layout if "/data/" in n),
            "record": next(n for n in layout if n.endswith("haptic_integrity.json")),
        }[pick]
        _, start, size = layout[name]
        raw[start + size // 2] ^= 0x04
    bad = tmp_path / "bad.pt"
    bad.write_bytes(bytes(raw))
    for args in (
        ("model", "info", bad),
        ("model", "info", bad, "--json"),
        ("predict", bad, data),
        ("predict", bad, data, "--json"),
        ("model", "resave", bad, "-o", tmp_path / "again.pt"),
        ("collect", "--virtual", "--object", "sponge", "--grasps", "1", "--yes", "-o",
         tmp_path / "rec", "--model", bad),
    ):  # fmt: skip
        code, out, res = _run(*args)
        assert code == 1, (args, out)
        assert res.exception is None or isinstance(res.exception, SystemExit), (args, out)
        lines = [ln for ln in out.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error: ") and str(bad) in lines[0], out
        assert "Traceback" not in out
    assert not (tmp_path / "again.pt").exists()
    assert not list((tmp_path / "rec").glob("*.h5")) if (tmp_path / "rec").exists() else True


def _unsealed(state: dict, p) -> None:
    torch.save(state, p)  # as haptic saved bundles before the seal


def test_a_bundle_without_seal_is_refused_with_the_way_to_resave_it(made, tmp_path):
    good, data, st = made
    old = tmp_path / "old.pt"
    _unsealed(st, old)
    code, out, _ = _run("predict", old, data, "--json")
    assert code == 1 and "no integrity record" in out and "haptic model resave" in out
    assert len(out.strip().splitlines()) == 1
    code, out, _ = _run("model", "resave", old, "-o", tmp_path / "new.pt")
    assert code == 0, out
    # the weights went through untouched: same predictions as the bundle trained
    code, a, _ = _run("predict", tmp_path / "new.pt", data, "--json")
    code_good, b, _ = _run("predict", good, data, "--json")
    assert code == code_good == 0 and a == b
    new = torch.load(tmp_path / "new.pt", weights_only=True)
    for m, c in st["base"].items():
        for got, want in zip(new["base"][m]["nets"], c["nets"], strict=True):
            assert all(torch.equal(got[k], want[k]) for k in want)


def test_resave_refuses_an_unsealed_bundle_that_fails_its_crc(made, tmp_path):
    _, _, st = made
    old = tmp_path / "old.pt"
    _unsealed(st, old)
    raw = bytearray(old.read_bytes())
    name, (_, start, size) = next((n, v) for n, v in _layout(bytes(raw)).items() if "/data/" in n)
    raw[start + size // 2] ^= 0x01
    old.write_bytes(bytes(raw))
    code, out, _ = _run("model", "resave", old, "-o", tmp_path / "new.pt")
    assert code == 1 and "CRC" in out and repr(name) in out
    assert not (tmp_path / "new.pt").exists()


def test_two_saves_of_one_bundle_are_identical(made, tmp_path):
    good, _, _ = made
    b = load_bundle(good)
    save_bundle(tmp_path / "a.pt", b)
    save_bundle(tmp_path / "b.pt", b)
    # torch writes a serialization id per save; everything else, the seal's record included,
    # depends only on the contents
    za, zb = zipfile.ZipFile(tmp_path / "a.pt"), zipfile.ZipFile(tmp_path / "b.pt")
    assert za.namelist() == zb.namelist()
    for n in za.namelist():
        if not n.endswith(("serialization_id", "haptic_integrity.json")):
            assert za.read(n) == zb.read(n), n


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda s: s.__setitem__("haptic_version", "9" * 100_000), "haptic_version"),
        (lambda s: s.__setitem__("torch_version", "x" * 5000), "torch_version"),
        (lambda s: s["base"]["tactile"]["classes"].append("c" * 5000), "classes"),
        (lambda s: s.__setitem__("preset_config", _nested(40)), "nests deeper"),
    ],
    ids=["haptic_version_100k", "torch_version_5k", "class_name_5k", "preset_config_depth_40"],
)
def test_metadata_beyond_the_limits_is_refused(made, tmp_path, edit, words):
    import copy

    _, _, st = made
    st = copy.deepcopy(st)
    edit(st)
    p = tmp_path / "big.pt"
    torch_save_sealed(st, p)
    with pytest.raises(ModelError, match=words) as exc:
        load_bundle(p)
    assert len(str(exc.value)) < 400


def _nested(depth: int) -> dict:
    d: dict = {}
    for _ in range(depth):
        d = {"x": d}
    return d

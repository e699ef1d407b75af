"""remove / restore / relabel / merge: round trips, refusals that change nothing, prompts."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import h5py
import pytest
from click.testing import CliRunner

from haptic.cli import cli
from haptic.dataset.arrays import load_arrays
from haptic.dataset.store import DatasetStore
from haptic.dataset.synthetic import synthetic_grasp
from haptic.dataset.trash import read_log


def make_dataset(path: Path, n: int = 6, labels=("ball", "cup")) -> Path:
    store = DatasetStore(path)
    for i in range(n):
        g = synthetic_grasp(labels[i % len(labels)], seed=i, with_tactile=i != n - 1)
        g.uuid = f"{i:02d}{g.uuid[2:]}"  # distinct two-character prefixes
        store.write(g)
    return store.path


def snapshot(path: Path) -> dict[str, str]:
    """Every file under ``path`` (the trash included) and the SHA-256 of its bytes."""
    if not path.exists():
        return {}
    return {
        str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(path.rglob("*"))
        if p.is_file()
    }


def run(*args: str, input: str | None = None):
    return CliRunner().invoke(cli, list(args), input=input)


def info(path: Path) -> dict:
    r = run("info", str(path), "--json")
    assert r.exit_code == 0, r.output
    return json.loads(r.output)


def _errors(out: str) -> int:
    """The error count of 'haptic validate --json' output."""
    return json.loads(out)["counts"]["error"]


@pytest.fixture
def ds(tmp_path) -> Path:
    return make_dataset(tmp_path / "d")


def test_remove_then_restore_round_trip(ds):
    before = snapshot(ds)
    files = sorted(p.name for p in ds.glob("*.h5"))
    r = run("remove", str(ds), "00", files[1], "--yes")
    assert r.exit_code == 0, r.output
    assert "remove: 2 grasp(s)" in r.output
    trash = ds / ".trash"
    assert sorted(p.name for p in trash.glob("*.h5")) == sorted([files[0], files[1]])
    # every reader ignores the trash: info, validate, the training arrays, pack
    i = info(ds)
    assert i["grasps"] == 4
    assert _errors(run("validate", str(ds), "--json").output) == 0
    assert len(load_arrays(ds)) == 4
    packed = ds.parent / "p.h5"
    assert run("pack", str(ds), "-o", str(packed)).exit_code == 0
    assert len(load_arrays(packed)) == 4
    (rec,) = read_log(DatasetStore(ds, create=False))
    assert rec["action"] == "remove" and rec["user"] and rec["utc"].endswith("Z")
    assert "remove" in rec["command"] and {g["file"] for g in rec["grasps"]} == {files[0], files[1]}
    r = run("restore", str(ds), "--yes")
    assert r.exit_code == 0, r.output
    assert info(ds)["grasps"] == 6
    after = snapshot(ds)
    # the grasps are back byte for byte; the trash keeps only its log (and lock)
    assert {k: v for k, v in after.items() if not k.startswith(".trash")} == before
    assert [x["action"] for x in read_log(DatasetStore(ds))] == ["remove", "restore"]


@pytest.mark.parametrize(
    "args",
    [
        ("remove", "{ds}", "zz"),
        ("remove", "{ds}", "00", "nope"),  # one bad id among good ones: none moves
        ("remove", "{ds}", "0"),  # ambiguous prefix (00..05)
        ("remove", "{ds}", "/elsewhere/{first}"),  # a path outside D names no grasp of D
        ("restore", "{ds}", "00"),  # the trash is empty
        ("relabel", "{ds}", "zz", "--object", "sponge"),
        ("relabel", "{ds}", "00", "--object", "bad\x1blabel"),
        ("relabel", "{ds}", "00", "--object", "x" * 101),
        ("relabel", "{ds}", "00", "--object", "  "),
    ],
)
def test_a_wrong_argument_changes_nothing(ds, args):
    before = snapshot(ds)
    first = sorted(p.name for p in ds.glob("*.h5"))[0]
    r = run(*(a.format(ds=ds, first=first) for a in args), "--yes")
    assert r.exit_code == 1, r.output
    assert r.output.count("\n") == 1 and r.output.startswith("error: "), r.output
    assert "Traceback" not in r.output
    assert snapshot(ds) == before


def test_dry_run_and_declined_prompt_change_nothing(ds):
    before = snapshot(ds)
    for extra, stdin in ((["--dry-run"], None), ([], "n\n"), ([], ""), ([], "maybe\n")):
        r = run("remove", str(ds), "00", *extra, input=stdin)
        assert r.exit_code == 0, r.output
        assert "move to the trash" in r.output
        if not extra:
            assert "nothing was changed" in r.output
        assert snapshot(ds) == before
    r = run("relabel", str(ds), "00", "--object", "sponge", "--dry-run", "--json")
    assert json.loads(r.output)["grasps"][0]["label_to"] == "sponge"
    assert snapshot(ds) == before
    # --json asks no question: it needs --yes
    r = run("remove", str(ds), "00", "--json")
    assert r.exit_code == 1 and "--yes" in r.output and snapshot(ds) == before
    r = run("remove", str(ds), "00", input="y\n")
    assert r.exit_code == 0 and info(ds)["grasps"] == 5


def test_restore_refuses_a_uuid_that_is_live_again(ds):
    assert run("remove", str(ds), "00", "--yes").exit_code == 0
    (gone,) = (ds / ".trash").glob("*.h5")
    g = DatasetStore(ds / ".trash", create=False).read(gone)
    DatasetStore(ds).write(g)  # the same grasp recorded or imported again
    before = snapshot(ds)
    r = run("restore", str(ds), "--yes")
    assert r.exit_code == 1 and "is live" in r.output
    assert snapshot(ds) == before
    # removing the live copy while the trash holds the same file name is refused too
    r = run("remove", str(ds), "00", "--yes")
    assert r.exit_code == 1 and "already holds" in r.output and snapshot(ds) == before


def _arrays(path: Path) -> dict[str, bytes]:
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(
            lambda name, obj: (
                out.__setitem__(name, obj[()].tobytes() + str(obj.dtype).encode())
                if isinstance(obj, h5py.Dataset)
                else None
            )
        )
    return out


def test_relabel_keeps_arrays_and_the_old_label(ds):
    old = sorted(ds.glob("00*")) or [p for p in ds.glob("*.h5") if "--00" in p.name]
    (old,) = old
    arrays = _arrays(old)
    others = {k: v for k, v in snapshot(ds).items() if k != old.name}
    r = run("relabel", str(ds), "00", "--object", "sponge tube", "--yes")
    assert r.exit_code == 0, r.output
    assert not old.exists()
    (new,) = [p for p in ds.glob("*.h5") if "--00" in p.name]
    assert new.name.startswith("sponge_tube--")
    assert _arrays(new) == arrays  # every array byte-identical
    g = DatasetStore(ds).read(new.name)
    assert g.label == "sponge tube"
    (hist,) = g.provenance["relabelled"]
    assert hist["from"] == "ball" and hist["to"] == "sponge tube" and hist["user"]
    assert {k: v for k, v in snapshot(ds).items() if k.endswith(".h5") and k != new.name} == others
    assert info(ds)["objects"] == {"ball": 2, "cup": 3, "sponge tube": 1}
    assert _errors(run("validate", str(ds), "--json").output) == 0
    # twice: nothing to do; and back: the history grows
    r = run("relabel", str(ds), "00", "--object", "sponge tube", "--yes")
    assert r.exit_code == 0 and "already so labelled" in r.output
    assert run("relabel", str(ds), "00", "--object", "ball", "--yes").exit_code == 0
    g = DatasetStore(ds).read("00")
    assert [h["from"] for h in g.provenance["relabelled"]] == ["ball", "sponge tube"]
    assert info(ds)["objects"] == {"ball": 3, "cup": 3}


def test_merge_joins_by_uuid(tmp_path):
    a = make_dataset(tmp_path / "a", 4)
    b = tmp_path / "b"
    DatasetStore(b)
    shared = sorted(a.glob("*.h5"))[:2]
    for p in shared:  # identical copies in both
        (b / p.name).write_bytes(p.read_bytes())
    DatasetStore(b).write(synthetic_grasp("sponge", seed=99))
    before_a, before_b = snapshot(a), snapshot(b)
    c = tmp_path / "c"
    r = run("merge", str(a), str(b), "-o", str(c), "--yes", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert out["done"] == 5 and len(out["unchanged"]) == 2
    assert info(c)["grasps"] == 5 and _errors(run("validate", str(c), "--json").output) == 0
    assert snapshot(a) == before_a and snapshot(b) == before_b
    # again: everything is already there
    r = run("merge", str(a), str(b), "-o", str(c), "--yes")
    assert r.exit_code == 0 and "nothing to do" in r.output


def test_merge_refuses_two_grasps_with_one_uuid(tmp_path):
    a = make_dataset(tmp_path / "a", 3)
    b = tmp_path / "b"
    victim = sorted(a.glob("*.h5"))[0]
    g = DatasetStore(a).read(victim)
    g.kinesthetic = g.kinesthetic + 1.0
    DatasetStore(b).write(g)
    c = tmp_path / "c"
    r = run("merge", str(a), str(b), "-o", str(c), "--yes")
    assert r.exit_code == 1, r.output
    assert "two different grasps" in r.output and victim.name in r.output and str(b) in r.output
    assert not c.exists()


def test_merge_copies_a_grasp_whose_metadata_alone_differs_once(tmp_path):
    a = make_dataset(tmp_path / "a", 2)
    b = tmp_path / "b"
    p = sorted(a.glob("*.h5"))[0]
    g = DatasetStore(a).read(p)
    g.provenance = {**g.provenance, "source_dir": "/elsewhere"}
    DatasetStore(b).write(g)
    c = tmp_path / "c"
    r = run("merge", str(a), str(b), "-o", str(c), "--yes")
    assert r.exit_code == 0, r.output
    assert info(c)["grasps"] == 2 and (c / p.name).read_bytes() == p.read_bytes()


def test_trash_log_is_data(ds):
    """A label with markup and a hostile command line end up escaped in the log, and the
    printed plan shows them as text."""
    r = run("relabel", str(ds), "00", "--object", "[red]x[/] <b>", "--yes")
    assert r.exit_code == 0, r.output
    assert "[red]x[/] <b>" in r.output
    rec = read_log(DatasetStore(ds))[-1]
    assert rec["grasps"][0]["label_to"] == "[red]x[/] <b>"


def test_a_hostile_label_in_a_file_is_printed_escaped(ds):
    (p,) = [p for p in ds.glob("*.h5") if "--00" in p.name]
    with h5py.File(p, "r+") as f:  # written by something other than haptic
        f.attrs["label"] = "\x1b[2J[red]x\u202e"
    r = run("relabel", str(ds), "00", "--object", "ball", "--dry-run")
    assert r.exit_code == 0, r.output
    assert "\x1b" not in r.output and "\u202e" not in r.output
    assert "\\x1b[2J[red]x\\u202e -> ball" in r.output

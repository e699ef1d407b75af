"""Hostile inputs through every reading command: one line, exit 1, bounded memory.

The cases (tests/_hostile.py) are run by one subprocess, every command over every case in
that process, so that its peak resident memory -- measured from outside by the launcher of
tests/_peak.py -- bounds every single case (the peak of all of them together).
"""

from __future__ import annotations

import errno
import json
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _hostile as H  # noqa: E402
from _peak import LAUNCHER  # noqa: E402

#: the limits the issue sets for any bad input
MAX_RSS_BYTES = 1 * 2**30
MAX_CPU_SECONDS_PER_COMMAND = 30.0
HAPTIC = [sys.executable, "-m", "haptic"]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    work = tmp_path_factory.mktemp("hostile") / "work"
    peak_file = tmp_path_factory.mktemp("hostile-peak") / "peak"
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            LAUNCHER,
            str(peak_file),
            sys.executable,
            str(Path(H.__file__)),
            str(work),
        ],
        capture_output=True,
        text=True,
        timeout=1200,
        env={**os.environ, "COLUMNS": "200"},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    res["peak_rss_bytes"] = int(peak_file.read_text())
    res["work"] = str(work)
    return res


def _one_line_naming(r: dict, name: str) -> str:
    assert "exception" not in r, r["exception"]
    text = r["stdout"] + r["stderr"]
    assert "Traceback" not in text
    assert r["code"] == 1, (r["args"], text[-800:])
    lines = [ln for ln in r["stderr"].splitlines() if ln.strip()]
    assert len(lines) == 1, (r["args"], lines)
    assert lines[0].startswith("error: ") and name in lines[0], (r["args"], lines[0])
    assert r["cpu_seconds"] < MAX_CPU_SECONDS_PER_COMMAND, r
    return lines[0]


def test_memory_of_all_cases_together(results):
    assert 0 < results["peak_rss_bytes"] < MAX_RSS_BYTES, results["peak_rss_bytes"]
    assert not results["pwned"]


@pytest.mark.parametrize("case", list(H.GRASP_CASES))
def test_bad_grasp_file(results, case):
    r = results["grasp"][case]
    bad = r["file"]
    v = r["validate"]
    assert v["code"] == 1 and "Traceback" not in v["stdout"] + v["stderr"]
    finding = next(ln for ln in v["stdout"].splitlines() if ln.startswith(f"error {bad}: ["))
    code = finding.split("[", 1)[1].split("]", 1)[0]
    for cmd in ("pack", "train", "evaluate", "predict") + (
        () if case in H.SHOW_READS else ("show",)
    ):
        line = _one_line_naming(r[cmd], bad)
        assert f"[{code}]" in line, (cmd, line, finding)  # the same words as validate's
    # predict on the bad file alone, as a technician checks one grasp
    assert f"[{code}]" in _one_line_naming(r["predict_file"], bad), (r["predict_file"], finding)
    skip = r["predict_skip"]
    assert skip["code"] == 0, skip
    assert json.loads(skip["stdout"])["n"] == 2 * H.GOOD_PER_CLASS
    assert any(bad in ln and ln.startswith("skipped ") for ln in skip["stderr"].splitlines())
    if case in H.SHOW_READS:
        assert r["show"]["code"] == 0, r["show"]
    info = json.loads(r["info"]["stdout"])
    assert r["info"]["code"] == 0
    assert (bad in info["unreadable"]) == (case not in H.INFO_READS)
    skip = r["pack_skip"]
    assert skip["code"] == 0 and json.loads(skip["stdout"])["grasps"] == 2 * H.GOOD_PER_CLASS
    assert any(bad in ln and ln.startswith("skipped ") for ln in skip["stderr"].splitlines())
    # no partial output and no temporaries: only the figure show drew
    assert r["left_behind"] == ([f"{case}.png"] if case in H.SHOW_READS else []), r["left_behind"]


@pytest.mark.parametrize("case", list(H.PACK_CASES) + ["truncated"])
def test_bad_packed_file(results, case):
    r = results["pack"][case]
    v = r["validate"]
    assert v["code"] == 1 and "Traceback" not in v["stdout"] + v["stderr"]
    for cmd in ("show", "train", "evaluate", "predict"):
        _one_line_naming(r[cmd], r["file"])
    if case in H.PACK_INFO_READS:
        assert r["info"]["code"] == 0
    else:
        _one_line_naming(r["info"], r["file"])


def test_good_pack_passes_and_manifest_names_are_not_followed(results):
    assert results["pack"]["good"]["validate"]["code"] == 0
    r = results["pack"]["manifest_escapes"]
    out = r["validate"]["stdout"]
    # the 20 GB sparse file and ../../etc/passwd are named, never opened (0.2 s, not minutes)
    assert r["validate"]["code"] == 0 and "pack.stale" in out and "not opened" in out
    assert r["validate"]["cpu_seconds"] < MAX_CPU_SECONDS_PER_COMMAND


@pytest.mark.parametrize("case", list(H.BUNDLE_CASES))
def test_bad_bundle(results, case):
    r = results["bundle"][case]["predict"]
    line = _one_line_naming(r, results["bundle"][case]["file"])
    assert "weights_only" not in line and "file an issue" not in line.lower()
    assert results["bundle"]["good"]["predict"]["code"] == 0


# --------------------------------------------------------------------------- failing writes
def _small_dataset(d: Path, n: int = 6) -> Path:
    from haptic.dataset.store import DatasetStore
    from haptic.dataset.synthetic import synthetic_grasp

    store = DatasetStore(d)
    for i in range(n):
        store.write(synthetic_grasp(("sponge", "ball")[i % 2], seed=i, ep_s=1.0))
    return d


def _limited(max_bytes: int):
    """RLIMIT_FSIZE in the child: a write past it fails with EFBIG (SIGXFSZ ignored), the
    same failing write(2) a full disk gives as ENOSPC."""

    def pre():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (max_bytes, max_bytes))

    return pre


def _haptic(*args, preexec=None, cwd=None):
    return subprocess.run(
        [*HAPTIC, *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        preexec_fn=preexec,
        cwd=cwd,
    )


def _assert_write_failed(proc, path: Path):
    assert proc.returncode == 1, (proc.returncode, proc.stderr[-2000:])  # not -11 (SIGSEGV)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(path) in lines[0] and "cannot write" in lines[0], lines
    assert not path.exists()
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".tmp-")]


def test_pack_past_the_file_size_limit(tmp_path):
    ds = _small_dataset(tmp_path / "ds")
    out = tmp_path / "out" / "ds.h5"
    out.parent.mkdir()
    proc = _haptic("pack", ds, "-o", out, preexec=_limited(200_000))
    _assert_write_failed(proc, out)
    assert "ulimit" in proc.stderr


def _tmpfs(path: Path, size: str) -> bool:
    if os.geteuid() != 0:
        return False
    path.mkdir()
    return (
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True
        ).returncode
        == 0
    )


def test_full_disk_pack_show_and_report(tmp_path):
    """A real full file system (a 1 MB tmpfs; needs root, skipped otherwise)."""
    full = tmp_path / "full"
    if not _tmpfs(full, "1m"):
        pytest.skip("mounting a tmpfs needs root")
    try:
        ds = _small_dataset(tmp_path / "ds", 4)
        (full / "filler").write_bytes(b"\0" * (1024 * 1024 - 64 * 1024))  # 64 KB left
        proc = _haptic("pack", ds, "-o", full / "ds.h5")
        _assert_write_failed(proc, full / "ds.h5")
        assert "disk is full" in proc.stderr
        (full / "filler").unlink()
        (full / "filler").write_bytes(b"\0" * (1024 * 1024 - 8192))
        name = next(ds.glob("*.h5")).name
        proc = _haptic("show", ds, name, "-o", full / "g.png")
        _assert_write_failed(proc, full / "g.png")
        assert "disk is full" in proc.stderr
    finally:
        subprocess.run(["umount", str(full)], capture_output=True)


def test_read_only_folder(tmp_path):
    if os.geteuid() == 0:
        # root writes anywhere; a read-only bind is what a user without rights sees
        ro = tmp_path / "ro"
        if (
            not _tmpfs(ro, "1m")
            or subprocess.run(["mount", "-o", "remount,ro", str(ro)]).returncode
        ):
            pytest.skip("cannot make a read-only mount")
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
    try:
        ds = _small_dataset(tmp_path / "ds", 2)
        _assert_write_failed(_haptic("pack", ds, "-o", ro / "ds.h5"), ro / "ds.h5")
        name = next(ds.glob("*.h5")).name
        _assert_write_failed(_haptic("show", ds, name, "-o", ro / "g.png"), ro / "g.png")
    finally:
        if os.geteuid() == 0:
            subprocess.run(["umount", str(ro)], capture_output=True)


def test_report_write_failure_leaves_no_half_report(tmp_path, monkeypatch):
    from haptic.classify import report as R
    from haptic.errors import HapticError

    class Ev:  # write_report's own code fails the way a full disk does
        pass

    def boom(ev, out, extra):
        (out / "confusion.png").write_bytes(b"half")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(R, "_write_report_into", boom)
    with pytest.raises(HapticError, match="disk is full") as exc:
        R.write_report(Ev(), tmp_path / "rep")
    assert "\n" not in str(exc.value)
    assert list((tmp_path / "rep").iterdir()) == []


# --------------------------------------------------------------------------- clean
def test_clean_keeps_a_live_writers_temporaries_of_every_pattern(tmp_path):
    from haptic.writes import temp_name, temp_writer

    ds = _small_dataset(tmp_path / "ds", 1)
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        dead = subprocess.run(
            [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
        ).stdout.strip()
        names = {
            f".tmp-ds.h5.{live.pid}.part": True,  # the old pack pattern
            f".tmp-ds.h5.{dead}.part": False,
            f".tmp-abc.{live.pid}.0123abcd.part": True,  # the store's pattern
            f".tmp-abc.{dead}.0123abcd.part": False,
            temp_name("x").replace(str(os.getpid()), str(live.pid)): True,  # the current one
            temp_name("y").replace(str(os.getpid()), dead): False,
            f".tmp-z.{live.pid}.h0000beef.part": True,  # written on another host: not ours to judge
            ".tmp-nopid.part": False,
        }
        for n in names:
            (ds / n).write_bytes(b"x")
        # an interrupted import's staging folder, its importer gone
        (ds / temp_name("import").replace(str(os.getpid()), dead)).mkdir()
        assert temp_writer(f".tmp-ds.h5.{live.pid}.part") == (live.pid, None)
        proc = _haptic("clean", ds, "--json")
        assert proc.returncode == 0, proc.stderr
        removed = set(json.loads(proc.stdout)["removed"])
        for n, alive in names.items():
            assert (n in removed) != alive, n
            assert (ds / n).exists() == alive, n
        assert not [p for p in ds.iterdir() if p.is_dir()]
    finally:
        live.kill()
        live.wait()


# --------------------------------------------------------------------------- info, import
def test_info_on_a_folder_without_a_dataset(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    proc = _haptic("info", tmp_path)
    assert proc.returncode == 1 and "not a dataset" in proc.stderr and str(tmp_path) in proc.stderr


def _lhf_tree(root: Path, datos2, frames2=None) -> Path:
    import numpy as np
    import scipy.io

    (root / "Kinesthetic-Data" / "cube_").mkdir(parents=True)
    (root / "Tactile_Data_Norm" / "cube_").mkdir(parents=True)
    rng = np.random.default_rng(0)
    for n in range(1, 4):
        scipy.io.savemat(
            root / "Kinesthetic-Data" / "cube_" / f"cube_{n}.mat",
            {"datos2": rng.uniform(0, 90, (4, 41))},
        )
        scipy.io.savemat(
            root / "Tactile_Data_Norm" / "cube_" / f"cube_{n}.mat",
            {"frames2": rng.uniform(0, 1, (50, 28, 21))},
        )
    scipy.io.savemat(root / "Kinesthetic-Data" / "cube_" / "cube_4.mat", {"datos2": datos2})
    if frames2 is not None:
        scipy.io.savemat(root / "Tactile_Data_Norm" / "cube_" / "cube_4.mat", {"frames2": frames2})
    return root


@pytest.mark.parametrize("what", ["chars", "range"])
def test_import_refuses_and_imports_nothing(tmp_path, what):
    import numpy as np

    if what == "chars":
        src = _lhf_tree(tmp_path / "src", np.full((4, 41), "a"))
        bad = "Kinesthetic-Data/cube_/cube_4.mat"
    else:
        src = _lhf_tree(tmp_path / "src", np.zeros((4, 41)), np.full((50, 28, 21), 255.0))
        bad = "Tactile_Data_Norm/cube_/cube_4.mat"
    for dest in (tmp_path / "new", tmp_path / "existing"):
        if dest.name == "existing":
            _small_dataset(dest, 1)
        before = sorted(p.name for p in dest.iterdir()) if dest.exists() else None
        proc = _haptic("import", "lhf", src, "-o", dest)
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert proc.returncode == 1 and len(lines) == 1 and bad in lines[0], proc.stderr
        assert "Traceback" not in proc.stderr
        after = sorted(p.name for p in dest.iterdir()) if dest.exists() else None
        assert after == before  # nothing imported, no staging folder left
        assert not [p for p in dest.parent.iterdir() if p.name.startswith(".tmp-")]


@pytest.mark.parametrize(
    "resample_json",
    [
        '{"window_duration_s": "abc"}',
        '{"window_duration_s": 0}',
        '{"window_duration_s": true}',
        "[1, 2]",
        '"text"',
        '{"window_duration_s": 1e308}',
    ],
)
def test_show_with_a_strange_resample_json(tmp_path, resample_json):
    import h5py
    from click.testing import CliRunner

    from haptic.cli import cli

    ds = _small_dataset(tmp_path / "ds", 1)
    p = next(ds.glob("*.h5"))
    with h5py.File(p, "r+") as f:
        f.attrs["resample_json"] = resample_json
    res = CliRunner().invoke(cli, ["show", str(ds), p.name, "-o", str(tmp_path / "g.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "g.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    "value", ["9" * 5000, "-" + "9" * 5000, "0x" + "f" * 5000, "1e999", "9" * 300]
)
def test_config_with_huge_numbers(tmp_path, value):
    from click.testing import CliRunner

    from haptic.cli import cli

    p = tmp_path / "rig.toml"
    p.write_text(f"[servos]\nbaudrate = {value}\n")
    res = CliRunner().invoke(cli, ["config", "show", "--config", str(p)])
    assert res.exit_code == 1 and "Traceback" not in res.output, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "rig.toml" in lines[0], lines

"""The distribution: a wheel built from this tree carries the bundled model and runs it.

The wheel is built offline with the setuptools of this environment and installed with
``--no-deps`` into a fresh virtual environment; its dependencies (torch, h5py, ...) come from
this environment's site-packages through PYTHONPATH, which does not process ``.pth`` files,
so the editable install of the checkout cannot stand in for the wheel.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    res = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q"]
        + ["-w", str(out), str(REPO)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    if res.returncode != 0 and "No module named" in res.stderr:
        pytest.skip(f"cannot build a wheel here: {res.stderr.strip().splitlines()[-1]}")
    assert res.returncode == 0, res.stderr
    (whl,) = out.glob("*.whl")
    return whl


def test_the_wheel_has_a_free_name_and_carries_the_model(wheel):
    assert wheel.name.startswith("haptic_toolkit-")  # "haptic" on the index is someone else's
    names = zipfile.ZipFile(wheel).namelist()
    assert "haptic/models/lhf.pt" in names and "haptic/models/lhf.json" in names
    assert not [n for n in names if n.startswith("tests/")]
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(wheel).read(meta).decode()
    assert "Name: haptic-toolkit" in text
    entry = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert "haptic = haptic.cli:main" in zipfile.ZipFile(wheel).read(entry).decode()


def test_the_installed_wheel_runs_the_bundled_model(wheel, tmp_path):
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"
    subprocess.run(
        [str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)],
        check=True,
        timeout=300,
    )
    env = dict(os.environ, PYTHONPATH=sysconfig.get_paths()["purelib"])
    env.pop("HAPTIC_CONFIG", None)
    run = dict(capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)
    haptic = str(env_dir / "bin" / "haptic")
    where = subprocess.run([str(py), "-c", "import haptic; print(haptic.__file__)"], **run)
    assert where.stdout.strip().startswith(str(env_dir)), where  # the wheel, not the checkout
    version = subprocess.run([haptic, "--version"], **run)
    assert version.returncode == 0 and "0." in version.stdout, version.stderr
    info = subprocess.run([haptic, "model", "info", "lhf", "--json"], **run)
    assert info.returncode == 0, info.stderr
    card = json.loads(info.stdout)
    assert card["file"].startswith(str(env_dir)) and card["n_train"] == 1800
    assert len(card["classes"]["kinesthetic"]) == 36

"""A kill at every point of remove, restore, relabel and merge loses no grasp and leaves
no second live copy.

Each operation runs in a forked child whose k-th call to os.replace, os.rename, os.unlink
or os.fsync ends the process at once (os._exit: no cleanup, no finally), for k = 1, 2, ...
until the operation finishes; after each kill the parent checks the dataset, then runs
the command again and checks that it completes.
"""

from __future__ import annotations

import copy
import os
import shutil
import sys
from pathlib import Path

import h5py
import pytest
from test_curate import make_dataset

from haptic.dataset import schema as S
from haptic.dataset.curate import apply, plan_merge, plan_relabel, plan_remove, plan_restore
from haptic.dataset.hdf5io import read_grasp
from haptic.dataset.store import DatasetStore
from haptic.dataset.synthetic import synthetic_grasp
from haptic.dataset.trash import curation_lock, read_log, trashed_paths

pytestmark = pytest.mark.skipif(
    not hasattr(os, "fork") or sys.platform == "darwin", reason="needs os.fork (Linux)"
)
_CALLS = ("replace", "rename", "unlink", "fsync")
_MAX_K = 200


def _killed_at(k: int, action) -> bool:
    """Run ``action`` in a child killed at its k-th file-system call; True if it was."""
    pid = os.fork()
    if pid == 0:  # the child: never returns into pytest
        code = 0
        try:
            count = [0]
            real = {name: getattr(os, name) for name in _CALLS}

            def wrap(name):
                def call(*a, **kw):
                    count[0] += 1
                    if count[0] == k:
                        os._exit(137)
                    return real[name](*a, **kw)

                return call

            for name in _CALLS:
                setattr(os, name, wrap(name))
            action()
        except BaseException as exc:
            print(f"kill point {k}: {exc!r}", file=sys.stderr)
            code = 1
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    code = os.waitstatus_to_exitcode(status)
    assert code in (0, 137), f"the operation failed at kill point {k} (exit {code})"
    return code == 137


def _grasps(folder: Path) -> dict[str, Path]:
    """uuid -> file of the complete grasp files in ``folder`` (each one readable)."""
    out: dict[str, Path] = {}
    if not folder.is_dir():
        return out
    for p in folder.iterdir():
        if p.name.endswith(S.GRASP_SUFFIX) and not S.is_temp_name(p.name):
            with h5py.File(p, "r") as f:  # a half-written file would not open
                uid = str(f.attrs[S.ATTR_UUID])
                assert f[S.GROUP_RESAMPLED][S.DS_KINESTHETIC].shape == S.KINESTHETIC_SHAPE
            assert uid not in out, f"two live copies of {uid}: {out[uid]} and {p}"
            out[uid] = p
    return out


def _label_and_kinesthetic(p: Path):
    with h5py.File(p, "r") as f:
        return str(f.attrs[S.ATTR_LABEL]), f[S.GROUP_RESAMPLED][S.DS_KINESTHETIC][()]


def _every_kill(ds: Path, action, check) -> int:
    for k in range(1, _MAX_K):
        if not _killed_at(k, action):
            return k
        check(k)
    raise AssertionError(f"still killed after {_MAX_K} calls")


def _keep(ds: Path) -> Path:
    copy = ds.parent / "pristine"
    shutil.copytree(ds, copy)
    return copy


def _reset(ds: Path, pristine: Path) -> None:
    shutil.rmtree(ds)
    shutil.copytree(pristine, ds)


def _op(store, make):
    def run():
        with curation_lock(store):
            apply(make(), command="test")

    return run


def _planned(store, plan):
    """Apply a plan made beforehand (in the parent: the kill points are in the apply)."""
    return _op(store, lambda: copy.deepcopy(plan))


@pytest.fixture(autouse=True)
def _no_disk_flush(monkeypatch):
    """fsync stays a kill point but flushes nothing: a kill is not a power cut, and flushing
    on a shared CI disk is most of the time these loops take."""
    monkeypatch.setattr(os, "fsync", lambda fd: None)


def test_remove_and_restore_survive_a_kill_anywhere(tmp_path):
    ds = make_dataset(tmp_path / "d", 3)
    store = DatasetStore(ds)
    every = set(_grasps(ds))
    named = sorted(every)[:2]
    pristine = _keep(ds)

    def check(k):
        live, trash = _grasps(ds), _grasps(ds / ".trash")
        assert set(live) | set(trash) == every and not set(live) & set(trash), k
        for uid in trash:  # what reached the trash has its record
            assert any(uid in str(r["grasps"]) for r in read_log(store)), k
        # the command again finishes the job
        left = [u for u in named if u in live]
        if left:
            _op(store, lambda: plan_remove(store, left))()
        assert set(_grasps(ds / ".trash")) == set(named)
        _reset(ds, pristine)

    n = _every_kill(ds, _op(store, lambda: plan_remove(store, named)), check)
    assert n > 3  # the kill points covered the moves
    # the last child finished: the trash holds the three; now restore, killed everywhere
    assert set(_grasps(ds / ".trash")) == set(named)
    shutil.rmtree(pristine)
    pristine = _keep(ds)

    def check_restore(k):
        live, trash = _grasps(ds), _grasps(ds / ".trash")
        assert set(live) | set(trash) == every and not set(live) & set(trash), k
        if trash:
            _op(store, lambda: plan_restore(store, None))()
        assert set(_grasps(ds)) == every and not trashed_paths(store)
        _reset(ds, pristine)

    _every_kill(ds, _op(store, lambda: plan_restore(store, None)), check_restore)


def test_relabel_survives_a_kill_anywhere(tmp_path):
    ds = make_dataset(tmp_path / "d", 2)
    store = DatasetStore(ds)
    before = {u: read_grasp(p) for u, p in _grasps(ds).items()}
    named = sorted(before)[:1]
    pristine = _keep(ds)

    def check(k):
        live = _grasps(ds)
        assert set(live) == set(before), k
        for uid, p in live.items():
            label, kin = _label_and_kinesthetic(p)
            assert label in (before[uid].label, "sponge"), k
            assert (kin == before[uid].kinesthetic).all(), k
        _op(store, lambda: plan_relabel(store, named, "sponge"))()  # again: it finishes
        assert {_label_and_kinesthetic(p)[0] for u, p in _grasps(ds).items() if u in named} == {
            "sponge"
        }
        _reset(ds, pristine)

    _every_kill(ds, _planned(store, plan_relabel(store, named, "sponge")), check)


def test_merge_survives_a_kill_anywhere(tmp_path):
    a = make_dataset(tmp_path / "a", 1)
    b = tmp_path / "b"
    DatasetStore(b).write(synthetic_grasp("sponge", seed=7))
    c = tmp_path / "c"
    every = set(_grasps(a)) | set(_grasps(b))

    plan = plan_merge([str(a), str(b)], str(c))

    def action(plan=None):
        plan = copy.deepcopy(plan) if plan else plan_merge([str(a), str(b)], str(c))
        with curation_lock(DatasetStore(c)):
            apply(plan, command="test")

    def check(k):
        assert set(_grasps(c)) <= every, k
        action()  # again: only what is missing
        assert set(_grasps(c)) == every
        shutil.rmtree(c)

    _every_kill(c, lambda: action(plan), check)

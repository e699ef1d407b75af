"""The crash-safe dataset directory: round trips, SIGKILL mid-write, concurrent writers."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from haptic.dataset import schema as S
from haptic.dataset.hdf5io import grasp_equal, read_grasp, write_grasp_file
from haptic.dataset.store import DatasetStore
from haptic.dataset.synthetic import synthetic_grasp
from haptic.dataset.validate import validate
from haptic.errors import DatasetError
from haptic.grasp import Grasp, PotentiometerStream, TactileStream

REPO = Path(__file__).resolve().parents[1]


def test_round_trip_keeps_every_field(tmp_path):
    store = DatasetStore(tmp_path / "d")
    g = synthetic_grasp("sponge_tube", seed=3)
    p = store.write(g)
    assert p.name == f"sponge_tube--{g.uuid}.h5"
    back = store.read(g.uuid)
    assert grasp_equal(g, back)
    assert back.kinesthetic.dtype == np.float32 and back.kinesthetic.shape == (41, 4)
    assert back.tactile_raw.frames.dtype == np.uint8
    assert store.grasp_paths() == [p]
    assert store.temp_leftovers() == []


def test_missing_modality_is_absent_not_zeros(tmp_path):
    store = DatasetStore(tmp_path)
    g = synthetic_grasp(seed=1, with_tactile=False, with_raw=False)
    p = store.write(g)
    with h5py.File(p, "r") as f:  # plain h5py reads it
        assert S.DS_TACTILE not in f[S.GROUP_RESAMPLED]
        assert f.attrs[S.ATTR_MODALITIES] == "kinesthetic"
        assert (
            f[S.GROUP_RESAMPLED][S.DS_KINESTHETIC].attrs[S.ATTR_CHANNELS]
            == "theta_2l,theta_2r,theta_al,theta_ar"
        )
    back = read_grasp(p)
    assert back.tactile is None and back.tactile_raw is None and back.modalities == ("kinesthetic",)


def test_refuses_to_overwrite_and_bad_grasps(tmp_path):
    store = DatasetStore(tmp_path)
    g = synthetic_grasp(seed=2, with_raw=False)
    store.write(g)
    with pytest.raises(DatasetError, match="already exists"):
        store.write(g)
    bad = Grasp(
        label="x", uuid="u1", source="virtual", started_utc="", kinesthetic=np.zeros((40, 4))
    )
    with pytest.raises(DatasetError, match="shape"):
        store.write(bad)
    with pytest.raises(DatasetError, match="label"):
        store.write(Grasp(label=" ", uuid="u2", source="virtual", started_utc=""))
    with pytest.raises(DatasetError, match="source"):
        store.write(Grasp(label="a", uuid="u3", source="simulated", started_utc=""))
    assert store.temp_leftovers() == []


def test_find_by_prefix_and_name(tmp_path):
    store = DatasetStore(tmp_path)
    gs = [synthetic_grasp(seed=i, with_raw=False) for i in range(3)]
    paths = [store.write(g) for g in gs]
    assert store.find(gs[1].uuid[:8]) == paths[1]
    assert store.find(paths[2].name) == paths[2]
    with pytest.raises(DatasetError, match="no grasp"):
        store.find("zzzz")


def test_unreadable_file_is_a_dataset_error(tmp_path):
    p = tmp_path / "x.h5"
    p.write_bytes(b"not hdf5 at all")
    with pytest.raises(DatasetError, match="not a readable HDF5"):
        read_grasp(p)
    with pytest.raises(DatasetError):
        DatasetStore(p)


def test_leftovers_are_listed_and_removed_but_not_live_ones(tmp_path):
    store = DatasetStore(tmp_path)
    store.write(synthetic_grasp(seed=0, with_raw=False))
    dead = tmp_path / f"{S.TEMP_PREFIX}abc.999999999.0000{S.TEMP_SUFFIX}"
    live = tmp_path / f"{S.TEMP_PREFIX}def.{os.getppid()}.0000{S.TEMP_SUFFIX}"
    dead.write_bytes(b"half")
    live.write_bytes(b"half")
    assert store.temp_leftovers() == sorted([dead, live])
    assert len(store.grasp_paths()) == 1
    assert store.remove_leftovers() == [dead]
    assert store.temp_leftovers() == [live]
    assert store.remove_leftovers(include_live=True) == [live]


_WRITER = textwrap.dedent("""
    import os, sys, time
    from haptic.dataset.store import DatasetStore
    from haptic.dataset.synthetic import synthetic_grasp

    dest, first_seed, count, hang_at = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    store = DatasetStore(dest)
    real_fsync = os.fsync
    state = {"n": 0}

    def fsync(fd):
        # grasp number hang_at: its bytes are in the temp file; announce and wait to be killed
        if state["n"] == hang_at:
            print("INFLIGHT", flush=True)
            time.sleep(60)
        real_fsync(fd)

    os.fsync = fsync
    for i in range(count):
        g = synthetic_grasp("obj%d" % (i % 2), seed=first_seed + i, ep_s=1.0)
        p = store.write(g)
        state["n"] += 1
        print("DONE", g.uuid, p, flush=True)
""")


def _writer(
    tmp_path: Path, dest: Path, first_seed: int, count: int, hang_at: int
) -> subprocess.Popen:
    script = tmp_path / "writer.py"
    script.write_text(_WRITER)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen(
        [sys.executable, str(script), str(dest), str(first_seed), str(count), str(hang_at)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )


def test_sigkill_mid_write_loses_only_the_grasp_in_flight(tmp_path):
    dest = tmp_path / "d"
    proc = _writer(tmp_path, dest, 0, 10, hang_at=4)
    done = []
    try:
        for line in proc.stdout:
            if line.startswith("DONE"):
                done.append(line.split()[1])
            elif line.startswith("INFLIGHT"):
                proc.send_signal(signal.SIGKILL)
                break
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert len(done) == 4
    store = DatasetStore(dest, create=False)
    # every grasp confirmed before the kill is complete and valid; the fifth is only a temporary
    assert sorted(S.uuid_from_file_name(p.name) for p in store.grasp_paths()) == sorted(done)
    for uid in done:
        assert read_grasp(store.find(uid)).uuid == uid
    leftovers = store.temp_leftovers()
    assert len(leftovers) == 1
    report = validate(dest)
    assert not report.fails("error"), report.to_dict()
    assert [f.code for f in report.findings if f.file == leftovers[0].name] == ["temp.leftover"]
    assert store.remove_leftovers() == leftovers  # the writer is dead, so its temporary goes


def test_concurrent_writers_do_not_corrupt(tmp_path):
    dest = tmp_path / "d"
    procs = [_writer(tmp_path, dest, seed, 8, hang_at=-1) for seed in (100, 200)]
    outs = []
    for p in procs:
        out, _ = p.communicate(timeout=120)
        assert p.returncode == 0
        outs.append(out)
    uuids = [
        line.split()[1] for out in outs for line in out.splitlines() if line.startswith("DONE")
    ]
    assert len(uuids) == 16 == len(set(uuids))
    store = DatasetStore(dest, create=False)
    assert len(store.grasp_paths()) == 16 and store.temp_leftovers() == []
    report = validate(dest)
    assert report.count("error") == 0, report.to_dict()


def test_write_grasp_file_low_level(tmp_path):
    g = synthetic_grasp(seed=5, with_raw=False)
    p = tmp_path / "one.h5"
    write_grasp_file(p, g)
    assert grasp_equal(read_grasp(p), g)


def test_schema_names_match_the_grasp_streams():
    import dataclasses

    for group, fields in S.RAW_STREAMS.items():
        g = synthetic_grasp(seed=0)
        stream = getattr(g, S.RAW_GRASP_FIELD[group])
        assert [f.name for f in dataclasses.fields(stream)] == [n for n, _ in fields]


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(2, 300),
    kin=st.booleans(),
    tac=st.booleans(),
    label=st.text(st.characters(blacklist_categories=("Cc", "Cs")), min_size=1, max_size=20),
    seed=st.integers(0, 2**31),
)
def test_any_grasp_round_trips(n, kin, tac, label, seed):
    if not label.strip():
        label = "x" + label
    rng = np.random.default_rng(seed)
    g = Grasp(
        label=label,
        uuid=f"u{seed}-{n}-{int(kin)}{int(tac)}",
        source="real",
        started_utc="2026-01-01T00:00:00+00:00",
        kinesthetic=rng.normal(size=(41, 4)).astype(np.float32) if kin else None,
        tactile=rng.uniform(0, 255, (21, 28, 50)).astype(np.float32) if tac else None,
        potentiometers=PotentiometerStream(
            t_s=np.cumsum(rng.uniform(0.001, 0.01, n)),
            t_device_us=np.arange(n, dtype=np.int64) * 5000,
            seq=np.arange(n, dtype=np.int64),
            counts=rng.integers(0, 4096, (n, 2)).astype(np.uint16),
            angle_deg=rng.normal(size=(n, 2)).astype(np.float32),
        ),
        tactile_raw=TactileStream(
            t_s=np.arange(n) * 0.01,
            t_device_s=np.arange(n) * 0.01,
            seq=np.arange(n, dtype=np.int64),
            frames=rng.integers(0, 256, (n, 28, 50)).astype(np.uint8),
        )
        if tac
        else None,
        rig={"name": label, "values": [1, 2.5]},
        notes={"n": n},
    )
    with tempfile.TemporaryDirectory() as tmp:
        back = read_grasp(DatasetStore(tmp).write(g))
    assert grasp_equal(g, back)
    assert back.modalities == g.modalities


@pytest.mark.parametrize("field", ["label", "operator", "session_id"])
def test_control_characters_are_refused_before_writing(tmp_path, field):
    g = synthetic_grasp(seed=1)
    setattr(g, field, "sponge\x00")
    store = DatasetStore(tmp_path)
    with pytest.raises(DatasetError, match="control character"):
        store.write(g)
    assert store.grasp_paths() == [] and store.temp_leftovers() == []

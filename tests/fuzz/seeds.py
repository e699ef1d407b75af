"""The good inputs every mutant starts from, made fresh from project code.

``build_seeds(work)`` writes, under ``work/seeds``: a few synthetic grasp files (and the
dataset directory of the good ones), a packed file of them, a tiny model bundle trained on
them, a Tekscan I-Scan ASCII export and a small tree of ``.mat`` files in the layout
``haptic import lhf`` reads. Everything is deterministic given nothing but the code: the
same bytes on every run, so that a case id names the same mutant on every machine (the
pack is made at a frozen time from a fixed folder, see ``_pack_pinned``).
Built once per work directory and reused (``seeds/done`` marks a finished build).
"""

from __future__ import annotations

import io
import json
import os
import shutil
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

#: the labels of the good grasps: two objects, two grasps each, and the base of grasp mutants
GOOD_LABELS = ("sponge", "sponge", "ball", "ball")
BASE_LABEL = "cube"
EP_S = 1.0


@dataclass(frozen=True)
class Seeds:
    root: Path
    grasp_dir: Path  #: the good grasps, a dataset directory
    base_grasp: Path  #: the grasp file that grasp mutants are made from
    pack: Path  #: the packed file of grasp_dir plus the base grasp
    pack_first_id: str
    bundle: Path  #: a tiny bundle trained on the pack's grasps
    tekscan: Path
    mat_tree: Path  #: Kinesthetic-Data/..., Tactile_Data_Norm/...
    mat_files: tuple[str, ...]  #: relative to mat_tree, the files a .mat mutant replaces


def _grasp_bytes(label: str, seed: int) -> bytes:
    from haptic.dataset.hdf5io import encode_grasp
    from haptic.dataset.synthetic import synthetic_grasp

    return encode_grasp(synthetic_grasp(label, seed=seed, ep_s=EP_S))


def _file_name(data: bytes) -> str:
    import h5py

    from haptic.dataset import schema as S

    with h5py.File(io.BytesIO(data), "r") as f:
        label, uuid = f.attrs[S.ATTR_LABEL], f.attrs[S.ATTR_UUID]
    return S.grasp_file_name(str(label), str(uuid))


#: a pack records when and from where it was packed; packing at a fixed (frozen) time from a
#: fixed folder makes its bytes the same on every run, and leaves its own hashes intact
_PACK_FROM = Path(f"/tmp/haptic-fuzz-seed-{os.getuid()}/grasps")
_PACK_TIME = datetime(2026, 1, 1, tzinfo=UTC)


class _FrozenDatetime(datetime):
    @classmethod
    def now(cls, tz=None):
        return _PACK_TIME if tz is not None else _PACK_TIME.replace(tzinfo=None)


def _pack_pinned(src: Path, out: Path) -> None:
    import fcntl

    import haptic.dataset.pack as pack_module

    _PACK_FROM.parent.mkdir(parents=True, exist_ok=True)
    with open(_PACK_FROM.parent / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # two campaigns may build seeds at once
        if _PACK_FROM.exists():
            shutil.rmtree(_PACK_FROM)
        shutil.copytree(src, _PACK_FROM)
        saved = getattr(pack_module, "datetime", None)
        pack_module.datetime = _FrozenDatetime
        try:
            pack_module.pack_dataset(_PACK_FROM, out)
        finally:
            pack_module.datetime = saved
            shutil.rmtree(_PACK_FROM)


#: scipy writes the time of writing into the 116-byte text header of a .mat file
_MAT_HEADER = b"MATLAB 5.0 MAT-file, written by the haptic fuzzer's seed builder".ljust(116)


def _savemat(path: Path, variables: dict, **kw) -> None:
    import scipy.io

    scipy.io.savemat(path, variables, **kw)
    data = bytearray(path.read_bytes())
    data[:116] = _MAT_HEADER
    path.write_bytes(bytes(data))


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


def tekscan_export(rows: int = 6, cols: int = 8, frames: int = 4, seed: int = 0) -> bytes:
    """An I-Scan "Save ASCII" movie in the layout of the shared real export."""
    rng = np.random.default_rng(seed)
    lines = [
        "DATA_TYPE MOVIE",
        "VERSION Tekscan Pressure Measurement System 6.10I",
        "HARDWARE 102-B578",
        "MAP_VERSION 6.4",
        "HW_TYPE 3",
        "VersaPogoFsx 0",
        r"FILENAME C:\Documents and Settings\guest\Desktop\fuzz.fsx",
        "SENSOR_TYPE 6900",
        f"ROWS {rows}",
        f"COLS {cols}",
        "ROW_SPACING 0.127 centimeters",
        "COL_SPACING 0.127 centimeters",
        "SENSEL_AREA 0.016129 cm2",
        "NOISE_THRESHOLD 3",
        "SECONDS_PER_FRAME 0.1",
        "MICRO_SECOND 0",
        "TIME 12/2/2019 6:21:52.34PM",
        "SENSITIVITY S-21",
        "MAP_INDEX 0",
        "SUBMAP 0",
        "START_FRAME 1",
        f"END_FRAME {frames}",
        "UNITS raw",
        "MIRROR_ROW 0",
        "MIRROR_COL 0",
        "COMMENTS:",
        "finger 3, sponge",
        "CALIBRATION_POINT_1 40.5 N",
        "ASCII_DATA @@",
        "",
    ]
    for n in range(1, frames + 1):
        cells = rng.integers(0, 256, (rows, cols)).astype(float)
        cells[0, :] = np.nan
        cells[:, 0] = np.nan
        lines.append(
            f"Frame {n}, {0.1 * (n - 1):g},, 12/2/2019 6:21:52.34PM,,,Raw Sum=,,"
            f"{int(np.nansum(cells))}"
        )
        for r in range(rows):
            lines.append(",".join("B" if np.isnan(v) else f"{int(v)}" for v in cells[r]))
        lines.append("")
    lines.append("@@")
    return ("\r\n".join(lines) + "\r\n").encode("cp1252")


def _mat_tree(root: Path) -> tuple[str, ...]:
    rng = np.random.default_rng(0)
    files = []
    for obj, numbers, tactile in (("cube_", (1, 2), True), ("pen_", (1,), False)):
        for n in numbers:
            rel = f"Kinesthetic-Data/{obj}/{obj}{n}.mat"
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            _savemat(root / rel, {"datos2": 30 + 20 * rng.random((4, 41))})
            files.append(rel)
            if tactile:
                rel = f"Tactile_Data_Norm/{obj}/{obj}{n}.mat"
                (root / rel).parent.mkdir(parents=True, exist_ok=True)
                frames = rng.integers(0, 256, (50, 28, 21)) / 255
                _savemat(root / rel, {"frames2": frames}, do_compression=n == 2)
                files.append(rel)
    return tuple(files)


def _layout(root: Path) -> dict:
    return {
        "grasp_dir": root / "grasps",
        "pack": root / "pack.h5",
        "bundle": root / "bundle.pt",
        "tekscan": root / "iscan.csv",
        "mat_tree": root / "lhf",
    }


def build_seeds(work: Path) -> Seeds:
    """Make (or reuse) the seeds under ``work/seeds``. Runs torch: call it in a child."""
    root = work / "seeds"
    done = root / "done.json"
    lay = _layout(root)
    if done.exists():
        meta = json.loads(done.read_text())
        return Seeds(
            root=root,
            grasp_dir=lay["grasp_dir"],
            base_grasp=root / meta["base_grasp"],
            pack=lay["pack"],
            pack_first_id=meta["pack_first_id"],
            bundle=lay["bundle"],
            tekscan=lay["tekscan"],
            mat_tree=lay["mat_tree"],
            mat_files=tuple(meta["mat_files"]),
        )
    if root.exists():
        shutil.rmtree(root)
    root.mkdir(parents=True)
    gdir = lay["grasp_dir"]
    gdir.mkdir()
    for i, label in enumerate(GOOD_LABELS):
        data = _grasp_bytes(label, seed=i)
        (gdir / _file_name(data)).write_bytes(data)
    base = _grasp_bytes(BASE_LABEL, seed=99)
    base_path = root / _file_name(base)
    base_path.write_bytes(base)

    import h5py

    from haptic.classify.bundle import save_bundle
    from haptic.classify.deploy import train_bundle
    from haptic.dataset.arrays import load_arrays

    packsrc = root / "packsrc"
    shutil.copytree(gdir, packsrc)
    shutil.copy(base_path, packsrc / base_path.name)
    _pack_pinned(packsrc, lay["pack"])
    with h5py.File(lay["pack"], "r") as f:
        first_id = f["grasp_ids"][0].decode()
    save_bundle(
        lay["bundle"],
        train_bundle(load_arrays(lay["pack"]), _tiny_preset(), train_per_class=None, seed=0),
    )
    shutil.rmtree(packsrc)
    lay["tekscan"].write_bytes(tekscan_export())
    mat_files = _mat_tree(lay["mat_tree"])
    done.write_text(
        json.dumps(
            {"base_grasp": base_path.name, "pack_first_id": first_id, "mat_files": mat_files}
        )
    )
    return build_seeds(work)

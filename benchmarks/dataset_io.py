"""Dataset I/O figures, printed as one JSON object.

    python benchmarks/dataset_io.py [--lhf ../shared/datasets/lstm-haptic-fusion] [--writes 20]

- import of the published dataset (all grasps) and validate of the result;
- durable write time per grasp (temp file + fsync + rename + directory fsync), against a
  plain non-durable write of the same bytes in the same run as the baseline;
- load into training arrays from the packed file, against loading the directory.
Everything is written under a temporary directory that is removed at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from haptic.dataset.arrays import load_arrays  # noqa: E402
from haptic.dataset.hdf5io import encode_grasp  # noqa: E402
from haptic.dataset.importers.lhf import import_lhf  # noqa: E402
from haptic.dataset.pack import pack_dataset  # noqa: E402
from haptic.dataset.store import DatasetStore  # noqa: E402
from haptic.dataset.synthetic import synthetic_grasp  # noqa: E402
from haptic.dataset.validate import validate  # noqa: E402


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument(
        "--lhf", default=str(REPO.parent / "shared" / "datasets" / "lstm-haptic-fusion")
    )
    ap.add_argument("--writes", type=int, default=20, help="grasps for the write timing")
    ap.add_argument(
        "--ep-seconds", type=float, default=40.0, help="EP length of the synthetic grasps"
    )
    args = ap.parse_args()
    out: dict = {
        "machine": f"{platform.machine()} {os.cpu_count()} cpu(s), {platform.system()}",
        "python": platform.python_version(),
    }
    with tempfile.TemporaryDirectory(prefix="haptic-bench-") as tmp:
        tmp_path = Path(tmp)
        # durable writes of full-size grasps (raw streams of a whole EP), and the baseline
        grasps = [
            synthetic_grasp("bench", seed=i, ep_s=args.ep_seconds, tactile_hz=100.0)
            for i in range(args.writes)
        ]
        encoded = [encode_grasp(g) for g in grasps]
        store = DatasetStore(tmp_path / "writes")
        durable = [(_timed(lambda g=g: store.write(g)))[1] for g in grasps]
        plain_dir = tmp_path / "plain"
        plain_dir.mkdir()
        plain = []
        for i, data in enumerate(encoded):

            def write_plain(i=i, data=data):
                with open(plain_dir / f"{i}.h5", "wb") as f:
                    f.write(data)

            plain.append(_timed(write_plain)[1])
        out["write"] = {
            "grasps": args.writes,
            "ep_seconds": args.ep_seconds,
            "file_mb": round(statistics.mean(len(b) for b in encoded) / 1e6, 3),
            "durable_write_s_median": round(statistics.median(durable), 4),
            "durable_write_s_max": round(max(durable), 4),
            "baseline_plain_write_s_median": round(statistics.median(plain), 5),
        }
        # encoding (HDF5 + gzip of the raw tactile frames) is part of every write
        enc_times = [_timed(lambda g=g: encode_grasp(g))[1] for g in grasps[:5]]
        out["write"]["encode_s_median"] = round(statistics.median(enc_times), 4)

        lhf = Path(args.lhf)
        if lhf.is_dir():
            dest = tmp_path / "lhf"
            report, t_import = _timed(lambda: import_lhf(lhf, dest))
            vrep, t_validate = _timed(lambda: validate(dest))
            packed = tmp_path / "lhf.h5"
            _, t_pack = _timed(lambda: pack_dataset(dest, packed))
            arr_dir, t_dir = _timed(lambda: load_arrays(dest))
            arr_pack, t_packed = _timed(lambda: load_arrays(packed))
            assert arr_dir.fingerprint == arr_pack.fingerprint
            out["lhf"] = {
                "grasps": report.imported,
                "objects": len(report.objects),
                "import_s": round(t_import, 2),
                "validate_s": round(t_validate, 2),
                "validate_errors": vrep.count("error"),
                "validate_warnings": vrep.count("warn"),
                "pack_s": round(t_pack, 2),
                "packed_mb": round(packed.stat().st_size / 1e6, 1),
                "dataset_dir_mb": round(sum(p.stat().st_size for p in dest.iterdir()) / 1e6, 1),
                "load_arrays_packed_s": round(t_packed, 3),
                "baseline_load_arrays_directory_s": round(t_dir, 3),
            }
        else:
            out["lhf"] = None
    print(json.dumps(out))


if __name__ == "__main__":
    main()

"""How fast `haptic view` answers on a real dataset: the overview of every grasp and a grasp
page, served over HTTP from 127.0.0.1, against the baseline of reading the dataset's
attributes the way `haptic info` does (the same run, the same machine).

    python benchmarks/view_speed.py DATASET [--model lhf] [--grasps 5]

DATASET: a dataset directory (e.g. the published grasps: haptic import lhf
../shared/datasets/lstm-haptic-fusion -o lhf). Prints one JSON object.
"""

from __future__ import annotations

import argparse
import http.client
import json
import statistics
import time


def _get(address, path: str) -> tuple[float, int]:
    t = time.perf_counter()
    c = http.client.HTTPConnection(*address, timeout=600)
    c.request("GET", path)
    r = c.getresponse()
    n = len(r.read())
    c.close()
    assert r.status == 200, (path, r.status)
    return time.perf_counter() - t, n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("--model", default=None)
    ap.add_argument("--grasps", type=int, default=5, help="grasp pages timed")
    ap.add_argument("--repeat", type=int, default=5, help="overview requests timed")
    a = ap.parse_args()

    from haptic.dataset.info import dataset_info
    from haptic.view.catalog import Catalog
    from haptic.view.server import Site, make_server, start_in_thread

    t = time.perf_counter()
    info = dataset_info(a.dataset)
    baseline_s = time.perf_counter() - t

    catalog = Catalog(a.dataset, model=a.model)
    t = time.perf_counter()
    catalog.load()
    rows_s = time.perf_counter() - t
    t = time.perf_counter()
    catalog.validate_now()
    validate_s = time.perf_counter() - t
    if a.model:
        catalog.recogniser  # noqa: B018 -- loaded before the timing, as the command does

    server = make_server(Site(catalog, live=True))
    start_in_thread(server)
    addr = server.server_address
    overview = [_get(addr, "/index.html") for _ in range(a.repeat)]
    step = max(1, len(catalog.rows) // a.grasps)
    chosen = [r for r in catalog.rows[::step] if r.readable][: a.grasps]
    cold = [_get(addr, "/" + r.page) for r in chosen]
    warm = [_get(addr, "/" + r.page) for r in chosen]
    server.shutdown()
    print(
        json.dumps(
            {
                "dataset": a.dataset,
                "grasps": len(catalog.rows),
                "findings": len(catalog.report.findings),
                "model": a.model,
                "baseline_dataset_info_s": round(baseline_s, 3),
                "startup_read_rows_s": round(rows_s, 3),
                "startup_validate_s": round(validate_s, 3),
                "overview_s_median": round(statistics.median(x for x, _ in overview), 4),
                "overview_s_max": round(max(x for x, _ in overview), 4),
                "overview_bytes": overview[0][1],
                "grasp_page_first_view_s_median": round(statistics.median(x for x, _ in cold), 4),
                "grasp_page_first_view_s_max": round(max(x for x, _ in cold), 4),
                "grasp_page_cached_s_median": round(statistics.median(x for x, _ in warm), 4),
                "grasp_page_bytes_median": int(statistics.median(n for _, n in cold)),
                "grasps_timed": len(chosen),
                "objects": info["object_count"],
            }
        )
    )


if __name__ == "__main__":
    main()

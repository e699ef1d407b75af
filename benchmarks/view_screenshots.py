"""Screenshots of the three page kinds of `haptic view` for docs/figures/ (headless Debian
chromium through Playwright; not part of the tests). Prints one JSON object naming them.

    python benchmarks/view_screenshots.py DATASET [--report R] [--model lhf] [--grasp KEY]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

OUT = Path(__file__).resolve().parent.parent / "docs" / "figures"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("--report", default=None)
    ap.add_argument("--model", default=None)
    ap.add_argument("--grasp", default=None, help="page key of the grasp shown")
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--prefix", default="view_", help="of the file names written")
    a = ap.parse_args()

    from playwright.sync_api import sync_playwright

    from haptic.view.catalog import Catalog
    from haptic.view.evaluation_view import load_evaluation
    from haptic.view.server import Site, make_server, start_in_thread, url

    catalog = Catalog(a.dataset, model=a.model)
    catalog.load()
    catalog.validate_now()
    ev = load_evaluation(a.report) if a.report else None
    server = make_server(Site(catalog, ev))
    start_in_thread(server)
    base = url(server)
    # by default the first grasp with both modalities: the page then shows everything
    both = [r for r in catalog.rows if len(r.modalities) == 2] or [
        r for r in catalog.rows if r.readable
    ]
    row = catalog.by_key[a.grasp] if a.grasp else both[0]
    shots = {"view_overview.png": "index.html", "view_grasp.png": row.page}
    if ev is not None:
        shots["view_evaluation.png"] = "evaluation.html"
    written = {}
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path="/usr/bin/chromium", args=["--no-sandbox"])
        page = b.new_page(viewport={"width": 1280, "height": 1400})
        for name, path in shots.items():
            page.goto(base + path, timeout=120_000)
            page.wait_for_selector("body[data-ready='1']", timeout=120_000)
            if page.query_selector("#step"):  # the middle of the squeeze, not its empty start
                page.fill("#step", "10")
                page.dispatch_event("#step", "input")
            target = Path(a.out) / (a.prefix + name[len("view_") :])
            # a grasp page whole (its raw plots are at the bottom); the overview to one screen
            page.screenshot(path=str(target), full_page=name == "view_grasp.png")
            written[target.name] = base + path
        b.close()
    server.shutdown()
    print(
        json.dumps({"dataset": a.dataset, "report": a.report, "model": a.model, "written": written})
    )


if __name__ == "__main__":
    main()

"""The pages in a real headless browser (Debian's chromium, driven by Playwright): each page
kind loads with no console error, requests nothing from another host, and a label holding
markup renders as text and runs nothing."""

from __future__ import annotations

import shutil

import pytest
from _view_site import XSS_LABELS, shared_site

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
if not shutil.which("chromium"):
    pytest.skip(
        "needs Debian's chromium package (apt-get install chromium)", allow_module_level=True
    )
sync_api = pytest.importorskip(
    "playwright.sync_api", reason="needs playwright (pip install -e '.[dev]')"
)

# a page script that set this, or any dialog, means text from the dataset ran
HOOK = "window.__xss = undefined; window.alert = () => { window.__alerted = true; };"


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    from haptic.view.server import Site, make_server, start_in_thread, url

    catalog, evaluation = shared_site(tmp_path_factory)
    server = make_server(Site(catalog, evaluation, live=True))
    start_in_thread(server)
    yield catalog, url(server)
    server.shutdown()
    server.server_close()


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"], headless=True)
        yield b
        b.close()


def _visit(browser, address: str) -> tuple[object, list[str], list[str]]:
    page = browser.new_page()
    errors, requests = [], []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("dialog", lambda d: (errors.append("dialog: " + d.message), d.dismiss()))
    page.on("request", lambda r: requests.append(r.url))
    page.add_init_script(HOOK)
    page.goto(address, timeout=60_000)
    page.wait_for_selector("body[data-ready='1']", timeout=60_000)
    return page, errors, requests


def _same_host(requests: list[str], base: str) -> list[str]:
    return [u for u in requests if not (u.startswith(base) or u.startswith("data:"))]


def test_every_page_kind_loads_clean_and_markup_in_labels_runs_nothing(site, browser):
    """No console error, no request to another host, the script ran to its end; a label
    holding markup is shown as text: no dialog, no image, no script but the page's own two,
    and the global the injected script would set stays unset."""
    catalog, base = site
    rows = [next(r for r in catalog.rows if r.label == label) for label in XSS_LABELS]
    for path, shown in (
        (rows[0].page, XSS_LABELS[:1]),
        (rows[1].page, XSS_LABELS[1:]),
        ("index.html", XSS_LABELS),
        ("evaluation.html", XSS_LABELS[:1]),
    ):
        page, errors, requests = _visit(browser, base + path)
        assert errors == [], (path, errors)
        assert _same_host(requests, base) == [], path
        drawn = "document.querySelectorAll('canvas').length || document.getElementById('shown').textContent"
        assert page.evaluate(drawn), path
        assert page.evaluate("window.__xss === undefined && !window.__alerted"), path
        assert page.evaluate("document.images.length") == 0, path
        assert page.evaluate("document.scripts.length") == 2, path
        text = page.inner_text("main")
        assert all(label in text for label in shown), path
        page.close()


def test_filters_hide_the_other_objects(site, browser):
    catalog, base = site
    page, errors, _ = _visit(browser, base + "index.html")
    page.select_option("select[data-filter='object']", "sponge_tube")
    visible = page.evaluate(
        "Array.from(document.querySelectorAll('#grasps tbody tr')).filter(r => !r.hidden).length"
    )
    assert visible == sum(r.label == "sponge_tube" for r in catalog.rows)
    assert errors == []
    page.close()


def test_tactile_slider_draws_each_step(site, browser):
    catalog, base = site
    page, errors, _ = _visit(browser, base + catalog.rows[0].page)
    assert page.get_attribute("#step", "max") == "20"
    page.fill("#step", "20")
    page.dispatch_event("#step", "input")
    assert page.inner_text("#step-label").startswith("step 21 of 21")
    assert errors == []
    page.close()


def test_static_folder_opens_from_disk(site, browser, tmp_path):
    from haptic.view.server import Site
    from haptic.view.static import write_static

    catalog, _ = site
    out = tmp_path / "pages"
    write_static(Site(catalog), out)
    for path in ("index.html", catalog.rows[0].page):
        page, errors, requests = _visit(browser, (out / path).as_uri())
        assert errors == [], (path, errors)
        assert all(u.startswith("file://") or u.startswith("data:") for u in requests), requests
        page.close()

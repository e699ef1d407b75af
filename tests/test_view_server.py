"""The view server without a browser: read-only, 127.0.0.1 only, no path outside its pages,
text from files escaped, the static export, and the command's errors."""

from __future__ import annotations

import http.client
import json

import pytest
from _view_site import XSS_LABELS, make_dataset, shared_site
from click.testing import CliRunner


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    from haptic.view.server import Site, make_server, start_in_thread

    catalog, evaluation = shared_site(tmp_path_factory)
    server = make_server(Site(catalog, evaluation, live=True))
    start_in_thread(server)
    yield catalog, server
    server.shutdown()
    server.server_close()


def _ask(server, method: str, path: str, host: str | None = None):
    c = http.client.HTTPConnection(*server.server_address, timeout=60)
    c.putrequest(method, path, skip_host=host is not None, skip_accept_encoding=True)
    if host is not None:
        c.putheader("Host", host)
    c.endheaders()
    r = c.getresponse()
    body = r.read()
    c.close()
    return r, body


def test_binds_loopback_only_on_a_free_port(served):
    _, server = served
    host, port = server.server_address
    assert host == "127.0.0.1" and port > 0


@pytest.mark.parametrize("method", ["POST", "PUT", "DELETE", "PATCH", "HEAD", "OPTIONS"])
def test_only_get_is_answered(served, method):
    _, server = served
    r, _ = _ask(server, method, "/index.html")
    assert r.status == 405 and r.getheader("Allow") == "GET"


@pytest.mark.parametrize(
    "path",
    [
        "/../../../../etc/passwd",
        "/static/../../../../etc/passwd",
        "/static/..%2f..%2f__init__.py",
        "/static/server.py",
        "/grasp/..%2f..%2fetc%2fpasswd.html",
        "/grasp/../index.html",
        "/%2e%2e/%2e%2e/etc/passwd",
        "//etc/passwd",
        "/grasp/ball--x.h5",
        "/evaluation.json",
        "http://127.0.0.1/../etc/passwd",
    ],
)
def test_no_path_outside_the_pages(served, path):
    _, server = served
    r, body = _ask(server, "GET", path)
    assert r.status == 404, (path, body[:80])
    assert b"root:" not in body


def test_a_grasp_page_is_found_by_its_key_only(served):
    catalog, server = served
    r, body = _ask(server, "GET", "/" + catalog.rows[0].page)
    assert r.status == 200 and catalog.rows[0].file.encode() in body
    r, _ = _ask(server, "GET", "/grasp/" + catalog.rows[0].file + ".html")
    assert r.status == 404


def test_other_host_names_are_refused(served):
    _, server = served
    r, _ = _ask(server, "GET", "/index.html", host="attacker.example:80")
    assert r.status == 403


def test_headers_forbid_inline_script_and_other_hosts(served):
    _, server = served
    r, _ = _ask(server, "GET", "/index.html")
    csp = r.getheader("Content-Security-Policy")
    assert "script-src 'self'" in csp and "default-src 'none'" in csp
    assert "unsafe-inline" not in csp
    assert r.getheader("X-Content-Type-Options") == "nosniff"
    r, _ = _ask(server, "GET", "/static/app.js")
    assert r.status == 200 and r.getheader("Content-Type").startswith("text/javascript")


def test_every_page_kind_escapes_labels(served):
    catalog, server = served
    pages = ["/index.html", "/evaluation.html"] + ["/" + r.page for r in catalog.rows]
    for path in pages:
        r, body = _ask(server, "GET", path)
        assert r.status == 200, path
        text = body.decode()
        for label in XSS_LABELS:
            assert label not in text, path
        # the page's data block holds no '<': it cannot end its own script element
        start = text.index('id="page-data">') + len('id="page-data">')
        assert "<" not in text[start : text.index("</script>", start)], path
        assert "http://" not in text and "https://" not in text, path


def test_script_json_escapes_what_could_end_a_script():
    from haptic.view.safe import script_json

    s = script_json({"a": "</script><!-- & \u2028\u2029", "n": float("nan")})
    assert not set("<>&\u2028\u2029") & set(s)
    assert json.loads(s) == {"a": "</script><!-- & \u2028\u2029", "n": None}


def test_overview_counts_and_findings_come_from_validate(served):
    catalog, server = served
    _, body = _ask(server, "GET", "/index.html")
    text = body.decode()
    assert f"<td>grasps</td><td>{len(catalog.rows)}</td>" in text
    for f in catalog.report.findings:
        assert f.code in text


def test_static_export_writes_every_page_and_refuses_a_used_folder(served, tmp_path):
    from haptic.errors import HapticError
    from haptic.view.server import Site
    from haptic.view.static import write_static

    catalog, _ = served
    out = tmp_path / "pages"
    paths = write_static(Site(catalog), out)
    assert (out / "index.html").is_file() and (out / "static" / "app.js").is_file()
    assert all((out / p).is_file() for p in paths)
    assert len([p for p in paths if p.startswith("grasp/")]) == len(catalog.rows)
    with pytest.raises(HapticError, match="not an empty folder"):
        write_static(Site(catalog), out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pages"]  # no temporary left


def test_command_errors_are_one_line(tmp_path):
    from haptic.cli import cli

    (tmp_path / "empty").mkdir()
    r = CliRunner().invoke(cli, ["view", str(tmp_path / "empty")])
    assert r.exit_code == 1 and r.output.count("\n") == 1 and "no grasp files" in r.output
    r = CliRunner().invoke(cli, ["view", str(tmp_path / "empty"), "--report", str(tmp_path)])
    assert r.exit_code == 1 and "error:" in r.output


def test_command_static_json(tmp_path, served):
    from haptic.cli import cli

    catalog, _ = served
    r = CliRunner().invoke(
        cli, ["view", str(catalog.path), "--static", str(tmp_path / "o"), "--json"]
    )
    assert r.exit_code == 0, r.output
    doc = json.loads(r.output.strip().splitlines()[-1])
    assert doc["pages"] == len(catalog.rows) + 2 + 1  # the grasps, two assets, the overview


@pytest.mark.parametrize("how", ["SIGINT", "SIGTERM"])
def test_the_command_serves_until_interrupted(served, how):
    """The real command line: prints the URL (127.0.0.1, a free port), serves, stops on Ctrl-C."""
    import os
    import signal
    import subprocess
    import sys
    from urllib.parse import urlsplit

    catalog, _ = served
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen(
        [sys.executable, "-m", "haptic", "view", str(catalog.path), "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        # a shell's background job starts with SIGINT ignored; the command's own default counts
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        doc = json.loads(p.stdout.readline())
        u = urlsplit(doc["url"])
        assert u.hostname == "127.0.0.1" and u.port and doc["grasps"] == len(catalog.rows)
        c = http.client.HTTPConnection(u.hostname, u.port, timeout=60)
        c.request("GET", "/index.html")
        assert c.getresponse().status == 200
        c.close()
        p.send_signal(getattr(signal, how))
        _, err = p.communicate(timeout=60)
        assert p.returncode == 0 and "stopped" in err
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


def test_a_grasp_damaged_after_the_start_gets_a_page_saying_so(tmp_path):
    from haptic.view import pages
    from haptic.view.catalog import Catalog

    catalog = Catalog(make_dataset(tmp_path / "d"))
    row = catalog.rows[0]
    (catalog.path / row.file).write_bytes(b"not HDF5 any more")
    text = pages.grasp_page(catalog, row)
    assert "cannot read it" in text and "file.unreadable" in text


def test_with_a_model_a_grasp_page_shows_the_top_3_of_each_classifier(served):
    from haptic.classify.recognise import SHOWN, Recogniser
    from haptic.view import pages
    from haptic.view.catalog import Catalog

    catalog, _ = served
    with_model = Catalog(catalog.path, model="lhf")
    row = next(r for r in with_model.rows if r.label == "ball")
    text = pages.grasp_page(with_model, row)
    expected = Recogniser("lhf").recognise(with_model.grasp(row))
    for name in SHOWN:
        if name in expected:
            first, p = expected[name][0]
            assert f"<td>{name}</td><td>{first} {100 * p:.0f}%</td>" in text
    assert "is unknown to the model" in text  # "ball" is not one of the published objects


def test_the_background_validation_hands_over_its_report_and_stops_at_once(served):
    import time

    from haptic.view import pages
    from haptic.view.background import BackgroundValidation
    from haptic.view.catalog import Catalog

    catalog, _ = served
    fresh = Catalog(catalog.path)
    assert "validation running" in pages.overview_page(fresh, live=True)
    job = BackgroundValidation(fresh)
    deadline = time.monotonic() + 300  # a hang detector only
    while fresh.report is None and not fresh.validation_error and time.monotonic() < deadline:
        time.sleep(0.1)
    assert fresh.validation_error == ""
    assert [f.code for f in fresh.report.findings] == [f.code for f in catalog.report.findings]
    assert "validation running" not in pages.overview_page(fresh, live=True)
    job.stop()
    other = BackgroundValidation(Catalog(catalog.path))
    other.stop()
    assert not other.proc.is_alive()

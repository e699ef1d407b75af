"""The read-only HTTP server: the standard library's ThreadingHTTPServer on 127.0.0.1.

Only GET of the listed pages and the package's own static files is answered; a URL is a key
into those lists, never a path on disk, so no request can reach another file.
"""

from __future__ import annotations

import logging
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from urllib.parse import urlsplit

from ..errors import HapticError
from . import pages

log = logging.getLogger(__name__)

HOST = "127.0.0.1"
#: scripts and styles only from this server; no inline script, no other host, no frames
CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
    "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
)
TYPES = {".js": "text/javascript; charset=utf-8", ".css": "text/css; charset=utf-8"}


def static_files() -> dict[str, bytes]:
    """The page assets shipped in the package (haptic/view/static)."""
    root = resources.files("haptic.view") / "static"
    return {f.name: f.read_bytes() for f in root.iterdir() if f.name.endswith(tuple(TYPES))}


class Site:
    """What the server and the static export both render: the URL -> page table."""

    def __init__(self, catalog, evaluation=None, *, live: bool = False) -> None:
        self.catalog, self.evaluation, self.live = catalog, evaluation, live
        self.static = static_files()

    def render(self, path: str) -> tuple[bytes, str] | None:
        """The body and type for a site path ("index.html", "grasp/KEY.html", ...), or None."""
        if path in ("", pages.OVERVIEW):
            return pages.overview_page(
                self.catalog, self.evaluation, live=self.live
            ).encode(), "text/html; charset=utf-8"
        if path == pages.EVALUATION and self.evaluation is not None:
            return pages.evaluation_page(
                self.catalog, self.evaluation
            ).encode(), "text/html; charset=utf-8"
        if path.startswith("grasp/") and path.endswith(".html"):
            row = self.catalog.by_key.get(path[len("grasp/") : -len(".html")])
            if row is not None and row.readable:
                return pages.grasp_page(
                    self.catalog, row, self.evaluation
                ).encode(), "text/html; charset=utf-8"
            return None
        if path.startswith("static/"):
            name = path[len("static/") :]
            if name in self.static:
                return self.static[name], TYPES[name[name.rindex(".") :]]
        return None


class Handler(BaseHTTPRequestHandler):
    server_version = "haptic-view"
    sys_version = ""
    site: Site  # set on the subclass made by serve()

    def _send(
        self, status: int, body: bytes, ctype: str = "text/plain; charset=utf-8", extra=()
    ) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Content-Security-Policy", CSP)
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        self.send_header("Cache-Control", "no-store")
        for k, v in extra:
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _host_ok(self) -> bool:
        # a page of another site that points a name at 127.0.0.1 (DNS rebinding) sends its own Host
        host = (self.headers.get("Host") or "").rsplit(":", 1)[0]
        return host in (HOST, "localhost")

    def do_GET(self) -> None:  # noqa: N802 -- the name http.server calls
        if not self._host_ok():
            self._send(HTTPStatus.FORBIDDEN, b"forbidden: this server answers 127.0.0.1 only\n")
            return
        path = urlsplit(self.path).path
        try:
            hit = self.site.render(path.lstrip("/")) if path.startswith("/") else None
        except Exception as exc:  # noqa: BLE001 -- one page failing must not stop the server
            log.exception("page %s failed", path)
            self._send(
                HTTPStatus.INTERNAL_SERVER_ERROR, f"error: {type(exc).__name__}: {exc}\n".encode()
            )
            return
        if hit is None:
            self._send(HTTPStatus.NOT_FOUND, b"not found\n")
        else:
            self._send(HTTPStatus.OK, *hit)

    def _refuse(self) -> None:
        self._send(
            HTTPStatus.METHOD_NOT_ALLOWED,
            b"read-only: only GET is answered\n",
            extra=[("Allow", "GET")],
        )

    do_POST = do_PUT = do_DELETE = do_PATCH = do_HEAD = do_OPTIONS = do_TRACE = do_CONNECT = _refuse  # noqa: N815

    def log_message(self, format: str, *args) -> None:  # noqa: A002 -- http.server's name
        log.debug("%s " + format, self.address_string(), *args)


def make_server(site: Site, port: int = 0) -> ThreadingHTTPServer:
    """Bound to 127.0.0.1 (port 0: a free one); serve_forever() is the caller's."""
    handler = type("SiteHandler", (Handler,), {"site": site})
    try:
        server = ThreadingHTTPServer((HOST, port), handler)
    except OSError as exc:
        raise HapticError(
            f"cannot listen on {HOST}:{port}: {exc.strerror or exc}",
            hint="leave --port out for a free port, or give one that no program uses",
        ) from None
    server.daemon_threads = True
    return server


def url(server: ThreadingHTTPServer) -> str:
    return f"http://{HOST}:{server.server_address[1]}/"


def start_in_thread(server: ThreadingHTTPServer) -> threading.Thread:
    t = threading.Thread(target=server.serve_forever, name="haptic-view", daemon=True)
    t.start()
    return t

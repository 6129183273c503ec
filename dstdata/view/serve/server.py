"""The HTTP side of ``dstdata serve``: a read-only, store-confined web server.

Standard library only (:class:`http.server.ThreadingHTTPServer`); the page is the package
data ``dstdata/view/serve/static/`` and everything it shows comes from
:mod:`dstdata.view.serve.views`.

Routes (``GET`` and ``HEAD``; any other method is 405):

=====================================================  ===================================
``/``                                                  the page (``static/index.html``)
``/static/<file>``                                     the page's script and style sheet
``/api/store``                                         JSON: store, domains, intrinsics
``/api/frames?domain=D&offset=O&limit=L``              JSON: one page of the frame grid
``/api/frame?domain=D&index=I``                        JSON: one frame's row and planes
``/api/pixel?domain=D&index=I&x=X&y=Y``                JSON: every plane at one pixel
``/plane.png?domain=D&index=I&name=N``                 PNG of array or layer ``N``
``/thumb.png?domain=D&index=I``                        PNG thumbnail of the RGB
``/points.bin?domain=D&index=I``                       sparse depth as a point list
=====================================================  ===================================

Confinement: no request names a file.  Domain and plane names are looked up in the store's
own listing (``Store.domains``, ``Domain.array_names``, ``Domain.layers``) and anything else
is 404; static files come from a fixed list read from the package at start.  A request path
holding ``..``, a backslash or a NUL — also percent-encoded, once or twice — or starting with
``//`` is refused with 400 before routing.  When bound to a loopback address the ``Host``
header must name that address or ``localhost`` (no DNS rebinding).
"""

from __future__ import annotations

import json
import logging
import socket
import threading
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any
from urllib.parse import parse_qs, unquote, urlsplit

from dstdata.errors import (
    ArrayNotFoundError,
    DomainNotFoundError,
    DstDataError,
    FrameIndexError,
    IncompleteStoreError,
    UsageError,
)
from dstdata.store import Domain, Store, open_store
from dstdata.view.serve import views

__all__ = ["MAX_PAGE", "StoreBrowser", "StoreServer", "make_server"]

log = logging.getLogger(__name__)

#: The most frames one ``/api/frames`` request returns.
MAX_PAGE = 500

_CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                  ".css": "text/css; charset=utf-8", ".svg": "image/svg+xml"}
_CSP = ("default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob:; "
        "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'")


class HttpError(Exception):
    """A request refused with ``status``; ``message`` goes to the client as JSON."""

    def __init__(self, status: HTTPStatus, message: str) -> None:
        super().__init__(message)
        self.status = status


def _static_files() -> dict[str, bytes]:
    """The page's files (package data), read once: name → bytes."""
    root = resources.files("dstdata.view.serve") / "static"
    return {p.name: p.read_bytes() for p in root.iterdir() if p.is_file()}


class StoreBrowser:
    """The opened store and its domains, shared by the request threads (read-only).

    Domains are opened once and kept; :meth:`refresh` re-reads the manifest (what other
    processes committed since) and drops the domains whose entry changed."""

    def __init__(self, store: Store) -> None:
        self.store = store
        self._domains: dict[str, Domain] = {}
        self._lock = threading.Lock()

    def refresh(self) -> None:
        with self._lock:
            before = self.store.manifest
            self.store.reload()
            after = self.store.manifest
            for name in list(self._domains):
                if before["domains"].get(name) != after["domains"].get(name):
                    del self._domains[name]

    def domain(self, name: str | None) -> Domain:
        """Committed domain ``name`` (404 for anything the store does not list)."""
        if name is None:
            raise HttpError(HTTPStatus.BAD_REQUEST, "missing parameter 'domain'")
        with self._lock:
            if name not in self._domains:
                if name not in self.store.domains:  # the store's own listing, nothing else
                    raise HttpError(HTTPStatus.NOT_FOUND,
                                    f"no domain {name!r}; the store has {list(self.store.domains)}")
                self._domains[name] = self.store.domain(name)
            return self._domains[name]


def _one(query: dict[str, list[str]], key: str, default: str | None = None) -> str | None:
    values = query.get(key)
    if not values:
        return default
    if len(values) > 1:
        raise HttpError(HTTPStatus.BAD_REQUEST, f"parameter {key!r} given {len(values)} times")
    return values[0]


def _int(query: dict[str, list[str]], key: str, default: int | None = None) -> int:
    text = _one(query, key)
    if text is None:
        if default is None:
            raise HttpError(HTTPStatus.BAD_REQUEST, f"missing parameter {key!r}")
        return default
    if not text.isascii() or not text.isdigit() or len(text) > 12:
        raise HttpError(HTTPStatus.BAD_REQUEST,
                        f"parameter {key}={text!r}: expected a non-negative integer")
    return int(text)


def _index(domain: Domain, query: dict[str, list[str]]) -> int:
    index = _int(query, "index")
    if index >= len(domain):
        raise HttpError(HTTPStatus.NOT_FOUND, f"frame index {index}: domain {domain.name!r} "
                        f"has {len(domain)} frames (0..{len(domain) - 1})")
    return index


def _plane(domain: Domain, query: dict[str, list[str]], default: str | None = None) -> str:
    name = _one(query, "name", default)
    if name is None:
        raise HttpError(HTTPStatus.BAD_REQUEST, "missing parameter 'name'")
    if name not in domain.array_names and name not in domain.layers:
        raise HttpError(HTTPStatus.NOT_FOUND, f"domain {domain.name!r} has no array or layer "
                        f"{name!r}; it has {[*domain.array_names, *domain.layers]}")
    return name


def _unsafe_path(path: str) -> bool:
    """True for ``..`` segments, backslashes, NULs (plain or percent-encoded up to twice) and
    paths starting with ``//`` (read as a host by some clients)."""
    text = path
    for _ in range(3):
        if ".." in text or "\\" in text or "\x00" in text or text.startswith("//"):
            return True
        text = unquote(text)
    return False


class _Handler(BaseHTTPRequestHandler):
    server: StoreServer
    protocol_version = "HTTP/1.1"
    server_version = "dstdata-serve"

    # -- plumbing -----------------------------------------------------------------------
    def log_message(self, format: str, *args: Any) -> None:
        log.info("%s %s", self.address_string(), format % args)

    def _send(self, status: HTTPStatus, body: bytes, content_type: str,
              headers: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, obj: Any, status: HTTPStatus = HTTPStatus.OK) -> None:
        body = json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()
        self._send(status, body, "application/json", {"Cache-Control": "no-store"})

    def _refuse(self, status: HTTPStatus, message: str) -> None:
        self._json({"error": message, "status": int(status)}, status)

    def _cached(self, tag: str, make: Callable[[], bytes], content_type: str) -> None:
        """``make()`` with an ETag: a request that already holds ``tag`` gets 304."""
        etag = f'"{tag}"'
        if etag in (self.headers.get("If-None-Match") or ""):
            self.send_response(HTTPStatus.NOT_MODIFIED)
            self.send_header("ETag", etag)
            self.send_header("Content-Length", "0")
            self.end_headers()
            return
        self._send(HTTPStatus.OK, make(), content_type,
                   {"ETag": etag, "Cache-Control": "no-cache"})

    def _host_ok(self) -> bool:
        allowed = self.server.allowed_hosts
        if allowed is None:
            return True
        host = (self.headers.get("Host") or "").strip().lower()
        return host in allowed

    # -- methods ------------------------------------------------------------------------
    def do_GET(self) -> None:
        try:
            if not self._host_ok():
                raise HttpError(HTTPStatus.BAD_REQUEST,
                                f"Host {self.headers.get('Host')!r} is not this server's")
            self._route()
        except HttpError as e:
            self._refuse(e.status, str(e))
        except (DomainNotFoundError, ArrayNotFoundError, FrameIndexError,
                IncompleteStoreError) as e:
            self._refuse(HTTPStatus.NOT_FOUND, f"{type(e).__name__}: {e}")
        except DstDataError as e:  # damage on disk: CorruptStoreError names domain and array
            log.warning("%s: %s: %s", self.path, type(e).__name__, e)
            self._refuse(HTTPStatus.INTERNAL_SERVER_ERROR, f"{type(e).__name__}: {e}")
        except (BrokenPipeError, ConnectionResetError):  # the page navigated away
            pass
        except Exception as e:
            log.exception("%s failed", self.path)
            self._refuse(HTTPStatus.INTERNAL_SERVER_ERROR, f"{type(e).__name__}: {e}")

    do_HEAD = do_GET

    def _not_allowed(self) -> None:
        self.close_connection = True  # a request body left unread must not pass for a request
        self._refuse(HTTPStatus.METHOD_NOT_ALLOWED,
                     f"{self.command} is not allowed: dstdata serve is read-only")

    do_POST = do_PUT = do_DELETE = do_PATCH = do_OPTIONS = _not_allowed

    # -- routes -------------------------------------------------------------------------
    def _route(self) -> None:
        raw_path = self.path.split("?", 1)[0]
        if _unsafe_path(raw_path):
            raise HttpError(HTTPStatus.BAD_REQUEST,
                            f"path {raw_path!r} is refused: it leaves the store browser")
        parts = urlsplit(self.path)
        path = parts.path
        try:
            query = parse_qs(parts.query, keep_blank_values=True, max_num_fields=16,
                             strict_parsing=bool(parts.query), errors="strict")
        except ValueError as e:
            raise HttpError(HTTPStatus.BAD_REQUEST, f"bad query string: {e}") from None
        browser = self.server.browser
        static = self.server.static
        if path in ("/", "/index.html"):
            self._send(HTTPStatus.OK, static["index.html"], _CONTENT_TYPES[".html"],
                       {"Content-Security-Policy": _CSP, "Cache-Control": "no-cache"})
        elif path.startswith("/static/"):
            name = path[len("/static/"):]
            if name not in static:
                raise HttpError(HTTPStatus.NOT_FOUND, f"no file {name!r} in the page")
            ext = name[name.rfind("."):]
            self._send(HTTPStatus.OK, static[name],
                       _CONTENT_TYPES.get(ext, "application/octet-stream"),
                       {"Cache-Control": "no-cache"})
        elif path == "/api/store":
            browser.refresh()
            self._json(views.store_summary(browser.store))
        elif path == "/api/frames":
            dom = browser.domain(_one(query, "domain"))
            limit = _int(query, "limit", 48)
            if not 1 <= limit <= MAX_PAGE:
                raise HttpError(HTTPStatus.BAD_REQUEST,
                                f"parameter limit={limit}: expected 1..{MAX_PAGE}")
            self._json(views.frames_page(dom, _int(query, "offset", 0), limit))
        elif path == "/api/frame":
            dom = browser.domain(_one(query, "domain"))
            self._json(views.frame_detail(dom, _index(dom, query)))
        elif path == "/api/pixel":
            dom = browser.domain(_one(query, "domain"))
            index, (w, h) = _index(dom, query), dom.canvas_size
            x, y = _int(query, "x"), _int(query, "y")
            if x >= w or y >= h:
                raise HttpError(HTTPStatus.NOT_FOUND,
                                f"pixel x={x}, y={y} is outside the {w}x{h} canvas")
            self._json(views.pixel_values(dom, index, x, y))
        elif path == "/plane.png":
            dom = browser.domain(_one(query, "domain"))
            index, name = _index(dom, query), _plane(dom, query)
            self._cached(f"{views.plane_version(dom, name)}-{index}-plane",
                         lambda: views.plane_png(dom, name, index), "image/png")
        elif path == "/thumb.png":
            dom = browser.domain(_one(query, "domain"))
            index = _index(dom, query)
            self._cached(f"{views.plane_version(dom, 'image')}-{index}-thumb",
                         lambda: views.thumbnail_png(dom, index), "image/png")
        elif path == "/points.bin":
            dom = browser.domain(_one(query, "domain"))
            index, name = _index(dom, query), _plane(dom, query, "depth")
            if views.plane_kind(dom, name) != "depth":
                raise HttpError(HTTPStatus.BAD_REQUEST,
                                f"{name!r} holds no depth; points are drawn from depth planes")
            self._cached(f"{views.plane_version(dom, name)}-{index}-points",
                         lambda: views.points_bin(dom, index, name),
                         "application/octet-stream")
        else:
            raise HttpError(HTTPStatus.NOT_FOUND, f"no such page {path!r}")


class StoreServer(ThreadingHTTPServer):
    """A :class:`ThreadingHTTPServer` over one :class:`StoreBrowser`; ``url`` is where it
    listens (the real port when 0 was asked for)."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, browser: StoreBrowser, host: str, port: int) -> None:
        self.address_family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.browser = browser
        self.static = _static_files()
        super().__init__((host, port), _Handler)
        self.host = host
        self.port = int(self.server_address[1])
        shown = f"[{host}]" if ":" in host else host
        self.url = f"http://{shown}:{self.port}/"
        self.allowed_hosts: set[str] | None = None
        if _is_loopback(host):
            self.allowed_hosts = {f"{h}:{self.port}" for h in
                                  ("localhost", "127.0.0.1", "[::1]", shown.lower())}


def _is_loopback(host: str) -> bool:
    return host in ("localhost", "::1") or host.startswith("127.")


def make_server(store: str | Store, *, host: str = "127.0.0.1", port: int = 0) -> StoreServer:
    """A server for ``store`` (a :class:`Store` or a path/URL opened with
    :func:`dstdata.open_store`) bound to ``host:port`` (port 0: a free one), not yet
    serving: call ``serve_forever()`` (and ``shutdown()`` / ``server_close()``)."""
    if not 0 <= port <= 65535:
        raise UsageError(f"--port {port}: expected 0..65535 (0: any free port)")
    opened = store if isinstance(store, Store) else open_store(store)
    if not _is_loopback(host):
        log.warning("--host %s: the store is readable by anyone who can reach this machine "
                    "on port %d", host, port)
    try:
        return StoreServer(StoreBrowser(opened), host, port)
    except OSError as e:
        raise UsageError(
            f"--host {host} --port {port}: cannot listen there ({e.strerror or e}); choose "
            "another port, or --port 0 for a free one"
        ) from None

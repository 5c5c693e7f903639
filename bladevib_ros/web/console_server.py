"""The live console's web server (stdlib): the page, the frame, the state, server-sent events, the click.

``GET /`` the page (``console.html``), ``/frame.jpg`` the latest overlay, ``/api/state``
(JSON), ``/events`` a ``text/event-stream`` of :meth:`ConsoleState.update` every
``PUSH_S``; ``POST /api/points`` ``{"x": px, "y": px, "role": "blade"|"fixed"}`` adds a
point, ``{"id": "P2", "x": px, "y": px}`` moves one (rectified pixels of the full frame).
Security (token, JSON-only POST, ``Origin`` check, 4 kB bodies): :func:`make_server`.
"""
from __future__ import annotations

import hmac
import json
import time
from collections.abc import Callable
from functools import partial
from http.server import ThreadingHTTPServer
from importlib.resources import files
from urllib.parse import parse_qs, urlsplit

from bladevib_ros.errors import InputError
from bladevib_ros.web.handler import PageHandler
from bladevib_ros.web.console_state import ConsoleState

MAX_BODY = 4096
PUSH_S = 0.1


class _Handler(PageHandler):
    def __init__(self, *args, state: ConsoleState, token: str, on_click: Callable, stop, **kwargs):
        self.state, self.token, self.on_click, self.stop = state, token, on_click, stop
        super().__init__(*args, **kwargs)

    def _allowed(self) -> bool:
        if not self.token:
            return True
        query = parse_qs(urlsplit(self.path).query)
        given = self.headers.get("X-Token") or (query.get("token") or [""])[0]
        return hmac.compare_digest(given.encode(), self.token.encode())

    def do_GET(self):
        if not self._allowed():
            return self._json(403, {"error": "token required"})
        path = urlsplit(self.path).path
        if path == "/":
            self._send(200, files("bladevib_ros.web").joinpath("console.html").read_bytes(), "text/html; charset=utf-8")
        elif path == "/frame.jpg":
            jpeg = self.state.frame_jpeg
            self._send(200, jpeg, "image/jpeg") if jpeg else self._json(404, {"error": "no frame yet"})
        elif path == "/api/state":
            self._json(200, self.state.update(0))
        elif path == "/events":
            self._events()
        else:
            self._json(404, {"error": f"no such page: {path}"})

    def _events(self) -> None:
        self.send_response(200)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        cursor, spectrum_seq = 0, -1
        try:
            while not self.stop.is_set():
                update = self.state.update(cursor, spectrum_seq)
                cursor, spectrum_seq = update["cursor"], update["spectrum_seq"]
                self.wfile.write(b"data: " + json.dumps(update).encode() + b"\n\n")
                self.wfile.flush()
                time.sleep(PUSH_S)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the page was closed

    def do_POST(self):
        if not self._allowed():
            return self._json(403, {"error": "token required"})
        if urlsplit(self.path).path != "/api/points":
            return self._json(404, {"error": f"no such action: {self.path}"})
        if self.headers.get("Content-Type", "").split(";")[0].strip() != "application/json":
            return self._json(415, {"error": "the body must be application/json"})
        origin = self.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc != self.headers.get("Host"):
            return self._json(403, {"error": f"requests from {origin} are not accepted"})
        try:
            length = int(self.headers.get("Content-Length") or 0)
        except ValueError:
            length = -1
        if not 0 < length <= MAX_BODY:
            return self._json(400, {"error": f"a JSON body of at most {MAX_BODY} bytes is needed"})
        try:
            doc = json.loads(self.rfile.read(length))
            if not isinstance(doc, dict):
                raise ValueError("the body must be a JSON object {x, y, role} or {id, x, y}")
            done = self.on_click(doc)
        except (InputError, ValueError) as exc:
            return self._json(400, {"error": str(exc)})
        self._json(200, done)


def make_server(state: ConsoleState, on_click: Callable, stop, host: str = "127.0.0.1", port: int = 0,
                token: str = "") -> ThreadingHTTPServer:
    """The server (not yet serving); ``on_click(body) -> {"added"|"moved": id}`` raises ValueError/InputError.

    With a ``token`` every request must carry it (``?token=`` or the ``X-Token`` header), else
    403 and nothing is served; the console gives one whenever it is bound to an address other
    than 127.0.0.1. A POST must be ``application/json`` (a page from another site cannot send
    that without a CORS preflight, which is never answered) and, when the browser says where
    it comes from (``Origin``), come from this server's own address. Bodies are limited to
    4 kB and validated; a bad click is a 400 with the reason. Server-sent events need no
    library and pass every proxy that passes HTTP; ``EventSource`` reconnects by itself.
    """
    try:
        server = ThreadingHTTPServer((host, port), partial(_Handler, state=state, token=token, on_click=on_click,
                                                           stop=stop))
    except (OSError, OverflowError) as exc:  # address in use or not ours; a port out of range
        raise InputError(f"cannot serve on {host}:{port}: {getattr(exc, 'strerror', None) or exc}") from None
    server.daemon_threads = True  # an open event stream must not hold up the exit
    return server


def address_line(server: ThreadingHTTPServer, token: str) -> str:
    """``console: http://HOST:PORT/`` (interfaces §9), with ``?token=`` when one is needed."""
    host, port = server.server_address[:2]
    return f"console: http://{host}:{port}/" + (f"?token={token}" if token else "")

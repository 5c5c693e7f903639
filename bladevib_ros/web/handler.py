"""The request handler the local pages share: quiet, uncached, JSON errors."""
from __future__ import annotations

import json
from http.server import BaseHTTPRequestHandler


class PageHandler(BaseHTTPRequestHandler):
    """No request log (the terminal shows the address line and errors only); every answer uncached."""

    def log_message(self, fmt, *args):
        pass

    def _send(self, code: int, body: bytes, ctype: str) -> None:
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, code: int, doc: dict) -> None:
        self._send(code, json.dumps(doc).encode(), "application/json")

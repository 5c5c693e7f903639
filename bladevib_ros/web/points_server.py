"""The editable points page of ``bladevib points --serve``.

A stdlib HTTP server on the first rectified frame: ``GET /`` the page
(``points.html``), ``/frame.png``, ``/api/points`` (the proposal as JSON);
``POST /api/preview`` tracks the posted points through the first seconds
(:class:`~bladevib_ros.core.tracker.MultiPointTracker`) and returns the
positions per frame; ``POST /api/save`` validates them as points.yaml does and
writes points.yaml and points.png.
"""
from __future__ import annotations

import json
import sys
from functools import partial
from http.server import ThreadingHTTPServer
from importlib.resources import files
from pathlib import Path

import cv2
import numpy as np

from bladevib_ros.core.types import PointsConfig
from bladevib_ros.errors import InputError
from bladevib_ros.web.handler import PageHandler

MAX_BODY = 1 << 20


def points_doc(points: PointsConfig) -> dict:
    """points.yaml's document (interfaces §1) of a PointsConfig, as the page edits it."""
    return {"measure_axis": points.measure_axis, "reference_length_mm": points.reference_length_mm,
            "mm_per_px": points.mm_per_px,
            "points": [{"id": p.id, "role": p.role, "x": p.x, "y": p.y, "size": p.width_px} for p in points.points]}


def preview_tracks(frames: list[np.ndarray], stamps_ns: list[int], points: PointsConfig) -> dict:
    """Each point's tracked position in every preview frame (null where not valid)."""
    from bladevib_ros.core.tracker import MultiPointTracker
    from bladevib_ros.io.points import check_inside

    check_inside(points, frames[0].shape[1], frames[0].shape[0])
    tracker = MultiPointTracker(points)
    out = []
    for stamp, img in zip(stamps_ns, frames):
        tr = tracker.update(img, stamp)
        out.append([[round(float(x), 3), round(float(y), 3)] if v else None for x, y, v in zip(tr.x, tr.y, tr.valid)])
    return {"ids": points.ids, "t_s": [(s - stamps_ns[0]) * 1e-9 for s in stamps_ns], "positions": out}


class _Handler(PageHandler):
    def __init__(self, *args, app: dict, **kwargs):
        self.app = app
        super().__init__(*args, **kwargs)

    def do_GET(self):
        path = self.path.split("?")[0]
        if path == "/":
            self._send(200, files("bladevib_ros.web").joinpath("points.html").read_bytes(), "text/html; charset=utf-8")
        elif path == "/frame.png":
            self._send(200, self.app["frame_png"], "image/png")
        elif path == "/api/points":
            h, w = self.app["frames"][0].shape
            self._json(200, {**points_doc(self.app["points"]), "width": w, "height": h, "bag": self.app["bag"],
                             "out": str(self.app["out"])})
        else:
            self._json(404, {"error": f"no such page: {path}"})

    def do_POST(self):
        from bladevib_ros.io.points import parse_points
        from bladevib_ros.io.points_preview import write_points

        length = int(self.headers.get("Content-Length") or 0)
        if not 0 < length <= MAX_BODY:
            return self._json(400, {"error": "a JSON body of at most 1 MB is needed"})
        try:
            cfg = parse_points(json.loads(self.rfile.read(length)))
            if self.path == "/api/preview":
                return self._json(200, preview_tracks(self.app["frames"], self.app["stamps_ns"], cfg))
            if self.path == "/api/save":
                write_points(self.app["out"], cfg, self.app["frames"][0], self.app["bag"])
                self.app["points"] = cfg
                print(f"points: saved {self.app['out']}", file=sys.stderr, flush=True)
                return self._json(200, {"saved": str(self.app["out"])})
            return self._json(404, {"error": f"no such action: {self.path}"})
        except (InputError, ValueError, TypeError) as exc:
            return self._json(400, {"error": str(exc)})


def make_server(frames: list[np.ndarray], stamps_ns: list[int], points: PointsConfig, out: Path, bag: str,
                host: str = "127.0.0.1", port: int = 0) -> ThreadingHTTPServer:
    ok, png = cv2.imencode(".png", frames[0])
    app = {"frames": frames, "stamps_ns": stamps_ns, "points": points, "out": Path(out), "bag": bag,
           "frame_png": png.tobytes()}
    try:
        return ThreadingHTTPServer((host, port), partial(_Handler, app=app))
    except (OSError, OverflowError) as exc:  # address in use or not ours; a port out of range
        raise InputError(f"cannot serve on {host}:{port}: {getattr(exc, 'strerror', None) or exc}") from None


def serve(frames: list[np.ndarray], stamps_ns: list[int], points: PointsConfig, out: Path, bag: str,
          host: str = "127.0.0.1", port: int = 0) -> int:
    """Serve the page until interrupted; the first stdout line is ``points: http://HOST:PORT/``."""
    server = make_server(frames, stamps_ns, points, out, bag, host, port)
    h, p = server.server_address[:2]
    print(f"points: http://{h}:{p}/", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0

"""points.yaml as ``bladevib points`` writes it (a header saying what to set) and points.png beside it."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from bladevib_ros.core.types import PointsConfig
from bladevib_ros.errors import InputError
from bladevib_ros.io.points import dump_points

HEADER = """\
# monitoring points proposed by `bladevib points` from {bag} (rectified first-frame pixels)
# blade points P*: on the blade's edges across its motion, tip first; fixed points F*: static, textured
# SET the scale before trusting millimetres: add  reference_length_mm: <true F1-F2 distance in mm>
# (or mm_per_px: <mm per pixel> for a camera on a tripod). Without either, the scale comes from the
# session's rangefinder, if it has one. Check the points on points.png or with `bladevib points --serve`.
"""


def preview_path(points_path: Path) -> Path:
    return points_path.with_name("points.png")


def write_points(path: Path, points: PointsConfig, first: np.ndarray, bag: str) -> None:
    """points.yaml (with the header telling what to set) and points.png beside it."""
    if not path.parent.is_dir():
        raise InputError(f"folder not found for --out: {path.parent}")
    text = HEADER.format(bag=bag) + dump_points(points)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)
    cv2.imwrite(str(preview_path(path)), draw_points(first, points))


def draw_points(first: np.ndarray, points: PointsConfig) -> np.ndarray:
    """The frame in colour with each point's template square and id (blade red, fixed blue)."""
    img = cv2.cvtColor(first, cv2.COLOR_GRAY2BGR)
    for p in points.points:
        colour = (255, 140, 0) if p.is_fixed else (40, 40, 255)
        x0, y0 = int(round(p.x - p.width_px / 2)), int(round(p.y - p.height_px / 2))
        cv2.rectangle(img, (x0, y0), (x0 + p.width_px, y0 + p.height_px), colour, 2)
        cv2.drawMarker(img, (int(round(p.x)), int(round(p.y))), colour, cv2.MARKER_CROSS, 8, 1)
        cv2.putText(img, p.id, (x0 + p.width_px + 4, y0 + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, p.id, (x0 + p.width_px + 4, y0 + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.6, colour, 1, cv2.LINE_AA)
    return img

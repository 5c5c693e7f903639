"""The live overlay: a downscaled frame with the tracked points, their confidence, IDs and the scale.

Drawn with OpenCV on the rectified image (no ROS here; ``nodes/overlay.py``
publishes it). Blade points are squares of their template size, fixed points
diamonds; the colour follows the tracker's confidence (0..1, valid from 0.5):
red below 0.5 (lost), yellow at 0.5, green from 0.75. The scale bar is one
round length in mm at the frame's scale factor; the F1–F2 line is drawn when
two fixed points are tracked.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from bladevib_ros.core.types import PointsConfig, TrackFrame

RED, YELLOW, GREEN, BLUE, WHITE = (40, 40, 230), (0, 220, 240), (60, 200, 60), (255, 160, 40), (255, 255, 255)
SCALE_BAR_MM = (100, 200, 500, 1000, 2000, 5000, 10000)


@dataclass(frozen=True)
class OverlayStyle:
    width_px: int = 640  # output width; the height keeps the aspect ratio
    jpeg_quality: int = 80


def confidence_colour(confidence: float) -> tuple[int, int, int]:
    """BGR: red below 0.5, then yellow (0.5) to green (0.75 and above), linearly."""
    if not np.isfinite(confidence) or confidence < 0.5:
        return RED
    w = min((confidence - 0.5) / 0.25, 1.0)
    return tuple(int(round((1 - w) * a + w * b)) for a, b in zip(YELLOW, GREEN))


def scale_bar_mm(mm_per_px: float, width_px: float) -> float | None:
    """The largest round length in mm whose bar fits in a quarter of the image width, or None."""
    if not (np.isfinite(mm_per_px) and mm_per_px > 0):
        return None
    fitting = [mm for mm in SCALE_BAR_MM if mm / mm_per_px <= width_px / 4]
    return fitting[-1] if fitting else None


def draw_overlay(image: np.ndarray, points: PointsConfig, tracks: TrackFrame | None, mm_per_px: float,
                 style: OverlayStyle = OverlayStyle()) -> np.ndarray:
    """The overlay (BGR, ``style.width_px`` wide) of a rectified frame (grey or BGR) and its tracks."""
    h, w = image.shape[:2]
    k = style.width_px / w
    small = cv2.resize(image, (style.width_px, max(1, round(h * k))), interpolation=cv2.INTER_AREA)
    out = cv2.cvtColor(small, cv2.COLOR_GRAY2BGR) if small.ndim == 2 else small.copy()
    if tracks is not None and len(tracks.x) == len(points.points):
        xy, conf, valid = np.column_stack([tracks.x, tracks.y]), tracks.confidence, tracks.valid
    else:  # no tracks for this frame (yet): the configured positions, grey
        xy, conf, valid = np.array([[p.x, p.y] for p in points.points]), np.full(len(points.points), np.nan), None
    fixed_xy = []
    for i, p in enumerate(points.points):
        colour = (160, 160, 160) if valid is None else confidence_colour(float(conf[i]))
        if not np.all(np.isfinite(xy[i])):
            continue
        cx, cy = (xy[i] + 0.5) * k - 0.5  # pixel centres (interfaces §1) scale about the corner
        hw, hh = max(p.width_px * k / 2, 3), max(p.height_px * k / 2, 3)
        if p.is_fixed:
            diamond = np.array([[cx, cy - hh], [cx + hw, cy], [cx, cy + hh], [cx - hw, cy]])
            cv2.polylines(out, [np.round(diamond).astype(np.int32)], True, colour, 2, cv2.LINE_AA)
            if valid is None or valid[i]:
                fixed_xy.append((cx, cy))
        else:
            cv2.rectangle(out, (round(cx - hw), round(cy - hh)), (round(cx + hw), round(cy + hh)), colour, 2, cv2.LINE_AA)
        cv2.putText(out, p.id, (round(cx + hw + 3), round(cy - hh + 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1,
                    cv2.LINE_AA)
    if len(fixed_xy) >= 2 and points.reference_length_mm:
        (x1, y1), (x2, y2) = fixed_xy[:2]
        cv2.line(out, (round(x1), round(y1)), (round(x2), round(y2)), BLUE, 1, cv2.LINE_AA)
    _scale_bar(out, mm_per_px / k)
    return out


def _scale_bar(out: np.ndarray, mm_per_out_px: float) -> None:
    length_mm = scale_bar_mm(mm_per_out_px, out.shape[1])
    if length_mm is None:
        return
    x0, y0 = 12, out.shape[0] - 14
    x1 = x0 + round(length_mm / mm_per_out_px)
    cv2.line(out, (x0, y0), (x1, y0), WHITE, 3)
    for x in (x0, x1):
        cv2.line(out, (x, y0 - 5), (x, y0 + 5), WHITE, 2)
    label = f"{length_mm / 1000:g} m" if length_mm >= 1000 else f"{length_mm:g} mm"
    cv2.putText(out, label, (x0, y0 - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, WHITE, 1, cv2.LINE_AA)


def encode_jpeg(image: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()

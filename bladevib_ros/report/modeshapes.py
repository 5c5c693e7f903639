"""Animated mode shapes: each identified mode swinging on the first frame, as self-contained SVG.

Every mode of a modal.json document (interfaces §2) is one SVG over the
rectified first frame (an embedded JPEG): the blade points joined in
points.yaml's order, displaced along ``measure_axis`` by shape x A sin(2 pi t / T),
animated with SVG's own SMIL ``<animate>`` (no script, no network), with its
frequency, damping and their 1-sigma uncertainties. A is a display amplitude
(:data:`DISPLAY_FRACTION` of the blade's extent), T one second for every
mode: the picture shows the shape, the caption the numbers.
"""
from __future__ import annotations

import base64
import html

import cv2
import numpy as np

from bladevib_ros.core.types import PointsConfig

DISPLAY_FRACTION = 0.12  # largest displacement drawn, of the blade points' extent (at least 20 px)
STEPS = 24  # key frames of one period
WIDTH_PX = 360  # width of each drawing on the page


def mode_shapes_html(first_frame: np.ndarray, points: PointsConfig, modal: dict) -> str:
    """An HTML fragment: one animated SVG per mode of ``modal`` (empty string without modes or blade points)."""
    blade = [p for p in points.blade]
    modes = [m for m in modal.get("modes", []) if any(p.id in (m.get("shape") or {}) for p in blade)]
    if not modes or not blade:
        return ""
    h, w = first_frame.shape[:2]
    ok, jpeg = cv2.imencode(".jpg", first_frame, [cv2.IMWRITE_JPEG_QUALITY, 70])
    href = "data:image/jpeg;base64," + base64.b64encode(jpeg.tobytes()).decode() if ok else ""
    xy = np.array([[p.x, p.y] for p in blade])
    extent = float(np.ptp(xy, axis=0).max()) if len(blade) > 1 else 0.0
    amp_px = max(DISPLAY_FRACTION * extent, 20.0)
    axis = 0 if points.measure_axis == "x" else 1
    figures = [_mode_svg(k, m, blade, xy, axis, amp_px, href, w, h) for k, m in enumerate(modes, start=1)]
    return ('<section class="modeshapes" data-testid="modeshapes"><h3>Animated on the first frame</h3>'
            '<div style="display:flex;flex-wrap:wrap;gap:12px">' + "".join(figures) + "</div></section>")


def _mode_svg(k: int, mode: dict, blade, xy: np.ndarray, axis: int, amp_px: float, href: str, w: int, h: int) -> str:
    shape = mode["shape"]
    v = np.array([float(shape.get(p.id) if shape.get(p.id) is not None else np.nan) for p in blade])
    seen = np.isfinite(v)
    phases = np.sin(2 * np.pi * np.arange(STEPS + 1) / STEPS)
    frames = []
    for s in phases:
        moved = xy[seen].copy()
        moved[:, axis] += amp_px * s * v[seen]
        frames.append(" ".join(f"{x:.1f},{y:.1f}" for x, y in moved))
    values = ";".join(frames)
    anim = f'<animate attributeName="points" dur="1s" repeatCount="indefinite" values="{values}"/>'
    r = max(3.0, 0.006 * max(w, h))
    dots = []
    for j, (x, y) in enumerate(xy[seen]):
        attr = "cx" if axis == 0 else "cy"
        base = x if axis == 0 else y
        vals = ";".join(f"{base + amp_px * s * v[seen][j]:.1f}" for s in phases)
        dots.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{r:.1f}" fill="#ff8c00">'
                    f'<animate attributeName="{attr}" dur="1s" repeatCount="indefinite" values="{vals}"/></circle>')
    rest = " ".join(f"{x:.1f},{y:.1f}" for x, y in xy[seen])
    caption = _caption(k, mode)
    return (f'<figure style="margin:0;width:{WIDTH_PX}px"><svg viewBox="0 0 {w} {h}" width="{WIDTH_PX}" '
            f'role="img" aria-label="{html.escape(caption)}" xmlns="http://www.w3.org/2000/svg">'
            f'<image href="{href}" width="{w}" height="{h}"/>'
            f'<polyline points="{rest}" fill="none" stroke="#fff" stroke-opacity="0.6" stroke-dasharray="6 4" stroke-width="{r / 2:.1f}"/>'
            f'<polyline points="{rest}" fill="none" stroke="#ff8c00" stroke-width="{r:.1f}">{anim}</polyline>'
            + "".join(dots) + f"</svg><figcaption>{html.escape(caption)}</figcaption></figure>")


def _caption(k: int, mode: dict) -> str:
    f = f"{mode['frequency_hz']:.3f}"
    if mode.get("frequency_std_hz") is not None:
        f += f" ± {mode['frequency_std_hz']:.3f}"
    z = mode.get("damping_ratio")
    zeta = "ζ —" if z is None else f"ζ {100 * z:.2f}"
    if z is not None and mode.get("damping_std") is not None:
        zeta += f" ± {100 * mode['damping_std']:.2f}"
    flags = ", ".join(mode.get("flags") or [])
    return f"mode {k}: {f} Hz, {zeta} %" + (f" ({flags})" if flags else "")

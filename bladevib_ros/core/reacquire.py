"""Where to look for a lost point: a search area that grows with the frames it has been lost, up to the frame.

The point's learned correlation filter (frozen while it is lost) is applied to windows on a grid of
half-window spacing over a square of half-side ``r_k = size (1 + growth k)`` around its last valid
position, ``k`` the frames lost, the nearest windows first. At most ``windows_per_frame`` windows run in a
frame; the next frame goes on where it stopped (round robin), so a search of the whole frame costs a
bounded time per frame and covers the frame in a few frames.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SearchParams:
    windows_per_frame: int = 8  # 0: no search beyond the tracking window
    growth_per_frame: float = 0.5  # the search square's half-side grows by this many point sizes per lost frame


def search_centres(centre_xy: np.ndarray, radius_px: float, step_px: tuple[float, float],
                   shape_hw: tuple[int, int]) -> np.ndarray:
    """Window centres (m, 2) on a grid of spacing ``step_px`` (x, y) through ``centre_xy``, within the square of
    half-side ``radius_px`` and inside the image, nearest first, without the centre itself (the tracking window)."""
    h, w = shape_hw
    sx, sy = max(step_px[0], 1.0), max(step_px[1], 1.0)
    kx, ky = int(radius_px // sx), int(radius_px // sy)
    gx = centre_xy[0] + sx * np.arange(-kx, kx + 1)
    gy = centre_xy[1] + sy * np.arange(-ky, ky + 1)
    gx, gy = gx[(gx >= 0) & (gx <= w - 1)], gy[(gy >= 0) & (gy <= h - 1)]
    xy = np.stack(np.meshgrid(gx, gy), axis=-1).reshape(-1, 2)
    d = np.hypot(*(xy - centre_xy).T)
    order = np.argsort(d, kind="stable")
    return xy[order][d[order] > 0.5 * min(sx, sy)]


def windows_this_frame(centres: np.ndarray, start: int, count: int) -> tuple[np.ndarray, int]:
    """``count`` centres from index ``start`` on (wrapping), and the start of the next frame."""
    if len(centres) == 0 or count <= 0:
        return centres[:0], 0
    take = (start + np.arange(min(count, len(centres)))) % len(centres)
    return centres[take], int((take[-1] + 1) % len(centres))


def search_radius(frames_lost: int, size_px: float, growth_per_frame: float, shape_hw: tuple[int, int]) -> float:
    """Half-side of the search square after ``frames_lost`` frames: up to the whole frame."""
    return min(size_px * (1.0 + growth_per_frame * frames_lost), float(max(shape_hw)))

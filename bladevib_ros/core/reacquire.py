"""Where to look for a lost point: a search area that grows, up to the whole frame.

The point's frozen correlation filter runs on windows on a half-window grid over a
square of half-side ``r`` (px) around its last valid position. Every frame runs the
``near_windows`` nearest and ``far_windows`` of the others in turn; after each round ``r``
grows by ``growth`` up to the frame. Lost points share ``frame_windows`` correlations per
frame (at least 2 per point, points taken in turn), so the frame's cost is bounded
whatever the number of lost points.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SearchParams:
    near_windows: int = 8  # 0 and far_windows 0: no search beyond the tracking window
    far_windows: int = 8
    frame_windows: int = 8  # correlations per frame over all lost points together
    growth: float = 1.5  # the search square's half-side after each round, times this
    confident: float = 0.75  # peak confidence (core.confidence) a hit away from the point needs: more than
    # the 0.5 that keeps a tracked point, as the area holds look-alikes (OTB jogging: the other jogger at 0.53)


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


def window_share(prm: SearchParams, n_lost: int) -> int:
    """Windows of one of ``n_lost`` lost points this frame (each also costs one re-centring)."""
    return max(2, prm.frame_windows // max(n_lost, 1) - 1)


def searched_this_frame(prm: SearchParams, n_lost: int, turn: int) -> np.ndarray:
    """Indices into the ``n_lost`` lost points of those searched this frame, the ``turn``-th frame of the search."""
    k = max(1, min(n_lost, prm.frame_windows // (window_share(prm, n_lost) + 1)))
    return (turn * k + np.arange(k)) % max(n_lost, 1)


@dataclass
class Search:
    """One lost point's search: the half-side of its square and where the round goes on."""

    radius_px: float
    next_index: int = 0

    def windows(self, centre_xy: np.ndarray, step_px: tuple[float, float], shape_hw: tuple[int, int],
                prm: SearchParams, n_lost: int = 1) -> np.ndarray:
        """This frame's window centres, for one of ``n_lost`` points searched this frame; grows the square
        after a round."""
        share = window_share(prm, n_lost)
        near = min(prm.near_windows, (share + 1) // 2)
        far = min(prm.far_windows, share - near)
        centres = search_centres(centre_xy, self.radius_px, step_px, shape_hw)
        rest = centres[near:]
        take = self.next_index + np.arange(min(far, max(len(rest) - self.next_index, 0)))
        self.next_index += len(take)
        if self.next_index >= len(rest):  # the round is over
            self.radius_px = min(self.radius_px * prm.growth, float(max(shape_hw)))
            self.next_index = 0
        return np.concatenate([centres[:near], rest[take]])

"""Image warping by cubic B-spline interpolation, exact to the sub-pixel, in row bands over threads.

out(p) = frame(p - d(p)) as ``scipy.ndimage.map_coordinates`` (order 3, mirrored edges) gives it
(Unser 1999, "Splines: a perfect fit for signal and image processing", IEEE SPM 16(6)), at a
fraction of its cost (:func:`warp`); :func:`affine_shift` is the d(p) of an affine warp.
"""
from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

MIN_SHIFT_PX = 1e-3  # pixels moved less than this are left as they are
PREFILTER_HALF = 12  # the spline's direct filter (pole 0.27) has decayed to 1e-7 beyond this
_POLE = np.sqrt(3.0) - 2.0
PREFILTER = (np.sqrt(3.0) * _POLE ** np.abs(np.arange(-PREFILTER_HALF, PREFILTER_HALF + 1))).astype(np.float32)
WARP_ROWS = 32  # a band of rows: its 5 x 5 terms stay in the cache
TILE_SPAN_PX = 0.9  # a band is cut into tiles over which d varies by at most this: |d - k| <= 0.5 + 0.45 < 1
MIN_TILE_COLS = 32
WARP_THREADS = 2


def warp(frame: np.ndarray, dx_px: np.ndarray, dy_px: np.ndarray) -> np.ndarray:
    """out(p) = frame(p - d(p)), float32, by cubic B-spline interpolation, where |d| > MIN_SHIFT_PX.

    A spline, not ``cv2.remap``: its cubic kernel (a = -0.75) and 1/32 px coordinate steps moved a
    16 px grating by 0.4 px 5.6 % too far; the spline's error there is 1e-4 of the amplitude.
    The spline's coefficients c come from its direct filter, the two-sided geometric series
    sqrt(3) z^|k| (z = sqrt(3) - 2) truncated at |k| = ``PREFILTER_HALF`` (a separable FIR, mirrored
    edges as ``scipy.ndimage.spline_filter``'s ``mirror``). The frame is cut into tiles of
    ``WARP_ROWS`` rows (and columns enough that d varies by ~``TILE_SPAN_PX`` over one), each with
    the integer shift k nearest its d; where |d - k| < 1 px an output is a sum over the 5 x 5
    coefficients about p - k (:func:`_band`: a band's tiles side by side), the bands over
    ``WARP_THREADS`` threads (numpy and OpenCV release the GIL); the rest goes through ``map_coordinates``.
    """
    image = frame.astype(np.float32)
    moved = np.abs(dx_px) + np.abs(dy_px) > MIN_SHIFT_PX
    if not moved.any():
        return image
    coeffs = cv2.sepFilter2D(image, -1, PREFILTER, PREFILTER, borderType=cv2.BORDER_REFLECT_101)
    bands = [b for b in (_tiles(dx_px, dy_px, moved, r0, min(r0 + WARP_ROWS, image.shape[0]))
                         for r0 in range(0, image.shape[0], WARP_ROWS)) if b]
    pad = 2 + max(max(abs(t[4]), abs(t[5])) for band in bands for t in band)
    padded = cv2.copyMakeBorder(coeffs, pad, pad, pad, pad, cv2.BORDER_REFLECT_101)
    out, far = image.copy(), np.zeros(image.shape, bool)
    for job in [_pool().submit(_band, padded, pad, dx_px, dy_px, moved, out, far, band) for band in bands]:
        job.result()
    rows, cols = np.nonzero(far)
    if len(rows):
        from scipy import ndimage

        at = [rows - dy_px[rows, cols], cols - dx_px[rows, cols]]
        out[rows, cols] = ndimage.map_coordinates(coeffs, at, order=3, prefilter=False, mode="mirror",
                                                  output=np.float32)
    return out


def affine_shift(matrix: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(dx, dy) px with frame(p - d(p)) = frame(A^-1 p): the d of ``cv2.warpAffine(frame, A)`` (2 x 3 A).
    d is affine in p: each component is a row term plus a column term (float64, then float32)."""
    inv = cv2.invertAffineTransform(np.asarray(matrix, np.float64))
    x, y = np.arange(shape[1], dtype=np.float64), np.arange(shape[0], dtype=np.float64)
    dx = ((1 - inv[0, 0]) * x)[None, :] + (-inv[0, 1] * y - inv[0, 2])[:, None]
    dy = (-inv[1, 0] * x)[None, :] + ((1 - inv[1, 1]) * y - inv[1, 2])[:, None]
    return dx.astype(np.float32), dy.astype(np.float32)


def _tiles(dx_px, dy_px, moved, r0: int, r1: int) -> list[tuple[int, int, int, int, int, int]]:
    """(r0, r1, c0, c1, ky, kx) of the band r0 .. r1 - 1: as many column tiles as d's range needs."""
    if not moved[r0:r1].any():
        return []
    w = dx_px.shape[1]
    span = max(float(np.ptp(dx_px[r0:r1])), float(np.ptp(dy_px[r0:r1])))
    n = int(min(max(np.ceil(span / TILE_SPAN_PX), 1), max(w // MIN_TILE_COLS, 1)))
    out = []
    for c0, c1 in zip(np.linspace(0, w, n + 1).astype(int)[:-1], np.linspace(0, w, n + 1).astype(int)[1:]):
        x, y = dx_px[r0:r1, c0:c1], dy_px[r0:r1, c0:c1]
        out.append((r0, r1, int(c0), int(c1), int(np.rint(0.5 * (y.min() + y.max()))),
                    int(np.rint(0.5 * (x.min() + x.max())))))
    return out


def _weights(s: np.ndarray) -> list[np.ndarray]:
    """B3(s - a), a = -2 .. 2, for shifts -1 < s < 1: the cubic B-spline's four weights
    ((1 - f)^3, 3f^3 - 6f^2 + 4, ..., f^3) / 6 at f = s - floor(s), placed from a = floor(s) - 1.
    Products only (``**`` is a pow per element: 6 times slower)."""
    below = (s < 0).astype(np.float32)
    f = s + below
    f2, g = f * f, 1 - f
    w0, w3 = g * g * g * (1 / 6), f2 * f * (1 / 6)
    w1 = 0.5 * f2 * f - f2 + 2 / 3
    w2 = 1 - w0 - w1 - w3
    return [below * w0, w0 + below * (w1 - w0), w1 + below * (w2 - w1), w2 + below * (w3 - w2), w3 - below * w3]


def _band(padded: np.ndarray, pad: int, dx_px, dy_px, moved, out: np.ndarray, far: np.ndarray,
          tiles: list[tuple[int, int, int, int, int, int]]) -> None:
    """One band's tiles where |d - k| < 1 px: sum_a B3(ky - dy - a) sum_b B3(kx - dx - b) c(p - k + (a, b)), with
    ``padded`` the coefficients c mirrored ``pad`` px beyond the frame; the other pixels marked in ``far``.
    The tiles' coefficients are laid side by side, each with its 4 extra columns, so that the sums run once
    over the band (per pixel the same products and sums as tile by tile: the same result)."""
    r0, r1 = tiles[0][:2]
    h = r1 - r0
    offsets = np.cumsum([0] + [t[3] - t[2] + 4 for t in tiles])
    width = int(offsets[-1]) - 4  # the last tile's 4 extra columns hold no output
    if len(tiles) == 1:  # no copies: the coefficients are already side by side
        _, _, c0, c1, ky, kx = tiles[0]
        top, left = r0 - ky + pad - 2, c0 - kx + pad - 2
        block = padded[top:top + h + 4, left:left + width + 4]
        ex, ey = dx_px[r0:r1, c0:c1] - kx, dy_px[r0:r1, c0:c1] - ky
    else:
        block = np.empty((h + 4, width + 4), np.float32)
        ex, ey = np.zeros((h, width), np.float32), np.zeros((h, width), np.float32)
        for o, (_, _, c0, c1, ky, kx) in zip(offsets, tiles):
            top, left = r0 - ky + pad - 2, c0 - kx + pad - 2
            block[:, o:o + c1 - c0 + 4] = padded[top:top + h + 4, left:left + c1 - c0 + 4]
            np.subtract(dx_px[r0:r1, c0:c1], kx, out=ex[:, o:o + c1 - c0])
            np.subtract(dy_px[r0:r1, c0:c1], ky, out=ey[:, o:o + c1 - c0])
    near = (np.abs(ex) < 1.0) & (np.abs(ey) < 1.0)
    wy, wx = _weights(-ey), _weights(-ex)
    acc, row = (np.zeros((h, width), np.float32) for _ in range(2))
    for a in range(5):
        row[...] = 0.0
        for b in range(5):
            cv2.accumulateProduct(wx[b], block[a:a + h, b:b + width], row)  # row += wx_b c
        cv2.accumulateProduct(row, wy[a], acc)
    for o, (_, _, c0, c1, _, _) in zip(offsets, tiles):
        here, close = moved[r0:r1, c0:c1], near[:, o:o + c1 - c0]
        far[r0:r1, c0:c1] = here & ~close
        np.copyto(out[r0:r1, c0:c1], acc[:, o:o + c1 - c0], where=here & close)


@functools.cache
def _pool() -> ThreadPoolExecutor:
    return ThreadPoolExecutor(WARP_THREADS, thread_name_prefix="warp")

"""Separable quintic B-spline sampling of image patches (sub-pixel template positions)."""
from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache

import numpy as np

_SPLINE_MARGIN = 8  # px of context around a patch for the B-spline prefilter (slowest pole 0.43^8 ~ 1e-3)


def sample_patch(img: np.ndarray, x: float, y: float, w: int, h: int, scale: float = 1.0,
                 dtype: type = np.float32) -> np.ndarray:
    """Quintic B-spline samples of ``img`` at ``(x, y) + scale * grid``, grid centred on the patch (h x w).

    Computed in float64, returned as ``dtype``.

    The grid is separable, so interpolation is ``By · C · Bxᵀ`` with
    ``C = P⁻¹ · crop · P⁻ᵀ`` the B-spline coefficients of a crop with a margin
    (``P⁻¹`` the interpolation prefilter, Unser, "Splines: a perfect fit",
    IEEE SPM 1999) and ``B`` the B-spline weights of the sample positions.
    Unlike Keys' cubic convolution (or cv2.remap, which also quantises the
    fraction to 1/32 px) its position-dependent bias is far below 0.01 px on
    real textures. Inside :func:`reusing_coefficients` the coefficients of a
    crop are computed once per image.
    """
    # both axes' sample positions in one array (crop coordinates): the per-call overhead, not the arithmetic, is
    # the cost here
    m = _SPLINE_MARGIN
    top, left = -0.5 * (h - 1) * scale, -0.5 * (w - 1) * scale  # the grid's first offsets (_centred_grid)
    y0, x0 = math.floor(top + y) - m, math.floor(left + x) - m
    y1, x1 = math.floor(y - top) + m + 2, math.floor(x - left) + m + 2
    coef = _coefficients(img, x0, y0, x1, y1)
    g = _centred_grid(h, w) * scale
    g[:h] += y - y0
    g[h:] += x - x0
    base = np.floor(g)
    taps = _taps5(g - base)
    # each sample weights coefficients first - 2 .. first + 3 of the crop (its margin keeps them inside), i.e.
    # from _BAND_START of the band _coefficients keeps: the products run over the band the samples weight, whose
    # ends are the first and last samples' (from the same products and sums as the grid's, in Python floats)
    r0, r1 = math.floor(top + (y - y0)) - _BAND_START - 2, math.floor(-top + (y - y0)) - _BAND_START + 4
    c0, c1 = math.floor(left + (x - x0)) - _BAND_START - 2, math.floor(-left + (x - x0)) - _BAND_START + 4
    first = base.astype(np.intp)
    first[:h] -= r0
    first[h:] -= c0
    b = np.zeros((h + w, max(r1 - r0, c1 - c0)))  # rows :h over the band's rows, h: over its columns
    b[_rows(h + w), first[:, None] + _TAP_OFFSETS] = taps
    return (b[:h, :r1 - r0] @ coef[r0:r1, c0:c1] @ b[h:, :c1 - c0].T).astype(dtype, copy=False)


class _Coefficients(threading.local):
    """The image whose crops' coefficients are being reused (:func:`reusing_coefficients`), per thread."""

    img: np.ndarray | None = None
    crops: dict | None = None


_reuse = _Coefficients()


@contextmanager
def reusing_coefficients(img: np.ndarray) -> Iterator[None]:
    """Within: :func:`sample_patch` of this very array computes each crop's B-spline coefficients once.

    For a tracker's frame, where the Gauss–Newton iterations and checks of a point sample the same crop
    again and again. The array must not change meanwhile; other arrays are sampled as without it.
    """
    before = _reuse.img, _reuse.crops
    _reuse.img, _reuse.crops = img, {}
    try:
        yield
    finally:
        _reuse.img, _reuse.crops = before


# The samples of a crop weight its coefficients _SPLINE_MARGIN - 2 (_SPLINE_MARGIN - 3 where the rounding of the
# grid's first position falls below the integer) to the same distance from its far end: rows and columns from
# _BAND_START to the same distance from the end are the ones computed (the rest of the product differs from the full
# one by the BLAS kernel's rounding at most, ~1e-16 relative).
_BAND_START = _SPLINE_MARGIN - 3


def _coefficients(img: np.ndarray, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    """Rows and columns ``_BAND_START : -_BAND_START`` of ``P⁻¹ · crop · P⁻ᵀ``, ``crop = img[y0:y1, x0:x1]``
    (replicated borders), float64; reused where allowed."""
    crops = _reuse.crops if _reuse.img is img else None
    key = (x0, y0, x1, y1)
    if crops is not None and (coef := crops.get(key)) is not None:
        return coef
    band = slice(_BAND_START, -_BAND_START)
    coef = _prefilter(y1 - y0)[band] @ crop_replicate(img, x0, y0, x1, y1) @ _prefilter(x1 - x0)[band].T
    if crops is not None:
        crops[key] = coef
    return coef


_TAP_OFFSETS = np.arange(-2, 4) - _BAND_START  # a sample's coefficients from its floor, in the band


@lru_cache(maxsize=32)
def _centred_grid(h: int, w: int) -> np.ndarray:
    """Row then column offsets of a patch's samples from its centre, px: (h + w,) (callers copy it)."""
    g = np.concatenate([np.arange(h) - (h - 1) / 2.0, np.arange(w) - (w - 1) / 2.0])
    g.setflags(write=False)
    return g


def _bspline5(x: np.ndarray) -> np.ndarray:
    """Quintic B-spline β⁵(x)."""
    a = np.abs(x)
    return np.where(a < 1, (66 - 60 * a**2 + 30 * a**4 - 10 * a**5) / 120,
                    np.where(a < 2, (51 + 75 * a - 210 * a**2 + 150 * a**3 - 45 * a**4 + 5 * a**5) / 120,
                             np.where(a < 3, (3 - a) ** 5 / 120, 0.0)))


def _taps5_coefficients() -> np.ndarray:
    """(6, 6) integer coefficients C with β⁵(t − k) = Σ_j C[j, k] t^j / 120 for t in [0, 1), k = −2..3."""
    P = np.polynomial.Polynomial
    t, u = P([0, 1]), P([1, -1])  # t and 1 - t

    def inner(a):  # 120 β⁵ on |x| < 1
        return 66 - 60 * a**2 + 30 * a**4 - 10 * a**5

    def middle(a):  # 120 β⁵ on 1 <= |x| < 2
        return 51 + 75 * a - 210 * a**2 + 150 * a**3 - 45 * a**4 + 5 * a**5

    taps = [u**5, middle(1 + t), inner(t), inner(u), middle(1 + u), t**5]
    return np.stack([np.pad(q.coef, (0, 6 - len(q.coef))) for q in taps], axis=1)


_TAPS5 = _taps5_coefficients()


def _taps5(t: np.ndarray) -> np.ndarray:
    """β⁵(t − k) for k = −2..3 and fractions t in [0, 1): (len(t), 6), one quintic per tap (a single matmul:
    the per-tap Horner form costs ~40 small array operations per call, which dominated sample_patch)."""
    powers = np.empty((6, len(t)))  # t⁰ .. t⁵ by rows: five whole-row operations
    powers[0] = 1.0
    powers[1] = t
    for j in range(2, 6):
        np.multiply(powers[j - 1], t, out=powers[j])
    return ((_TAPS5.T @ powers) / 120).T


@lru_cache(maxsize=32)
def _rows(m: int) -> np.ndarray:
    r = np.arange(m)[:, None]
    r.setflags(write=False)
    return r


@lru_cache(maxsize=32)
def _prefilter(n: int) -> np.ndarray:
    """Inverse of the B-spline sampling matrix (1, 26, 66, 26, 1)/120 with mirror ends (P⁻¹ samples = coefficients)."""
    k = np.arange(n)
    p = _bspline5(np.abs(k[:, None] - k[None, :]).astype(float))
    # mirror boundary: reflect the taps that fall outside onto the inside
    for i in range(n):
        for o in (1, 2):
            if i - o < 0:
                p[i, o - i] += _bspline5(np.array(float(o)))
            if i + o > n - 1:
                p[i, 2 * (n - 1) - (i + o)] += _bspline5(np.array(float(o)))
    inv = np.linalg.inv(p)
    inv.setflags(write=False)
    return inv


def crop_replicate(img: np.ndarray, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    """img[y0:y1, x0:x1] with replicated borders where the window leaves the image."""
    hh, ww = img.shape
    if x0 >= 0 and y0 >= 0 and x1 <= ww and y1 <= hh:
        return img[y0:y1, x0:x1]
    ys = np.clip(np.arange(y0, y1), 0, hh - 1)
    xs = np.clip(np.arange(x0, x1), 0, ww - 1)
    return np.ascontiguousarray(img[np.ix_(ys, xs)])

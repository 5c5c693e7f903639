"""Image features of the DSST tracker: Felzenszwalb HOG (fHOG) and grey.

fHOG: Felzenszwalb et al., "Object detection with discriminatively trained part-based
models", PAMI 2010, §6, the 31-dimensional variant of DSST (Danelljan et al. BMVC 2014)
and fDSST (Danelljan et al. PAMI 2017), at cell size 4 with the response interpolated
back to the pixel grid as fDSST does (the sub-pixel position comes from
:mod:`bladevib_ros.core.subpixel`). Steps in :func:`fhog`. Everything works on a stack
of patches ``(n, h, w)`` at once.
"""
from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

N_ORIENT = 18  # contrast-sensitive orientation bins
HOG_CHANNELS = 31
TRUNCATION = 0.2
_EPS = 1e-6  # regularises the block energy of flat cells (avoids 0/0)
_PHASE_TOLERANCE_BINS = 2 * 0.3 / (360 / N_ORIENT)  # twice cv2.phase's documented accuracy, in bins


@lru_cache(maxsize=64)
def _axis_taps(n_px: int, cell: int) -> tuple[np.ndarray, np.ndarray]:
    """The two cells (indices (2, n_px)) each pixel votes into along one axis and its bilinear weights.

    Cell ``k`` is centred at ``cell k + (cell - 1) / 2``; a vote into a cell outside
    ``0 .. n_px // cell - 1`` gets weight 0 (the index is clipped to stay valid).
    """
    n_cells = n_px // cell
    u = np.arange(n_px)
    lo = np.floor((u - (cell - 1) / 2.0) / cell).astype(np.int64)
    idx = np.stack([lo, lo + 1])
    inside = (idx >= 0) & (idx < n_cells)
    weight = np.where(inside, 1.0 - np.abs(u[None] - (cell * idx + (cell - 1) / 2.0)) / cell, 0.0)
    return np.clip(idx, 0, n_cells - 1), weight.astype(np.float32)


@lru_cache(maxsize=64)
def _vote_layout(h: int, w: int, cell: int) -> tuple[np.ndarray, np.ndarray]:
    """Histogram index (bin 0, patch 0) and bilinear weight of every pixel's 4 cell votes: two (4, 1, h, w) arrays.

    Per patch size, not per stack size: the stacks' lengths vary from call to call.
    """
    iy, wy = _axis_taps(h, cell)
    ix, wx = _axis_taps(w, cell)
    nx = w // cell
    index = np.stack([(iy[a][:, None] * nx + ix[b][None, :]) * N_ORIENT for a in (0, 1) for b in (0, 1)])[:, None]
    weight = np.stack([wy[a][:, None] * wx[b][None, :] for a in (0, 1) for b in (0, 1)])[:, None]
    index.setflags(write=False)
    weight.setflags(write=False)
    return index, weight


def gradient(stack: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centred-difference gradient (d/dx, d/dy) of each patch, one-sided at the borders."""
    s = np.asarray(stack, np.float32)
    gx = np.empty_like(s)
    gy = np.empty_like(s)
    gx[..., 1:-1] = 0.5 * (s[..., 2:] - s[..., :-2])
    gx[..., 0] = s[..., 1] - s[..., 0]
    gx[..., -1] = s[..., -1] - s[..., -2]
    gy[..., 1:-1, :] = 0.5 * (s[..., 2:, :] - s[..., :-2, :])
    gy[..., 0, :] = s[..., 1, :] - s[..., 0, :]
    gy[..., -1, :] = s[..., -1, :] - s[..., -2, :]
    return gx, gy


def fhog(stack: np.ndarray, cell: int = 4) -> np.ndarray:
    """31-channel fHOG of a stack of grey patches.

    ``stack``: float array (n, h, w) (a single (h, w) patch is accepted);
    h and w should be multiples of ``cell`` (extra pixels are ignored).
    Returns float32 (n, h // cell, w // cell, 31) ((h // cell, w // cell, 31) for one patch).

    1. gradient by centred differences, magnitude ``m`` and direction ``θ``;
    2. ``θ`` snapped to the nearest of 18 contrast-sensitive directions;
    3. each pixel votes ``m`` into the 4 nearest cells with bilinear weights
       (cell centres at ``c k + (c - 1) / 2``);
    4. each cell histogram ``h`` normalised by the 4 energies of the 2x2-cell blocks that
       contain it, ``N_{δγ} = (Σ_{block} ‖h⁰‖²)^{-1/2}`` (``h⁰`` the 9-bin contrast-insensitive
       histogram), truncated at 0.2;
    5. features: 18 sensitive + 9 insensitive orientation channels (sum over the 4
       normalisations, × 0.5) and 4 texture channels (sum over orientations of each
       normalisation, × 0.2357), 31 in total.
    """
    s = np.asarray(stack, np.float32)
    single = s.ndim == 2
    if single:
        s = s[None]
    n, h, w = s.shape
    gx, gy = gradient(s)
    mag = np.sqrt(gx * gx + gy * gy)
    bins = _orientation_bins(gx, gy)
    # every pixel votes m into its bin of the 4 nearest cells: one weighted bincount (a one-hot
    # matrix times the separable bilinear weights costs 1.5-2x more on the tracker's patch stacks)
    index, weight = _vote_layout(h, w, cell)
    ny, nx = h // cell, w // cell
    bins += (np.arange(n, dtype=np.int32) * (ny * nx * N_ORIENT))[:, None, None]  # patch k's histograms follow k-1's
    hist = np.bincount((index + bins).ravel(), (weight * mag).ravel(), minlength=n * ny * nx * N_ORIENT)
    hist = hist.astype(np.float32).reshape(n, ny, nx, N_ORIENT)
    out = _normalise(hist)
    return out[0] if single else out


def _orientation_bins(gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """Step 2: the nearest of 18 directions over [0, 2π) (Felzenszwalb's max dot-product snap), int32.

    The direction ``θ/(2π/18) + 0.5`` truncated, modulo 18. ``cv2.phase`` is ~9x
    faster than ``np.arctan2`` but documented only to ~0.3°: within that of a bin
    boundary ``np.arctan2`` decides, so the bins are exactly those of ``np.arctan2``
    (but for a zero gradient with a negative zero, which votes nothing).
    """
    shape = gx.shape
    gx2, gy2 = gx.reshape(-1, shape[-1]), gy.reshape(-1, shape[-1])
    scaled = cv2.phase(gx2, gy2) * np.float32(N_ORIENT / (2 * np.pi)) + np.float32(0.5)
    near = np.abs(scaled - np.rint(scaled)) < _PHASE_TOLERANCE_BINS
    # + 18.5 then truncation rounds to nearest for the range [-9, 9] of arctan2's scaled angle
    scaled[near] = np.arctan2(gy2[near], gx2[near]) * np.float32(N_ORIENT / (2 * np.pi)) + np.float32(N_ORIENT + 0.5)
    return (scaled.astype(np.int32) % N_ORIENT).reshape(shape)


def _normalise(hist: np.ndarray) -> np.ndarray:
    """Steps 4-5 of :func:`fhog`: block normalisation, truncation, 31 features."""
    n, ny, nx, _ = hist.shape
    insensitive = hist[..., :9] + hist[..., 9:]
    # block energies over the edge-padded cell grid; cell (i, j) lies in blocks (i + oy, j + ox), oy, ox in {0, 1}
    energy = np.empty((n, ny + 2, nx + 2), np.float32)
    energy[:, 1:-1, 1:-1] = np.einsum("...i,...i->...", insensitive, insensitive)
    energy[:, 0, 1:-1], energy[:, -1, 1:-1] = energy[:, 1, 1:-1], energy[:, -2, 1:-1]
    energy[:, :, 0], energy[:, :, -1] = energy[:, :, 1], energy[:, :, -2]
    blocks = energy[:, :-1, :-1] + energy[:, 1:, :-1] + energy[:, :-1, 1:] + energy[:, 1:, 1:]
    inv_norm = 1.0 / np.sqrt(blocks + _EPS)
    # the 18 sensitive and 9 insensitive channels share each normalisation: one pass over all 27
    both = np.concatenate([hist, insensitive], axis=-1)
    acc = np.zeros_like(both)
    tmp = np.empty_like(both)
    ones = np.ones(N_ORIENT, np.float32)
    out = np.empty((n, ny, nx, HOG_CHANNELS), np.float32)
    for q, (oy, ox) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
        np.minimum(np.multiply(both, inv_norm[:, oy:oy + ny, ox:ox + nx, None], out=tmp), TRUNCATION, out=tmp)
        acc += tmp
        out[..., 27 + q] = tmp[..., :N_ORIENT] @ ones  # a product, not .sum(-1): numpy reduces short rows slowly
    out[..., :27] = 0.5 * acc
    out[..., 27:] *= np.float32(0.2357)
    return out


def grey_cells(stack: np.ndarray, cell: int = 4) -> np.ndarray:
    """Mean grey of each cell, centred (DSST's grey channel, value range of the input minus its 0.5 level).

    ``stack`` float (n, h, w) scaled to [0, 1]; returns (n, h // cell, w // cell, 1).
    """
    s = np.asarray(stack, np.float32)
    n, h, w = s.shape
    ny, nx = h // cell, w // cell
    cells = s[:, :ny * cell, :nx * cell].reshape(n, ny, cell, nx, cell).mean(axis=(2, 4))
    return (cells - 0.5)[..., None]


def dsst_features(stack: np.ndarray, cell: int = 4) -> np.ndarray:
    """fHOG (31) + grey (1) channels of a stack of [0, 1] patches: (n, ny, nx, 32)."""
    s = np.asarray(stack, np.float32)
    if s.ndim == 2:
        s = s[None]
    return np.concatenate([fhog(s, cell), grey_cells(s, cell)], axis=-1)

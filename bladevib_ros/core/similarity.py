"""Robust 2-D similarity transform between two sets of image points.

The study's fixed-point compensation (Eq. 1), d = (P_i - P_0) - (F_i - F_0), generalised
to two or more fixed points: a similarity ``p_0 = c + s R(theta) (p_i - c) + t`` (px, rad)
about a pivot c, which removes UAV translation, roll about the optical axis and range
change; s is the ratio of the adaptive scale factors of Eqs. 2-3 (S_i = L / ||F1_i - F2_i||).
Closed-form least squares (Umeyama 1991 in 2-D, with complex numbers:
z_0 - mean = a (z_i - mean), a = s e^{i theta}); outliers removed one at a time
(:func:`fit_similarity`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Similarity:
    """p_ref = pivot + scale * R(angle_rad) (p - pivot) + t_px."""

    scale: float
    angle_rad: float
    tx_px: float
    ty_px: float
    pivot: tuple[float, float] = (0.0, 0.0)

    def apply(self, pts: np.ndarray) -> np.ndarray:
        pts = np.asarray(pts, float).reshape(-1, 2)
        c = np.asarray(self.pivot)
        a = self.scale * np.exp(1j * self.angle_rad)
        z = (pts[:, 0] - c[0]) + 1j * (pts[:, 1] - c[1])
        w = a * z
        return np.column_stack([w.real + c[0] + self.tx_px, w.imag + c[1] + self.ty_px])

    @classmethod
    def identity(cls, pivot=(0.0, 0.0)) -> "Similarity":
        return cls(1.0, 0.0, 0.0, 0.0, tuple(float(v) for v in pivot))


@dataclass(frozen=True)
class SimilarityFit:
    transform: Similarity
    inliers: np.ndarray  # bool [n] over the input points
    rms_px: float  # residual RMS of the inliers (0 for an exact 1- or 2-point fit)
    dof: str  # "similarity" (>= 2 inliers) or "translation" (1)


def _fit(src: np.ndarray, dst: np.ndarray, pivot: np.ndarray) -> tuple[Similarity, np.ndarray]:
    zs = src[:, 0] + 1j * src[:, 1]
    zd = dst[:, 0] + 1j * dst[:, 1]
    ms, md = zs.mean(), zd.mean()
    if len(src) == 1:
        a = 1.0 + 0j
    else:
        a = np.sum(np.conj(zs - ms) * (zd - md)) / np.sum(np.abs(zs - ms) ** 2)
    zc = pivot[0] + 1j * pivot[1]
    t = md - zc - a * (ms - zc)
    sim = Similarity(float(abs(a)), float(np.angle(a)), float(t.real), float(t.imag), (float(pivot[0]), float(pivot[1])))
    resid = np.hypot(*(sim.apply(src) - dst).T)
    return sim, resid


def fit_similarity(src: np.ndarray, dst: np.ndarray, pivot=None, outlier_px: float = 1.0,
                   mad_k: float = 5.0) -> SimilarityFit:
    """Similarity mapping ``src`` (frame i) onto ``dst`` (first frame), robustly.

    ``pivot`` defaults to the centroid of ``dst``. One point gives a pure
    translation (Eq. 1 of the study). With n > 2 points, points whose residual
    from the least-median pair fit exceeds ``max(outlier_px, mad_k * 1.4826 *
    median)`` are outliers; the result is the least-squares fit of the rest.

    Outliers (a fixed point that slipped onto another feature) are removed one at a time
    while more than two points remain, by residual against ``outlier_px`` and against a
    robust (MAD) scale of the residuals.
    """
    src = np.asarray(src, float).reshape(-1, 2)
    dst = np.asarray(dst, float).reshape(-1, 2)
    if len(src) != len(dst) or len(src) == 0:
        raise ValueError("fit_similarity needs the same non-zero number of source and target points")
    pivot = dst.mean(axis=0) if pivot is None else np.asarray(pivot, float)
    inliers = np.ones(len(src), bool)
    if len(src) > 2:
        # least median of squares over all point pairs (a handful of fixed points): a least-squares
        # fit would spread one slipped point over all the others and hide it
        best = None
        for i in range(len(src)):
            for j in range(i + 1, len(src)):
                pair, _ = _fit(src[[i, j]], dst[[i, j]], pivot)
                r = np.hypot(*(pair.apply(src) - dst).T)
                med = float(np.median(r))
                if best is None or med < best[0]:
                    best = (med, r)
        med, r = best
        inliers = r <= max(outlier_px, mad_k * 1.4826 * med)
        if inliers.sum() < 2:
            inliers = r <= np.sort(r)[1]
    sim, resid = _fit(src[inliers], dst[inliers], pivot)
    resid = np.hypot(*(sim.apply(src) - dst).T)
    n = int(inliers.sum())
    rms = float(np.sqrt(np.mean(resid[inliers] ** 2))) if n > 2 else 0.0
    return SimilarityFit(sim, inliers, rms, "similarity" if n >= 2 else "translation")

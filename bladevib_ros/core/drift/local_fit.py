"""Local quadratic regression of telemetry samples at query instants, and its leave-one-out errors."""
from __future__ import annotations

import numpy as np

from bladevib_ros.core.drift.rotations import quat_left_matrix, quat_multiply, quat_to_rotvec, rotvec_to_quat


def _quadratic_weights(t_ns: np.ndarray, q_ns: np.ndarray, half_width_ns: int,
                       future_ns: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The local quadratic's equivalent kernel at each query over the samples in [q - h, q + future]
    (future None: h): sample indices [n, m] (clipped), weights [n, m] (0 outside the window),
    ok [n] (at least 4 samples and one on each side of q), and each window's first index and end [n]."""
    future_ns = half_width_ns if future_ns is None else future_ns
    last = len(t_ns) - 1
    lo = np.searchsorted(t_ns, q_ns - half_width_ns, side="left")
    hi = np.searchsorted(t_ns, q_ns + future_ns, side="right")
    count = hi - lo
    width = int(max(count.max(initial=0), 1))
    idx = lo[:, None] + np.arange(width)
    mask = idx < hi[:, None]
    idx = np.minimum(idx, last)
    x = np.where(mask, (t_ns[idx] - q_ns[:, None]) / float(half_width_ns), 0.0)
    # samples on both sides: the oldest in the window at or before q, the newest at or after
    ok = (count >= 4) & (t_ns[np.minimum(lo, last)] <= q_ns) & (t_ns[np.maximum(hi - 1, 0)] >= q_ns)
    # c0 = sum_k w_k y_k with w = e_0^T G^-1 A^T (the equivalent kernel), G = A^T A = [S_(i+j)],
    # S_p = sum_k x_k^p: the first row of G^-1 by cofactors
    x2 = x * x
    s0, s1, s2, s3, s4 = count, x.sum(axis=1), x2.sum(axis=1), (x2 * x).sum(axis=1), (x2 * x2).sum(axis=1)
    g0, g1, g2 = s2 * s4 - s3 * s3, s2 * s3 - s1 * s4, s1 * s3 - s2 * s2
    det = s0 * g0 + s1 * g1 + s2 * g2
    w = mask * ((g0[:, None] + g1[:, None] * x + g2[:, None] * x2) / np.where(ok, det, 1.0)[:, None])
    return idx, w, ok, lo, hi


def local_quadratic(t_ns: np.ndarray, v: np.ndarray, q_ns: np.ndarray, half_width_ns: int,
                    rotation: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Local quadratic regression (uniform weights) of samples (t, v) at each query instant.

    v(t) ~ c0 + c1 x + c2 x^2, x = (t - q) / h, least squares over the samples with
    |t - q| <= h; the value is c0. Its equivalent kernel is K(x) = 3/8 (3 - 5 x^2) on
    [-1, 1] (second moment 0: a quadratic passes unbiased), so a rotation at frequency f
    keeps 1 - (2 pi f h)^4 / 280 of its amplitude (h = 0.1 s: 99.2 % at 2 Hz, where a local
    line keeps 76 %), while white noise is cut to sqrt(9 / (4 N)) of one sample's, N samples
    in the window (x0.45 at 50 Hz, x0.68 at 25 Hz; x0.50 at 50 Hz when the future side is
    cut to 0.082 s) (Savitzky & Golay 1964; Fan & Gijbels, *Local Polynomial
    Modelling and Its Applications*, 1996, ch. 3). ``rotation``: v are quaternions
    (x, y, z, w), fitted as rotation vectors log(R_ref^T R_k) relative to the sample
    nearest the query and mapped back, R_ref exp(c0).

    Returns (values [n, k], ok [n]); not ok (fewer than 4 samples, or none on one side of
    the query: no extrapolation) where the caller keeps its interpolation.
    """
    q_ns = np.asarray(q_ns, np.int64)
    idx, w, ok, _, hi = _quadratic_weights(t_ns, q_ns, half_width_ns)
    if not rotation:
        return np.einsum("nw,nwk->nk", w, v[idx]), ok
    # rotations: relative to the sample nearest q (the earlier of two as near)
    last = len(t_ns) - 1
    j = np.clip(np.searchsorted(t_ns, q_ns, side="right"), 1, last)
    after = (t_ns[j] - q_ns < q_ns - t_ns[j - 1]) & (j < hi)
    ref = v[np.where(after, j, j - 1)]  # [n, 4]
    y = quat_to_rotvec(np.einsum("nij,nwj->nwi", quat_left_matrix(ref, conjugate=True), v[idx]))  # log(R_ref^T R_k)
    return quat_multiply(ref, rotvec_to_quat(np.einsum("nw,nwk->nk", w, y))), ok


def loo_errors(t_ns: np.ndarray, q: np.ndarray, half_width_ns: int, future_ns: int, at: np.ndarray,
               axes: np.ndarray | None = None) -> np.ndarray:
    """Leave-one-out squared errors (rad^2, NaN where the fit is not ok) of the local quadratic fit of unit
    quaternions ``q`` at the samples ``at`` (indices), over [t_k - h, t_k + future]: each sample predicted
    from the others.

    For a linear smoother the fit without sample k at t_k is (yhat_k - L_kk y_k) / (1 - L_kk),
    L_kk the weight of sample k in its own fit, so its residual is (y_k - yhat_k) / (1 - L_kk)
    (Hastie, Tibshirani & Friedman, *The Elements of Statistical Learning*, 2009, eq. 7.52).
    Relative to sample k, y_k = log(R_k^T R_k) = 0 and the residual is -c0 / (1 - L_kk). For
    noise white with variance sigma^2 the expected error is sigma^2 + the fit's own mean squared
    error at t_k: minimised over h, it balances the fit's noise against its bias on the motion.
    ``axes`` [m, 3]: unit directions (in each sample's own frame) along which the rotation vector
    counts (None: all three).
    """
    tq = t_ns[at]
    idx, w, ok, lo, _ = _quadratic_weights(t_ns, tq, half_width_ns, future_ns)
    w_self = w[np.arange(len(at)), at - lo]
    y = quat_to_rotvec(np.einsum("nij,nwj->nwi", quat_left_matrix(q[at], conjugate=True), q[idx]))
    c0 = np.einsum("nw,nwk->nk", w, y)
    if axes is not None:
        c0 = c0 @ np.asarray(axes, float).T
    keep = ok & (w_self < 1.0)
    r = c0 / np.where(keep, 1.0 - w_self, 1.0)[:, None]
    return np.where(keep, np.sum(r * r, axis=1), np.nan)


def local_quadratic_one(t_ns: np.ndarray, v: np.ndarray, q_ns: int, half_width_ns: int,
                        rotation: bool = False) -> np.ndarray | None:
    """:func:`local_quadratic` at one instant (the same fit, scalar arithmetic where numpy's
    per-call overhead would dominate); None where that gives not ok."""
    lo = int(t_ns.searchsorted(q_ns - half_width_ns, side="left"))
    hi = int(t_ns.searchsorted(q_ns + half_width_ns, side="right"))
    if hi - lo < 4 or t_ns[lo] > q_ns or t_ns[hi - 1] < q_ns:
        return None
    x = (t_ns[lo:hi] - q_ns) / float(half_width_ns)
    s1 = s2 = s3 = s4 = 0.0
    for xk in x.tolist():
        x2 = xk * xk
        s1, s2, s3, s4 = s1 + xk, s2 + x2, s3 + x2 * xk, s4 + x2 * x2
    g0, g1, g2 = s2 * s4 - s3 * s3, s2 * s3 - s1 * s4, s1 * s3 - s2 * s2
    w = (g0 + (g1 + g2 * x) * x) / ((hi - lo) * g0 + s1 * g1 + s2 * g2)
    if not rotation:
        return w @ v[lo:hi]
    j = min(int(t_ns.searchsorted(q_ns, side="right")), len(t_ns) - 1)
    ref = v[j] if j < hi and t_ns[j] - q_ns < q_ns - t_ns[j - 1] else v[j - 1]
    c0 = w @ quat_to_rotvec(v[lo:hi] @ quat_left_matrix(ref, conjugate=True).T)
    return quat_multiply(ref, rotvec_to_quat(c0))



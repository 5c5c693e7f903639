"""Covariance-driven stochastic subspace identification with an automatic stabilisation diagram.

SSI-cov (Peeters & De Roeck 1999, "Reference-based stochastic subspace identification
for output-only modal analysis", MSSP 13(6):855): the block Toeplitz matrix of output
correlations (:func:`block_toeplitz`) factorises as ``O Γ``; its truncated SVD and the
shift invariance of ``O`` give ``A`` and ``C`` (:func:`poles_by_order`), with references on
the leading principal components for many channels (:func:`references`). Poles:
``μ = fs ln λ``, ``f = |μ|/2π`` (Hz), ``ζ = -Re μ/|μ|``, shapes ``φ = C ψ``. Stable poles
(:func:`stabilise`) are grouped into modes by core/clustering.py.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Poles:
    order: int
    freq_hz: np.ndarray  # [k]
    damping: np.ndarray  # [k]
    shapes: np.ndarray  # [k, m] complex
    stable: np.ndarray  # [k] bool, filled by stabilise()


@dataclass
class SsiParams:
    block_rows: int = 0  # i; 0 = automatic (≈ one period of freq_min, at most max_block_rows)
    max_toeplitz_rows: int = 200  # caps the SVD cost at that of a square T of this size (max_block_rows)
    max_references: int = 6  # more channels than this: references are their principal components
    order_min: int = 2
    order_max: int = 40
    order_step: int = 2
    tol_freq: float = 0.01  # relative
    tol_damping: float = 0.20  # relative (ambient damping scatters between orders) ...
    tol_damping_au: float = 1.0  # ... or this many Au standard deviations √(ζ_ref/(2π f T)), ζ_ref = 1 %:
    # in a window short against 1/(ζω) the damping is barely determined, so a relative test would reject the mode
    mac_min: float = 0.98
    damping_max: float = 0.20  # poles above are noise or numerical
    cluster_tol_freq: float = 0.02  # relative distance between stable poles of one cluster
    min_fraction: float = 0.3  # of the orders at which the mode must be stable
    rank_tol: float = 1e-10  # singular values of T below this × the largest are numerical zero


@dataclass
class SsiMode:
    freq_hz: float
    damping: float
    shape: np.ndarray  # [m] complex
    n_poles: int  # stable poles in the cluster
    freq_spread_hz: float  # std of the cluster's frequencies (model-order scatter)
    damping_spread: float = 0.0  # std of the cluster's damping ratios


def mac(a: np.ndarray, b: np.ndarray) -> float:
    """Modal assurance criterion |a^H b|² / (a^H a · b^H b) (Allemang & Brown 1982), over the
    components both shapes have (NaN: a point not measured in one of them)."""
    a, b = np.asarray(a), np.asarray(b)
    both = np.isfinite(a) & np.isfinite(b)
    a, b = a[both], b[both]
    den = np.vdot(a, a).real * np.vdot(b, b).real
    return float(abs(np.vdot(a, b)) ** 2 / den) if den > 0 else 0.0


def references(Y: np.ndarray, n_max: int) -> np.ndarray | None:
    """Projection ``W[m, r]`` onto the ``r = n_max`` principal components of ``Y`` (virtual reference
    channels), or None when ``m ≤ n_max`` (every channel is a reference).

    Reference-based SSI-cov (same paper): the columns of ``R_k = E[y_{t+k} z_t^T]`` are
    ``z = Wᵀy``, so T is (i·m) × (i·r), which buys more block rows for the same SVD cost;
    every channel still enters ``O``.
    """
    m = Y.shape[1]
    if m <= n_max:
        return None
    ok = np.isfinite(Y)
    Z = np.where(ok, Y - np.nanmean(Y, axis=0), 0.0)
    _, V = np.linalg.eigh(Z.T @ Z)
    return V[:, ::-1][:, :n_max]


def correlations(Y: np.ndarray, max_lag: int, W: np.ndarray | None = None) -> np.ndarray:
    """``R[k] = Σ_{s<j} y_{s+k} z_s^T / count`` for k = 0..max_lag, j = n - max_lag, with the
    references ``z = Wᵀy`` (``W`` None: z = y); NaN-aware.

    Missing samples count as absent (pairs with a NaN are left out of both
    sum and count; a reference sample is absent when any channel is), so gaps
    reduce the averaging, not the amplitude.

    The same start samples for every lag keep ``T = O Γ`` exact for a free decay too (a sum
    of damped exponentials in ``k``), not only in the stationary limit.
    """
    Y = np.asarray(Y, float)
    n, m = Y.shape
    j = n - max_lag
    if j < max_lag:
        raise ValueError(f"{n} samples are too few for {max_lag} lags")
    ok = np.isfinite(Y)
    Z = np.where(ok, Y - np.nanmean(Y, axis=0), 0.0)
    M = ok.astype(float)
    if W is not None:
        row_ok = ok.all(axis=1)
        Zr = np.where(row_ok[:, None], Z @ W, 0.0)
        Mr = np.repeat(row_ok[:, None], W.shape[1], axis=1).astype(float)
    else:
        Zr, Mr = Z, M
    Zf = np.lib.stride_tricks.sliding_window_view(Z, j, axis=0)  # [max_lag+1, m, j]
    R = Zf @ Zr[:j]
    if ok.all():
        return R / j
    C = np.lib.stride_tricks.sliding_window_view(M, j, axis=0) @ Mr[:j]
    return np.where(C > 0, R / np.maximum(C, 1), 0.0)


def block_toeplitz(R: np.ndarray, i: int) -> np.ndarray:
    """T[a, b] block = R[i + a - b], a, b = 0..i-1 (needs R up to lag 2i-1); R[k] is m × r.

    With ``R_k = E[y_{t+k} y_t^T]``::

        T = [[R_i, R_{i-1}, ..., R_1], [R_{i+1}, ..., R_2], ..., [R_{2i-1}, ..., R_i]] = O Γ

    (observability times reversed controllability).
    """
    m, r = R.shape[1], R.shape[2]
    idx = i + np.arange(i)[:, None] - np.arange(i)[None, :]
    return R[idx].transpose(0, 2, 1, 3).reshape(i * m, i * r)


def max_block_rows(m: int, p: SsiParams) -> int:
    """Most block rows for ``m`` channels: the SVD of the (i·m) × (i·r) matrix T costs ~ i³·m·r²,
    kept at ``max_toeplitz_rows³`` (with r = min(m, max_references) reference channels)."""
    r = min(m, p.max_references)
    return max(2, int(np.floor((p.max_toeplitz_rows ** 3 / (m * r * r)) ** (1 / 3) + 1e-9)))


def auto_block_rows(fs_hz: float, freq_min_hz: float, m: int, p: SsiParams) -> int:
    if p.block_rows:
        return p.block_rows
    i_needed = int(np.ceil(p.order_max / m)) + 1  # i·m must exceed the largest order
    i_period = int(np.ceil(fs_hz / max(freq_min_hz, 1e-3)))
    return max(i_needed, min(i_period, max_block_rows(m, p)))


def poles_by_order(Y: np.ndarray, fs_hz: float, i: int, p: SsiParams) -> tuple[list[Poles], int]:
    """System poles at each model order ``order_min..order_max`` (step ``order_step``), and the
    number of orders skipped: an order beyond the numerical rank of T (singular value under
    ``rank_tol`` × the largest) or whose ``O↑`` block is singular has no determined state matrix.

    The SVD of T truncated at order n gives ``O = U_n S_n^{1/2}``; the shift invariance
    ``O↑ A = O↓`` gives the state matrix ``A``, ``C = O[:m]``; the eigenvalues ``λ`` of A are
    the discrete poles.
    """
    m = Y.shape[1]
    W = references(Y, p.max_references)
    T = block_toeplitz(correlations(Y, 2 * i - 1, W), i)
    r = m if W is None else W.shape[1]
    orders = list(range(p.order_min, min(p.order_max, i * m - m, i * r) + 1, p.order_step))
    if not orders or not np.all(np.isfinite(T)):
        return [], len(orders)
    try:
        U, S, _ = np.linalg.svd(T, full_matrices=False)  # O needs the leading columns only
    except np.linalg.LinAlgError:
        return [], len(orders)
    rank = int(np.sum(S > p.rank_tol * S[0])) if S[0] > 0 else 0
    usable = [n for n in orders if n <= rank]
    skipped = len(orders) - len(usable)
    if not usable:
        return [], skipped
    O = U[:, :usable[-1]] * np.sqrt(S[:usable[-1]])
    # The truncated O's are nested (first n columns), and so is the QR of O↑: one QR
    # gives every order's least-squares A_n = R_n⁻¹ (Qᵀ O↓)[:n, :n].
    Q, R = np.linalg.qr(O[:-m])
    M = Q.T @ O[m:]
    out = []
    for n in usable:
        try:
            A = np.linalg.solve(R[:n, :n], M[:n, :n])
            lam, psi = np.linalg.eig(A)
        except np.linalg.LinAlgError:
            skipped += 1
            continue
        keep = (lam.imag > 0) & np.isfinite(lam)  # one of each conjugate pair; real poles are not vibration modes
        lam, psi = lam[keep], psi[:, keep]
        mu = np.log(lam) * fs_hz
        freq = np.abs(mu) / (2 * np.pi)
        zeta = -mu.real / np.abs(mu)
        out.append(Poles(n, freq, zeta, (O[:m, :n] @ psi).T, np.zeros(freq.size, bool)))
    return out, skipped


def stabilise(poles: list[Poles], p: SsiParams, duration_s: float) -> None:
    """Mark each pole stable when the previous order holds a matching pole (f, ζ, MAC).

    The damping tolerance is the larger of ``tol_damping``·ζ and the expected
    scatter of an ambient damping estimate from ``duration_s`` of data.

    Stable: the next lower order has a pole within ``tol_freq`` in frequency, ``tol_damping``
    (relative) or Au's scatter in damping, and MAC ≥ ``mac_min``.
    """
    for prev, cur in zip(poles[:-1], poles[1:]):
        for k in range(cur.freq_hz.size):
            f, z = cur.freq_hz[k], cur.damping[k]
            tol_abs = p.tol_damping_au * np.sqrt(0.01 / (2 * np.pi * f * duration_s))
            if not (-tol_abs < z < p.damping_max):
                continue
            df = np.abs(prev.freq_hz - f) / f
            dz = np.abs(prev.damping - z)
            for q in np.flatnonzero((df <= p.tol_freq) & (dz <= max(p.tol_damping * abs(z), tol_abs))):
                if mac(prev.shapes[q], cur.shapes[k]) >= p.mac_min:
                    cur.stable[k] = True
                    break

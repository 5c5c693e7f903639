"""Free-decay refinement: a least-squares fit of damped sinusoids at the raw time stamps.

Model ``y_c(t) = b_c + Σ_k e^{-σ_k t} (a_ck cos ω_k t + b_ck sin ω_k t) + noise``; the
nonlinear least-squares fit is the maximum-likelihood estimate under white Gaussian noise.
Amplitudes are projected out (variable projection, Golub & Pereyra 1973, SIAM J. Numer.
Anal. 10:413; Kaufman's Jacobian), (σ_k, ω_k) iterated from the SSI-cov poles, at the
true stamps (s). ``f = √(σ² + ω²)/2π`` (Hz), ``ζ = σ/√(σ² + ω²)``, as the SSI poles.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares


@dataclass
class DecayFit:
    freq_hz: np.ndarray  # [K] natural frequencies
    damping: np.ndarray  # [K]
    shapes: np.ndarray  # [K, m] complex amplitudes at t0
    freq_std_hz: np.ndarray  # [K] from the Gauss-Newton covariance σ²(JᵀJ)⁻¹
    damping_std: np.ndarray  # [K]
    snr_db: np.ndarray  # [K] mode energy over residual (noise) energy across the record, all channels
    detect_snr_db: np.ndarray  # [K] mode energy over 2mσ², the mean energy a fit captures from pure noise
    r2: float  # fraction of the (de-meaned) signal energy the model explains
    converged: bool
    residual: np.ndarray  # [n, m] data minus model at the stamps, NaN where missing


def _floor(sigma: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Keep trial steps of the optimiser from growing exponentials that overflow: at most
    e^5 growth over the record (a converged free decay has σ > 0 anyway)."""
    return np.maximum(sigma, -5.0 / max(float(t[-1]), 1e-9))


def _basis(t: np.ndarray, sigma: np.ndarray, omega: np.ndarray) -> np.ndarray:
    e = np.exp(-np.outer(t, _floor(sigma, t)))
    wt = np.outer(t, omega)
    return np.concatenate([np.ones((t.size, 1)), e * np.cos(wt), e * np.sin(wt)], axis=1)


def fit_decay(t_s: np.ndarray, Y: np.ndarray, freq0_hz: np.ndarray, damping0: np.ndarray,
              max_nfev: int = 30, gate: Callable[[np.ndarray], bool] | None = None) -> DecayFit | None:
    """Fit K damped sinusoids (common poles, per-channel amplitudes) to ``Y[n, m]`` at stamps ``t_s``.

    NaN cells are left out of the fit for their channel only. ``gate(residual[n, m])``
    is asked about the residual of the starting poles; when it says no (the
    residual still holds the modes: an ambient response) the fit is skipped and
    None returned. ``DecayFit.residual`` lets the caller ask again at the end.
    """
    t = np.asarray(t_s, float) - float(t_s[0])
    Y = np.asarray(Y, float)
    K = len(freq0_hz)
    w0 = 2 * np.pi * np.asarray(freq0_hz, float)
    z0 = np.clip(np.asarray(damping0, float), 1e-5, 0.5)
    theta0 = np.concatenate([z0 * w0, w0 * np.sqrt(1 - z0 ** 2)])  # (σ, ω_d)
    ok = np.isfinite(Y)
    groups: dict[bytes, list[int]] = {}
    for c in range(Y.shape[1]):
        groups.setdefault(np.packbits(ok[:, c]).tobytes(), []).append(c)
    groups_idx = [(ok[:, cols[0]], cols) for cols in groups.values()]

    def parts(theta, with_jacobian=True):
        sigma, omega = theta[:K], theta[K:]
        res, jac, coefs = [], [], {}
        for rows, cols in groups_idx:
            tt = t[rows]
            Phi = _basis(tt, sigma, omega)
            Q, Rr = np.linalg.qr(Phi)
            Yc = Y[np.ix_(rows, cols)]
            A = np.linalg.solve(Rr, Q.T @ Yc)  # [2K+1, len(cols)]
            r = Yc - Phi @ A
            if not with_jacobian:
                res += [r[:, c_i] for c_i in range(len(cols))]
                continue
            cw, sw = tt[:, None] * Phi[:, 1:K + 1], tt[:, None] * Phi[:, K + 1:]  # t e cos ωt, t e sin ωt
            a, b = A[1:K + 1], A[K + 1:]  # [K, cols]
            # d(Phi A)/dσ_k = -t e (a cos + b sin);  d/dω_k = t e (-a sin + b cos); every column at once
            D = np.concatenate([-(cw[:, :, None] * a + sw[:, :, None] * b),
                                -sw[:, :, None] * a + cw[:, :, None] * b], axis=1)  # [n, 2K, cols]
            Dm = D.reshape(tt.size, -1)
            PD = (Dm - Q @ (Q.T @ Dm)).reshape(D.shape)  # Kaufman: residual Jacobian -(I - P) dΦ a
            for c_i, c in enumerate(cols):
                jac.append(-PD[:, :, c_i])
                res.append(r[:, c_i])
                coefs[c] = A[:, c_i]
        return np.concatenate(res), (np.concatenate(jac, axis=0) if jac else None), coefs

    cache: dict = {}

    def fun(theta):
        cache["x"], cache["p"] = theta.copy(), parts(theta)
        return cache["p"][0]

    def jac(theta):
        if "x" not in cache or not np.array_equal(cache["x"], theta):
            fun(theta)
        return cache["p"][1]

    def unstack(r):
        R = np.full(Y.shape, np.nan)
        at = 0
        for rows, cols in groups_idx:
            nr = int(rows.sum())
            for c in cols:
                R[rows, c] = r[at:at + nr]
                at += nr
        return R

    Yd = np.where(ok, Y - np.nanmean(Y, axis=0), 0.0)
    energy = max(float(np.sum(Yd ** 2)), 1e-300)
    if gate is not None and not gate(unstack(parts(theta0, with_jacobian=False)[0])):
        return None
    sol = least_squares(fun, theta0, jac=jac, method="lm", max_nfev=max_nfev, x_scale=np.abs(theta0) + 1e-3)
    r, J, coefs = parts(sol.x)
    sigma, omega = sol.x[:K], np.abs(sol.x[K:])
    wn = np.hypot(sigma, omega)
    dof = max(1, r.size - 2 * K - len(coefs) * (2 * K + 1))
    s2 = float(r @ r) / dof
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((2 * K, 2 * K), np.inf)
    # Delta method for f = |μ|/2π and ζ = σ/|μ| from (σ, ω).
    f_std, z_std = np.empty(K), np.empty(K)
    for k in range(K):
        C = cov[np.ix_([k, K + k], [k, K + k])]
        gf = np.array([sigma[k], omega[k]]) / (wn[k] * 2 * np.pi)
        gz = np.array([omega[k] ** 2, -sigma[k] * omega[k]]) / wn[k] ** 3
        f_std[k], z_std[k] = np.sqrt(max(gf @ C @ gf, 0)), np.sqrt(max(gz @ C @ gz, 0))
    m = Y.shape[1]
    shapes = np.zeros((K, m), complex)
    for c, A in coefs.items():
        shapes[:, c] = A[1:K + 1] - 1j * A[K + 1:]
    # Per-mode SNR: the mode's energy over the record against the residual (noise) energy.
    snr_db = np.empty(K)
    for k in range(K):
        e = 0.0
        for rows, cols in groups_idx:
            tt = t[rows]
            env = np.exp(-_floor(sigma, tt)[k] * tt)  # as in the basis: a growing trial pole cannot overflow
            for c in cols:
                A = coefs[c]
                w = sol.x[K + k]
                e += float(np.sum((env * (A[1 + k] * np.cos(w * tt) + A[1 + K + k] * np.sin(w * tt))) ** 2))
        snr_db[k] = 10 * np.log10(e / max(float(r @ r), 1e-300))
    r2 = 1.0 - float(r @ r) / energy
    # A component fitted to white noise alone captures on average 2 dof × σ² per channel
    # (chi-square), so this ratio is a detection statistic independent of record length.
    detect = snr_db + 10 * np.log10(r.size / (2 * len(coefs)))
    return DecayFit(wn / (2 * np.pi), sigma / wn, shapes, f_std, z_std, snr_db, detect, r2, bool(sol.success), unstack(r))

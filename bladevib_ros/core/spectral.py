"""Welch cross-spectral matrix and frequency-domain decomposition (FDD).

FDD (Brincker, Zhang & Andersen 2001, "Modal identification of output-only
systems using frequency domain decomposition", Smart Mater. Struct. 10:441):
the output cross-spectral matrix ``G(f) = U(f) S(f) U(f)^H``; near a
well-separated mode the first singular value ``s1(f)`` peaks and ``u1(f)`` is
the mode shape. Here it detects modes and gives first shapes; the frequencies
and damping come from SSI-cov (core/ssi.py), which resolves beyond the bin width.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import percentile_filter
from scipy.signal import find_peaks


@dataclass
class Spectrum:
    freq_hz: np.ndarray  # [nf]
    G: np.ndarray  # [nf, m, m] one-sided cross-spectral density, unit²/Hz
    n_segments: int  # segments averaged (those without missing samples)
    svd: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False, compare=False)  # fdd()'s, once


@dataclass
class FddPeak:
    freq_hz: float
    snr_db: float  # s1 at the peak over the local noise floor (running median)
    shape: np.ndarray  # [m] complex first singular vector at the peak
    prominence_db: float = float("nan")  # height over the higher of its two valleys (scipy's prominence)


def welch_csd(Y: np.ndarray, fs_hz: float, nperseg: int, overlap: float = 0.5,
              max_missing: float = 0.05) -> Spectrum:
    """Welch's averaged, Hann-windowed, linearly detrended cross-spectral matrix.

    ``G[k] = 2/(fs·Σw²) · mean_s X_s(f_k) X_s(f_k)^H``. A segment with more than
    ``max_missing`` NaN cells is skipped; in the others the NaN cells are set to
    the channel's detrend line (zero after detrending) and the segment's
    cross-power is scaled by the inverse fraction of the window energy that is
    present, so short gaps cost a little leakage, not amplitude.
    """
    Y = np.asarray(Y, float)
    n, m = Y.shape
    nperseg = int(min(nperseg, n))
    step = max(1, int(round(nperseg * (1 - overlap))))
    starts = np.arange(0, n - nperseg + 1, step)
    segs = np.lib.stride_tricks.sliding_window_view(Y, nperseg, axis=0)[starts]  # [s, m, nperseg]
    ok = np.isfinite(segs)
    good = ok.mean(axis=(1, 2)) >= 1 - max_missing
    segs, ok = segs[good], ok[good]
    freq = np.fft.rfftfreq(nperseg, 1.0 / fs_hz)
    if segs.shape[0] == 0:
        return Spectrum(freq, np.zeros((freq.size, m, m), complex), 0)
    x = np.arange(nperseg) - (nperseg - 1) / 2
    if ok.all():
        slope = (segs @ x) / (x @ x)
        segs = segs - segs.mean(axis=2, keepdims=True) - slope[..., None] * x
    else:
        # Least-squares line through the valid cells of each (segment, channel).
        W = ok.astype(float)
        z = np.where(ok, segs, 0.0)
        s0, s1, s2 = W.sum(2), W @ x, W @ (x * x)
        b0, b1 = z.sum(2), z @ x
        det = np.where(s0 * s2 - s1 * s1 > 0, s0 * s2 - s1 * s1, 1.0)
        a = (b0 * s2 - b1 * s1) / det
        b = (s0 * b1 - s1 * b0) / det
        segs = np.where(ok, segs - a[..., None] - b[..., None] * x, 0.0)
    w = np.hanning(nperseg)
    X = np.fft.rfft(segs * w, axis=2)  # [s, m, nf]
    if not ok.all():
        present = np.sqrt((ok * w * w).sum(2) / (w @ w))  # [s, m] fraction of window energy present
        X /= np.maximum(present, 1e-6)[..., None]
    G = np.einsum("sif,sjf->fij", X, X.conj()) / segs.shape[0]
    G *= 2.0 / (fs_hz * (w @ w))
    G[0] /= 2
    if nperseg % 2 == 0:
        G[-1] /= 2
    return Spectrum(freq, G, int(segs.shape[0]))


def fdd(spec: Spectrum) -> tuple[np.ndarray, np.ndarray]:
    """First singular value ``s1[nf]`` and vector ``u1[nf, m]`` of G at each frequency (computed once per spectrum)."""
    if spec.svd is None:
        U, S, _ = np.linalg.svd(spec.G, hermitian=True)
        spec.svd = (S[:, 0], U[:, :, 0])
    return spec.svd


def noise_floor(s1: np.ndarray, width_bins: int) -> np.ndarray:
    """Local noise floor: running 25th percentile of ``s1`` over ``width_bins``.

    A lower quantile than the median keeps a broad (well-damped) resonance from
    lifting its own floor; on pure noise it sits ~1–2 dB under the mean level,
    which the SNR threshold absorbs. The two lowest bins (DC, suppressed by the
    detrending) are replaced by the third so they do not drag the floor down."""
    s = np.array(s1, float)
    if s.size > 3:
        s[:2] = s[2]
    return percentile_filter(s, 25, size=max(3, int(width_bins) | 1), mode="nearest")


def fdd_peaks(spec: Spectrum, freq_min_hz: float, freq_max_hz: float, snr_min_db: float,
              floor_width_bins: int | None = None, prominence_db: float = 3.0) -> list[FddPeak]:
    """Local maxima of ``s1`` inside [freq_min, freq_max] whose SNR over the floor is ≥ ``snr_min_db``
    and that stand ``prominence_db`` above their surroundings (not ripples on a mode's skirt)."""
    s1, u1 = fdd(spec)
    floor = noise_floor(s1, floor_width_bins or max(9, s1.size // 4))
    with np.errstate(divide="ignore", invalid="ignore"):
        snr_db = 10 * np.log10(s1 / floor)
    band = (spec.freq_hz >= freq_min_hz) & (spec.freq_hz <= freq_max_hz)
    idx, props = find_peaks(np.where(band, snr_db, -np.inf), height=snr_min_db, prominence=prominence_db)
    return [FddPeak(float(spec.freq_hz[i]), float(snr_db[i]), u1[i], float(pr)) for i, pr in zip(idx, props["prominences"])]


def shape_peak_snr(spec: Spectrum, shape: np.ndarray, freq_hz: float, tol_hz: float,
                   prominence_db: float = 3.0) -> float:
    """SNR (dB) of a peak within ``tol_hz`` of ``freq_hz`` in the PSD seen through a mode's shape,
    ``p(f) = φᴴ G(f) φ / φᴴφ`` (−inf when there is no peak there).

    Near two close modes of (near-)orthogonal shapes, ``s1`` follows the stronger one and the
    weaker shows only in ``s2`` (Brincker et al. 2001); the projection on the weaker mode's
    own shape suppresses the stronger one and shows its bell (the spatial filter of EFDD).
    """
    phi = np.where(np.isfinite(shape), shape, 0).astype(complex)
    if not np.any(phi) or spec.n_segments == 0:
        return float("-inf")
    ps = np.real(np.einsum("i,fij,j->f", phi.conj(), spec.G, phi)) / np.real(np.vdot(phi, phi))
    floor = noise_floor(ps, max(9, ps.size // 4))
    with np.errstate(divide="ignore", invalid="ignore"):
        db = 10 * np.log10(np.maximum(ps, 1e-300) / np.maximum(floor, 1e-300))
    near = np.abs(spec.freq_hz - freq_hz) <= tol_hz
    idx, _ = find_peaks(np.where(near, db, -np.inf), prominence=prominence_db)
    return float(np.max(db[idx])) if idx.size else float("-inf")


def snr_at(spec: Spectrum, freq_hz: float, floor_width_bins: int | None = None) -> float:
    """SNR (dB) of ``s1`` over its local floor at the bin nearest ``freq_hz`` (max of ±1 bin)."""
    s1, _ = fdd(spec)
    floor = noise_floor(s1, floor_width_bins or max(9, s1.size // 4))
    k = int(np.argmin(np.abs(spec.freq_hz - freq_hz)))
    sl = slice(max(0, k - 1), k + 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(10 * np.log10(np.max(s1[sl]) / floor[k])) if floor[k] > 0 else float("inf")


@dataclass
class WhittleFit:
    freq_hz: float
    damping: float
    n_bins: int
    success: bool
    nll: float = float("inf")  # negative Whittle log-likelihood at the optimum
    slope: float = 0.0  # fitted γ
    x: np.ndarray | None = field(default=None, repr=False)  # the optimiser's parameters (a start for a refit)


def whittle_sdof(q: np.ndarray, fs_hz: float, freq0_hz: float, damping0: float,
                 half_band: float = 6.0, min_bins: int = 8, slope: bool = False,
                 start: WhittleFit | None = None) -> WhittleFit:
    """Single-mode maximum-likelihood fit of the periodogram of a modal coordinate ``q``.

    In the band ``f0 (1 ± half_band·ζ0)`` (at least ``min_bins`` bins a side) the
    FFT ordinates of a long record are independent with exponential
    distribution of mean ``S(f) = S0 (f/f0)^γ / ((fn² − f²)² + (2ζ fn f)²) + Se``; the
    Whittle log-likelihood ``−Σ ln S + P/S`` is maximised over (fn, ζ, S0, Se, γ).
    This is the single-mode, projected form of the Bayesian FFT method whose
    posterior spread is Au's uncertainty law (Au 2011, MSSP 25:2226). The
    power law ``(f/f0)^γ`` (``slope``; γ = 0 otherwise) takes up what is not a
    white-force displacement: acceleration or velocity channels (γ = 4, 2) and
    coloured forcing; without it the fitted frequency leans toward the rising side.
    ``start``: a fit of the same ``q``, ``freq0_hz`` and ``damping0`` (without γ) to start
    from, which saves most of the iterations of the fit with γ.
    Missing samples must be filled beforehand (zero after de-meaning).
    """
    from scipy.optimize import minimize

    q = np.asarray(q, float)
    n = q.size
    x = np.arange(n) - (n - 1) / 2
    q = q - q.mean() - x * (q @ x) / (x @ x)
    freq = np.fft.rfftfreq(n, 1.0 / fs_hz)
    P = np.abs(np.fft.rfft(q)) ** 2 / (fs_hz * n)
    df = freq[1]
    hw = max(half_band * damping0 * freq0_hz, min_bins * df)
    band = (freq >= freq0_hz - hw) & (freq <= freq0_hz + hw) & (freq > 0)
    fb, Pb = freq[band], P[band]
    if fb.size < 6:
        return WhittleFit(freq0_hz, damping0, int(fb.size), False)
    # Start: S0 from the peak, Se from the band edges.
    w0 = freq0_hz
    s0 = np.max(Pb) * (2 * damping0 * w0 * w0) ** 2
    se = max(np.median(np.concatenate([Pb[:2], Pb[-2:]])) * 0.1, 1e-30)
    log_ratio = np.log(fb / w0)

    def nll(v):
        # v[0] is the frequency offset in units of the half-power half-width ζ0·f0 (well scaled).
        fn, z, a0, ae, g = w0 * (1 + dz0 * v[0]), np.exp(v[1]), np.exp(v[2]), np.exp(v[3]), v[4]
        re, im = fn ** 2 - fb ** 2, 2 * z * fn * fb
        D = 1.0 / (re * re + im * im)
        tilt = np.exp(g * log_ratio)
        S = a0 * tilt * D + ae
        w = (1.0 / S - Pb / S ** 2) * tilt  # d(ln S + P/S)/dS, times the tilt of the mode's term
        dD_dfn = -D * D * (4 * fn * re + 4 * z * fb * im)
        dD_dz = -D * D * (4 * fn * fb * im)
        grad = np.array([np.sum(w * a0 * dD_dfn) * w0 * dz0, np.sum(w * a0 * dD_dz) * z, np.sum(w * a0 * D),
                         np.sum(w / tilt) * ae, np.sum(w * a0 * D * log_ratio) if slope else 0.0])
        return float(np.sum(np.log(S) + Pb / S)), grad

    dz0 = max(damping0, 1e-4)
    v0 = np.array([0.0, np.log(dz0), np.log(s0), np.log(se), 0.0]) if start is None or start.x is None else start.x
    bounds = [(None, None)] * 4 + [(-8.0, 8.0) if slope else (0.0, 0.0)]
    res = minimize(nll, v0, jac=True, method="L-BFGS-B", bounds=bounds,
                   options={"maxiter": 300, "ftol": 1e-12, "gtol": 1e-9})
    fn, z = w0 * (1 + dz0 * res.x[0]), float(np.exp(res.x[1]))
    inside = abs(fn - freq0_hz) <= hw and 1e-4 < z < 0.3
    return WhittleFit(float(fn), z, int(fb.size), bool(res.success and inside), float(res.fun), float(res.x[4]), res.x)

"""Per-point quality figures of a run: how often a point was tracked, how well, how noisy."""
from __future__ import annotations

import numpy as np
from scipy import signal

NOISE_BAND_FACTOR = 1.5  # the noise floor is read above this multiple of the highest identified mode
MIN_NOISE_BAND = 0.2  # ... over at least this fraction of the band up to Nyquist, else no estimate
NOISE_SEGMENT = 256  # Welch segment (samples); runs of tracked frames shorter than it are not used


def _tracked_runs(y: np.ndarray, min_len: int) -> list[np.ndarray]:
    """The runs of finite samples of ``y`` at least ``min_len`` long."""
    ok = np.isfinite(y)
    edges = np.flatnonzero(np.diff(np.r_[0, ok.astype(int), 0]))
    return [y[a:b] for a, b in zip(edges[::2], edges[1::2]) if b - a >= min_len]


def noise_floor_rms(y: np.ndarray, fs_hz: float, f_signal_max_hz: float) -> float | None:
    """RMS of white measurement noise in ``y`` from its spectrum above the structure's modes.

    Measurement noise of a tracker is close to white; the structure's motion
    lies below ``f_signal_max_hz``. The median Welch PSD level ``S`` between
    ``NOISE_BAND_FACTOR * f_signal_max_hz`` and Nyquist, spread over the whole
    band, gives σ² = S · fs / 2 (one-sided PSD). The median ignores a stray
    harmonic in that band. Only runs of tracked samples are used: splicing
    across an untracked frame would spread the motion over the band. None when
    too little band is left above the modes or no run is long enough: no
    estimate rather than a made-up one.
    """
    y = np.asarray(y, float)
    nyquist = fs_hz / 2
    f_lo = NOISE_BAND_FACTOR * f_signal_max_hz
    if not np.isfinite(f_lo) or f_lo > (1 - MIN_NOISE_BAND) * nyquist:
        return None
    runs = _tracked_runs(y, NOISE_SEGMENT)
    if not runs:
        return None
    psd = [signal.welch(r - r.mean(), fs=fs_hz, nperseg=NOISE_SEGMENT) for r in runs]
    f = psd[0][0]
    p = np.average([p for _, p in psd], axis=0, weights=[len(r) for r in runs])
    band = (f >= f_lo) & (f < nyquist)
    if band.sum() < 3:
        return None
    return float(np.sqrt(np.median(p[band]) * nyquist))

"""Per-point quality figures of a run: how often a point was tracked, how well, how noisy."""
from __future__ import annotations

import numpy as np
from scipy import signal

NOISE_BAND_FACTOR = 1.5  # the noise floor is read above this multiple of the highest identified mode
MIN_NOISE_BAND = 0.2  # ... over at least this fraction of the band up to Nyquist, else no estimate


def noise_floor_rms(y: np.ndarray, fs_hz: float, f_signal_max_hz: float) -> float | None:
    """RMS of white measurement noise in ``y`` from its spectrum above the structure's modes.

    Measurement noise of a tracker is close to white; the structure's motion
    lies below ``f_signal_max_hz``. The median Welch PSD level ``S`` between
    ``NOISE_BAND_FACTOR * f_signal_max_hz`` and Nyquist, spread over the whole
    band, gives σ² = S · fs / 2 (one-sided PSD). The median ignores a stray
    harmonic in that band. None when too little band is left above the modes
    or the record is too short: no estimate rather than a made-up one.
    """
    y = np.asarray(y, float)
    y = y[np.isfinite(y)]
    nyquist = fs_hz / 2
    f_lo = NOISE_BAND_FACTOR * f_signal_max_hz
    if len(y) < 64 or not np.isfinite(f_lo) or f_lo > (1 - MIN_NOISE_BAND) * nyquist:
        return None
    f, p = signal.welch(y - y.mean(), fs=fs_hz, nperseg=min(len(y), 256))
    band = (f >= f_lo) & (f < nyquist)
    if band.sum() < 3:
        return None
    return float(np.sqrt(np.median(p[band]) * nyquist))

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


#: |correlation| of a compensated displacement with the drone's drift above which it is the drift, not the blade
DRIFT_CORRELATION_LIMIT = 0.5
MIN_CORRELATION_SAMPLES = 60


def drift_correlation(d_mm: np.ndarray, drift_px: np.ndarray) -> float | None:
    """Largest |Pearson correlation| of one displacement component with the drift's image components.

    ``d_mm``: a blade point's compensated displacement along one axis (NaN where
    not tracked); ``drift_px``: n x 2, the fixed points' image motion (x, y) the
    compensation removed. The blade's vibration is independent of the drone's
    hover, so after compensation a measurement keeps almost none of the drift
    (|r| ≤ 0.16 on the sessions at hand, even with a wrong scale). A
    component that follows it (|r| ≥ :data:`DRIFT_CORRELATION_LIMIT`, i.e.
    more than a quarter of its variance) tracks the background, e.g. a corner
    whose template is mostly scenery moving with parallax. None with fewer than
    :data:`MIN_CORRELATION_SAMPLES` common samples or no variance.
    """
    d = np.asarray(d_mm, float)
    drift = np.asarray(drift_px, float).reshape(len(d), -1)
    ok = np.isfinite(d) & np.isfinite(drift).all(axis=1)
    if ok.sum() < MIN_CORRELATION_SAMPLES:
        return None
    a = d[ok] - d[ok].mean()
    best = None
    for b in (drift[ok] - drift[ok].mean(axis=0)).T:
        den = float(np.sqrt((a @ a) * (b @ b)))
        if den > 0:
            r = abs(float(a @ b) / den)
            best = r if best is None else max(best, r)
    return best

"""Modes that die out early in an impact record: an onset-matched test, then SSI-cov on the leading part.

After an impact at the record's start, mode k is ``e^{-σt} (a cos ωt + b sin ωt) φ_k`` with
σ = ζω, and a fast-dying one is lost in correlations over the whole record. The matched
statistic at onset s is the channel-summed power of the data weighted by ``e^{-σ(t-s)}``
(:func:`_onset_power`: a matched filter for a damped sinusoid of known onset, Kay 1998,
*Fundamentals of Statistical Signal Processing II*, ch. 7), over its running median in frequency. Onsets in the record's later part, where
the transient has died, give its null distribution (a Gamma fitted by moments); a peak at the
start whose false-alarm probability over the whole band is small is identified by SSI-cov
(core/ssi.py) on the band around it, in the leading quarter only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, find_peaks, sosfiltfilt
from scipy.special import gammaincc

from bladevib_ros.core import bands, clustering, ssi

LEAD_FRACTION = 0.25  # the leading window is this fraction of the record, the rest gives the null
DECAY_DB = 6.0  # a record is an impact when its leading window holds this much more power than the later ones
DECAY_TIMES = (1.0, 0.5, 0.25, 0.125, 0.0625)  # 1/σ of the matched weights, fractions of the leading window
KERNEL_TIME_CONSTANTS = 4.0  # the weights run over this many 1/σ (at most the leading window)
FALSE_ALARM = 0.01  # a candidate's false-alarm probability over the band and the decay times
BAND_HALF_WIDTH = 0.15  # SSI band f / (1 + b) .. f (1 + b) around a candidate; also the null's frequency pool
LAG_CYCLES = 20.0  # block rows so that the correlations reach this many cycles of the candidate
MIN_CHANNELS = 3  # the shape checks (MAC) need a few channels
MAC_OWN = 0.8  # a candidate's onset shape must differ from every known mode's (MAC below this)


@dataclass
class LeadingMode:
    """A mode found in the leading window only."""

    mode: ssi.SsiMode
    snr_db: float  # matched onset power over its running median
    false_alarm: float  # probability that noise alone gives such a peak anywhere in the band
    window_s: float  # length of the leading window


def _detrended(Y: np.ndarray) -> np.ndarray:
    x = np.arange(Y.shape[0]) - (Y.shape[0] - 1) / 2
    Z = np.where(np.isfinite(Y), Y - np.nanmean(Y, axis=0), 0.0)
    return Z - np.outer(x, (x @ Z) / (x @ x))


def _onset_spectrum(Y: np.ndarray, start: int, weights: np.ndarray) -> np.ndarray:
    """FFT ``X[f, m]`` of ``Y[start:start+len(weights)] · weights`` (detrended)."""
    return np.fft.rfft(_detrended(Y[start:start + weights.size]) * weights[:, None], axis=0)


def _onset_spectra(Y: np.ndarray, starts, weights: np.ndarray) -> np.ndarray:
    """:func:`_onset_spectrum` at every onset of ``starts`` at once, ``X[s, f, m]``; ``Y`` finite."""
    segs = np.lib.stride_tricks.sliding_window_view(Y, weights.size, axis=0)[np.asarray(starts, int)]  # [s, m, size]
    x = np.arange(weights.size) - (weights.size - 1) / 2
    Z = segs - segs.mean(axis=2, keepdims=True)
    Z = Z - ((Z @ x) / (x @ x))[..., None] * x
    return np.fft.rfft(Z * weights, axis=2).transpose(0, 2, 1)


def _running_median(E: np.ndarray, width: int) -> np.ndarray:
    """Median of ``E[s, f]`` over ``width`` (odd) bins along f, edges repeated (percentile_filter's
    ``mode="nearest"``), by one partition of the sliding windows."""
    h = width // 2
    padded = np.concatenate([np.repeat(E[:, :1], h, axis=1), E, np.repeat(E[:, -1:], h, axis=1)], axis=1)
    windows = np.lib.stride_tricks.sliding_window_view(padded, width, axis=1)
    return np.partition(windows, h, axis=2)[..., h]


def _onset_power(Y: np.ndarray, start: int, weights: np.ndarray) -> np.ndarray:
    """Channel-summed power of :func:`_onset_spectrum`."""
    return np.sum(np.abs(_onset_spectrum(Y, start, weights)) ** 2, axis=1)


def _decaying(Y: np.ndarray, fs_hz: float, length: int, freq_min_hz: float, freq_max_hz: float) -> bool:
    """Whether the leading ``length`` samples hold :data:`DECAY_DB` more power in the band than the later windows."""
    freq = np.fft.rfftfreq(length, 1.0 / fs_hz)
    band = (freq >= freq_min_hz) & (freq <= freq_max_hz)
    hann = np.hanning(length)
    lead = _onset_power(Y, 0, hann)[band].sum()
    later = np.mean([_onset_power(Y, s, hann)[band].sum() for s in range(length, Y.shape[0] - length + 1, length // 2)])
    return bool(band.sum() >= 8 and 10 * np.log10(lead / max(later, 1e-300)) >= DECAY_DB)


def _onset_peaks(Y: np.ndarray, fs_hz: float, tau_s: float, length: int, freq_min_hz: float, freq_max_hz: float,
                 known_hz: list[float]) -> list[tuple[float, float, float, np.ndarray]]:
    """(frequency, power ratio, false-alarm probability, shape at the onset) of the onset peaks for
    weights ``e^{-t/τ}``; ``Y`` finite."""
    n = Y.shape[0]
    out = []
    size = int(min(length, math.ceil(KERNEL_TIME_CONSTANTS * tau_s * fs_hz)))
    freq = np.fft.rfftfreq(size, 1.0 / fs_hz)
    df = freq[1]
    starts = range(length, n - size + 1, max(1, size // 4))
    if len(starts) < 2:
        return out
    cells = max(1.0, (freq_max_hz - freq_min_hz) / df) * len(DECAY_TIMES)
    # The onset is abrupt (the impact); the end falls smoothly (half cosine) so that a strong
    # mode leaves no sidelobes where a weak one is sought.
    w = np.exp(-np.arange(size) / (fs_hz * tau_s)) * np.cos(0.5 * np.pi * np.arange(size) / size) ** 2
    band = (freq >= freq_min_hz) & (freq <= freq_max_hz)
    freq = freq[band]
    width = max(9, freq.size // 8) | 1  # running median over an eighth of the band
    X = _onset_spectra(Y, (0, *starts), w)[:, band]  # [onset, f, m]
    E = np.sum(np.abs(X) ** 2, axis=2)  # the floor from inside the band only (not the filtered-out edge)
    R = E / np.maximum(_running_median(E, width), 1e-300)
    X0, r0, null = X[0], R[0], R[1:]
    far = np.all(np.abs(freq[:, None] - np.asarray(known_hz, float)[None, :]) > 3 * df, axis=1)
    # The null pool of frequency k: every later onset at the frequencies within f_k (1 ± b), by prefix sums.
    lo = np.searchsorted(freq, freq * (1 - BAND_HALF_WIDTH))
    hi = np.searchsorted(freq, freq * (1 + BAND_HALF_WIDTH), side="right")
    count, s1, s2 = (np.concatenate([[0.0], np.cumsum(v)]) for v in
                     (far * null.shape[0], (null * far).sum(axis=0), (null ** 2 * far).sum(axis=0)))
    for k in find_peaks(np.where(far, r0, 0.0))[0]:
        n_pool = count[hi[k]] - count[lo[k]]
        if n_pool < 20:
            continue
        mean = (s1[hi[k]] - s1[lo[k]]) / n_pool
        var = (s2[hi[k]] - s2[lo[k]]) / n_pool - mean * mean
        p_cell = float(gammaincc(mean * mean / var, r0[k] * mean / var)) if var > 0 else 1.0  # Gamma survival
        if p_cell * cells <= FALSE_ALARM:
            out.append((float(freq[k]), float(r0[k]), min(1.0, p_cell * cells), X0[k]))
    return out


def _band_ssi(Y: np.ndarray, fs_hz: float, freq_hz: float, length: int, p: ssi.SsiParams) -> list[ssi.SsiMode]:
    """Stable SSI-cov modes of the leading ``length`` samples, band-passed to ``freq_hz`` (1 ± b)."""
    nyq = fs_hz / 2
    lo, hi = freq_hz / (1 + BAND_HALF_WIDTH), min(freq_hz * (1 + BAND_HALF_WIDTH), 0.95 * nyq)
    sos = butter(8, [lo / nyq, hi / nyq], btype="bandpass", output="sos")
    # Filtered over the whole record, then cut: the cut does not ring through the filter.
    Yb = sosfiltfilt(sos, np.where(np.isfinite(Y), Y - np.nanmean(Y, axis=0), 0.0), axis=0)[:length]
    i = min(int(math.ceil(LAG_CYCLES * fs_hz / freq_hz)), length // 4)
    i = max(i, int(math.ceil(p.order_max / Y.shape[1])) + 1)
    poles, _ = ssi.poles_by_order(Yb, fs_hz, i, p)
    ssi.stabilise(poles, p, length / fs_hz)
    return clustering.cluster_modes(poles, lo, hi, p)[0]


def leading_modes(Y: np.ndarray, fs_hz: float, freq_min_hz: float, freq_max_hz: float,
                  known: list[tuple[float, np.ndarray]], p: ssi.SsiParams) -> list[LeadingMode]:
    """Modes of a decaying record ``Y[n, m]`` (uniform at ``fs_hz``, NaN = missing) that only its
    leading window shows, in [freq_min, freq_max], apart from the ``known`` modes (frequency, shape).

    The record is an impact when the leading window's power in the band exceeds the later
    windows' mean by :data:`DECAY_DB`; the leading window must hold ``bands.FEW_CYCLES``
    cycles of a mode. For each decay time of :data:`DECAY_TIMES`, an onset peak must have a
    false-alarm probability (Bonferroni over the band's cells and the decay times) of at most
    :data:`FALSE_ALARM`, lie more than 3 bins from a known mode and have a shape of its own
    (MAC < :data:`MAC_OWN` with each known mode's: sidebands of a strong mode, modulated by a
    swing of the whole body, keep its shape); SSI-cov on the band around it must give a stable
    cluster within 2 bins of the peak.
    """
    n, m = Y.shape
    length = int(n * LEAD_FRACTION)
    freq_min_hz = max(freq_min_hz, bands.FEW_CYCLES * fs_hz / max(length, 1))
    if freq_min_hz >= freq_max_hz or m < MIN_CHANNELS or length < 64 \
            or not _decaying(Y, fs_hz, length, freq_min_hz, freq_max_hz):
        return []
    # The motion below the band (often far larger: a rigid-body swing) would leak into the
    # one-sided weights of the onset test.
    Yh = sosfiltfilt(butter(8, freq_min_hz / (fs_hz / 2), btype="highpass", output="sos"),
                     np.where(np.isfinite(Y), Y - np.nanmean(Y, axis=0), 0.0), axis=0)
    known_hz = [f for f, _ in known]
    peaks: dict[float, tuple[float, float]] = {}
    for fraction in DECAY_TIMES:
        for f, r, pf, shape in _onset_peaks(Yh, fs_hz, fraction * length / fs_hz, length, freq_min_hz, freq_max_hz,
                                            known_hz):
            if any(ssi.mac(shape, phi) >= MAC_OWN for _, phi in known):
                continue
            twin = [g for g in peaks if abs(g - f) <= BAND_HALF_WIDTH * f / 4]
            if not twin:
                peaks[f] = (r, pf)
            elif pf < peaks[twin[0]][1]:
                del peaks[twin[0]]
                peaks[f] = (r, pf)
    df = fs_hz / length
    out = []
    for f, (r, pf) in sorted(peaks.items()):
        near = [sm for sm in _band_ssi(Y, fs_hz, f, length, p) if abs(sm.freq_hz - f) <= 2 * df]
        if near:
            best = max(near, key=lambda sm: sm.n_poles)
            out.append(LeadingMode(best, float(10 * np.log10(r)), pf, length / fs_hz))
    return out

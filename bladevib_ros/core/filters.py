"""Elliptic high-pass filter for hover drift, causal (live) and zero-phase (offline).

The study removed the slow UAV hover drift with a 0.5 Hz high-pass (its "filtering"
alternative to the fixed point, Eq. 1). Here a 7th-order elliptic (Cauer) high-pass,
cut-off 0.5 Hz, 90 dB stop band, as second-order sections: :func:`highpass_zero_phase`
(``sosfiltfilt``, recorded signals: zero phase, ripple doubled, stop band 180 dB) and
:class:`StreamingHighpass` (``sosfilt`` with kept state, live: causal, with the
frequency-dependent delay :func:`group_delay_s`, s; every channel uses the same filter,
so phase between channels stays comparable).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from bladevib_ros.errors import InputError


class FilterError(InputError):
    """A filter cannot be designed for the given sampling (cut-off above Nyquist etc.)."""


@dataclass(frozen=True)
class HighpassParams:
    """Elliptic high-pass design (defaults: the study's 0.5 Hz, order 7, 90 dB)."""

    order: int = 7
    cutoff_hz: float = 0.5
    stopband_db: float = 90.0
    ripple_db: float = 0.1  # pass-band ripple (peak to peak)


def design_highpass(fs_hz: float, params: HighpassParams = HighpassParams()) -> np.ndarray:
    """Second-order sections of the elliptic high-pass at sampling rate ``fs_hz``."""
    if not (np.isfinite(fs_hz) and fs_hz > 0):
        raise FilterError(f"sampling rate must be positive, got {fs_hz}")
    if not 0 < params.cutoff_hz < fs_hz / 2:
        raise FilterError(f"high-pass cut-off {params.cutoff_hz} Hz must lie in (0, {fs_hz / 2:g}) Hz")
    if params.order < 1 or params.ripple_db <= 0 or params.stopband_db <= params.ripple_db:
        raise FilterError(f"invalid elliptic design {params}")
    return signal.ellip(params.order, params.ripple_db, params.stopband_db, params.cutoff_hz,
                        btype="highpass", output="sos", fs=fs_hz)


def group_delay_s(sos: np.ndarray, freq_hz: np.ndarray, fs_hz: float) -> np.ndarray:
    """Group delay -d(phase)/d(omega) of the causal filter at ``freq_hz``, in seconds.

    Computed per section (``scipy.signal.group_delay`` of each biquad) and summed,
    which stays accurate where the product's polynomial form would lose digits.
    """
    freq_hz = np.atleast_1d(np.asarray(freq_hz, float))
    w = 2 * np.pi * freq_hz / fs_hz
    total = np.zeros_like(w)
    for section in sos:
        _, gd = signal.group_delay((section[:3], section[3:]), w=w)
        total += gd
    return total / fs_hz


def highpass_zero_phase(x: np.ndarray, fs_hz: float, params: HighpassParams = HighpassParams(),
                        axis: int = 0) -> np.ndarray:
    """Zero-phase high-pass of a recorded signal (forward-backward ``sosfiltfilt``).

    NaN samples are not allowed here (interpolate gaps first); the signal must be
    longer than the filter's edge padding (3 x section count x 2 samples).
    """
    x = np.asarray(x, float)
    if not np.all(np.isfinite(x)):
        raise FilterError("zero-phase high-pass needs finite samples (fill gaps first)")
    sos = design_highpass(fs_hz, params)
    return signal.sosfiltfilt(sos, x, axis=axis)


class StreamingHighpass:
    """Causal elliptic high-pass over ``n_channels`` parallel channels, one sample at a time.

    A NaN input (a point not tracked in that frame) gives a NaN output and does
    not advance the state, so a dropout does not inject a step into the filter.
    """

    def __init__(self, fs_hz: float, n_channels: int, params: HighpassParams = HighpassParams()):
        self.sos = design_highpass(fs_hz, params)
        self.fs_hz = float(fs_hz)
        self._zi = np.zeros((self.sos.shape[0], 2, n_channels))

    def step(self, values: np.ndarray) -> np.ndarray:
        values = np.asarray(values, float)
        out = np.full(values.shape, np.nan)
        ok = np.isfinite(values)
        if ok.any():
            y, zi = signal.sosfilt(self.sos, values[ok][None, :], axis=0, zi=self._zi[:, :, ok])
            self._zi[:, :, ok] = zi
            out[ok] = y[0]
        return out

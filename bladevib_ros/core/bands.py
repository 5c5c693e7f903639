"""Analysis band, record length and decimation, chosen from the record itself.

A mode of frequency f (Hz) is identified from a record of T s only when it holds
:data:`MIN_CYCLES` cycles, so the lowest frequency analysed is ``max(freq_min, 10/T)``;
modes with fewer than :data:`FEW_CYCLES` cycles are flagged ``few_cycles``. The upper
edge is ``freq_max`` or 0.95 × Nyquist. SSI-cov with ``i`` block rows resolves
``f ≥ fs/(4i)``, so a range reaching lower is split into decimated bands
(:func:`plan_bands`, :func:`band_signals`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.signal import butter, sosfiltfilt

from bladevib_ros.errors import InputError

MIN_CYCLES = 10.0  # a record must hold this many cycles of a mode for it to be identified
FEW_CYCLES = 20.0  # ... and below this many the mode is flagged few_cycles
LOWPASS_FRACTION = 0.45  # anti-alias cut-off, fraction of a band's sampling rate
BAND_TOP_FRACTION = 0.4  # a decimated band reports modes up to this fraction of its rate
MIN_BAND_RATIO = 1.5  # a lower band must span at least this ratio of frequencies, else the band above reaches down


class BandError(InputError):
    """A record that cannot support any mode in the band asked for."""


@dataclass
class Band:
    f_lo_hz: float  # modes are reported from here ...
    f_hi_hz: float  # ... to here
    decimation: int  # q: the band is analysed at fs / q
    fs_hz: float
    highpass_hz: float | None  # zero-phase high-pass applied before SSI (None: none)


@dataclass
class BandPlan:
    bands: list[Band]  # from the highest band down
    freq_min_hz: float
    freq_max_hz: float
    warnings: list[str] = field(default_factory=list)


def plan_bands(fs_hz: float, n: int, freq_min_hz: float | None, freq_max_hz: float | None,
               block_rows: int, min_band_samples_per_row: float = 12.0) -> BandPlan:
    """The bands in which to identify ``n`` samples at ``fs_hz`` with at most ``block_rows``.

    A record too short for the frequency asked for is analysed from ``10/T`` with a
    warning, and refused only when ``10/T`` is above the highest analysable frequency.
    The channel spectra do not cut the upper edge: a free decay's mode that has died
    out stays under the Welch noise floor yet is a clear SSI pole.

    SSI-cov's correlations reach ``i/fs`` s with ``i`` block rows (at most ``block_rows``,
    core/ssi.py ``max_block_rows``); a mode is resolved when that lag covers a quarter of
    its period, ``f ≥ fs/(4i)``. Each band is analysed at its own rate ``fs/q`` and spans
    ``[fs_q/(4i), 0.4·fs_q]`` (0.4·fs_q/1.25 below another band). A band needs
    ``min_band_samples_per_row · i`` samples and a span of 1.5 in frequency, else its
    range is merged into the band above. Each band reports modes only inside its range.
    """
    duration = n / fs_hz
    nyq = fs_hz / 2
    warnings: list[str] = []
    top = 0.95 * nyq
    f_hi = min(freq_max_hz, top) if freq_max_hz else top
    f_support = MIN_CYCLES / duration
    f_lo = max(freq_min_hz or 0.0, f_support)
    if freq_min_hz and freq_min_hz < f_support:
        warnings.append(f"the record ({duration:.4g} s) holds {freq_min_hz * duration:.3g} cycles at {freq_min_hz:g} Hz: "
                        f"modes analysed from {f_support:.4g} Hz (>= {MIN_CYCLES:g} cycles)")
    if f_lo >= f_hi:
        if f_support >= top:
            raise BandError(f"{n} samples over {duration:.4g} s at {fs_hz:.5g} Hz: {MIN_CYCLES:g} cycles need "
                            f"f >= {f_support:.4g} Hz, above 0.95 x Nyquist ({top:.4g} Hz): no mode can be identified")
        raise BandError(f"band {f_lo:.4g}-{f_hi:.4g} Hz is empty: this record supports modes from "
                        f"{f_support:.4g} to {top:.4g} Hz")
    rows = max(2, block_rows)
    bands: list[Band] = []
    hi = f_hi
    while True:
        # a band's top is under BAND_TOP_FRACTION of its rate, with 25 % room below the band above
        margin = 1.25 if bands else 1.0
        q = 1 if margin * hi >= BAND_TOP_FRACTION * fs_hz else int(BAND_TOP_FRACTION * fs_hz / (margin * hi))
        q = max(1, min(q, int(n / (min_band_samples_per_row * rows))))
        if bands and q <= bands[-1].decimation:
            bands[-1].f_lo_hz = f_lo  # no lower rate has the samples for it: the band above reaches down
            break
        fs_q = fs_hz / q
        lo = fs_q / (4 * rows)
        if lo <= MIN_BAND_RATIO * f_lo:
            bands.append(Band(f_lo, hi, q, fs_q, None))  # what is left below is too narrow for a band of its own
            break
        bands.append(Band(lo, hi, q, fs_q, None))
        hi = lo
    for k, b in enumerate(bands):
        if k + 1 < len(bands):
            b.highpass_hz = 0.5 * b.f_lo_hz
    return BandPlan(bands, f_lo, f_hi, warnings)


def band_signals(Y: np.ndarray, fs_hz: float, band: Band) -> np.ndarray:
    """``Y[n, m]`` (NaN = missing) filtered and decimated for ``band``; a decimated cell is NaN when its
    q input cells hold one. Missing cells are filled with the channel mean for the filters only.

    Decimation: zero-phase Butterworth anti-alias low-pass at 0.45 × ``fs/q``, then every
    q-th sample; a zero-phase high-pass at half the band's lower edge keeps the (usually
    larger) motion below it from taking model order.
    """
    Y = np.asarray(Y, float)
    if band.decimation == 1 and band.highpass_hz is None:
        return Y
    ok = np.isfinite(Y)
    Z = np.where(ok, Y - np.nanmean(Y, axis=0), 0.0)  # every channel has valid cells (core/modal.py screens them)
    nyq = fs_hz / 2
    if band.decimation > 1:
        sos = butter(8, LOWPASS_FRACTION * band.fs_hz / nyq, output="sos")
        Z = sosfiltfilt(sos, Z, axis=0)
    if band.highpass_hz is not None and band.highpass_hz / nyq < 0.9:
        sos = butter(4, band.highpass_hz / nyq, btype="highpass", output="sos")
        Z = sosfiltfilt(sos, Z, axis=0)
    q = band.decimation
    out = Z[::q].copy()
    if not ok.all():
        n_out = out.shape[0]
        bad = ~ok
        pad = (-bad.shape[0]) % q
        blocks = np.concatenate([bad, np.zeros((pad, bad.shape[1]), bool)]).reshape(-1, q, bad.shape[1]).any(axis=1)
        out[blocks[:n_out]] = np.nan
    return out


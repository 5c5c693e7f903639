"""Automatic modal identification of multichannel signals, per window and tracked over time.

:func:`identify`, no hand picking: resampling to a uniform grid (core/resample.py), Welch
+ FDD (core/spectral.py), SSI-cov with an automatic stabilisation diagram (core/ssi.py),
free-decay refinement (core/decay.py) when it fits, then rejection of non-structural
frequencies (rotor 1P/3P), SNR and alias flags, uncertainty, baseline comparison.
Uncertainty floor for ambient data, Au's law (Au 2017, *Operational Modal Analysis*,
Springer, ch. 15): ``c.o.v.(f) ≈ √(ζ / (2π f T))``, ``c.o.v.(ζ) ≈ √(1 / (2π ζ f T))``
(f in Hz, T in s). :class:`SlidingModalIdentifier` tracks modes across windows by
frequency and MAC.
"""
from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from bladevib_ros.core import ssi
from bladevib_ros.core.identification import identify_uniform
from bladevib_ros.core.modal_types import ModalInputError, ModalParams, ModalResult
from bladevib_ros.core.resample import to_uniform
from bladevib_ros.core.settings import Setting, resolve
from bladevib_ros.errors import InputError



def identify(t_s, Y, channel_names: list[str], params: ModalParams | None = None,
             baseline: ModalResult | None = None) -> ModalResult:
    """Identify the modes of ``Y[n, m]`` sampled at ``t_s`` (s, may be irregular; NaN = missing).

    Steps: (1) irregular stamps → uniform grid with gaps reported; (2) Welch cross-spectral
    matrix + FDD: detection SNR and first shapes; (3) SSI-cov: frequencies beyond the bin
    width, damping, shapes; (4) free decay: when a fit of damped sinusoids at the raw stamps
    leaves a residual without peaks at the modes (≤ ``decay_peak_max_db`` over its floor), it
    refines frequencies, damping and shapes (maximum likelihood under white noise); otherwise
    the response is treated as ambient and SSI-cov's values stand; (5) rejection of given
    non-structural frequencies, SNR threshold, alias flags; uncertainty per mode; optional
    baseline comparison.
    """
    p = params or ModalParams()
    t = np.asarray(t_s, float).reshape(-1)
    Y = np.asarray(Y, float)
    if Y.ndim != 2 or Y.shape[0] != t.size or Y.shape[1] != len(channel_names):
        raise ModalInputError(f"signals {Y.shape} do not match {t.size} stamps × {len(channel_names)} channels")
    notes = []
    stamped = np.isfinite(t)
    if not stamped.all():
        notes.append(f"{int(np.sum(~stamped))} rows without a finite time stamp left out")
        t, Y = t[stamped], Y[stamped]
    if t.size and np.any(np.diff(t) <= 0):
        order = np.argsort(t, kind="stable")
        first = np.concatenate([[True], np.diff(t[order]) > 0])
        notes.append(f"stamps not increasing: rows sorted by time, {int(np.sum(~first))} with a repeated stamp left out")
        t, Y = t[order][first], Y[order][first]
    if t.size < 4:
        raise ModalInputError(f"{t.size} distinct time stamps: too few for modal identification")
    # A huge offset (a Unix time, a sensor's bias) costs precision in every product below, and
    # huge or tiny values overflow or underflow them: stamps from 0, channels from their median,
    # all scaled by one factor (shapes and SNRs are ratios, so they do not change).
    t0 = float(t[0])
    Y = np.where(np.isfinite(Y), Y, np.nan)
    for j in np.flatnonzero(np.isfinite(Y).any(axis=0)):
        Y[:, j] -= np.nanmedian(Y[:, j])
    scale = float(np.nanmax(np.abs(Y))) if np.isfinite(Y).any() else 0.0
    if scale > 0:
        Y /= scale
    uni = to_uniform(t - t0, Y, max_gap_periods=p.max_gap_periods)
    drop = _unusable_channels(uni.Y, p.max_missing_fraction)
    if len(drop) == len(channel_names):
        raise ModalInputError("no usable channel: " + "; ".join(f"{channel_names[j]} {why['reason']}"
                                                               for j, why in drop.items()))
    if drop:
        # Welch skips every segment a sparse channel leaves gaps in, and SSI's correlations
        # would be dominated by its gaps: identify on the well-sampled channels, the others'
        # shape entries are unknown (NaN) rather than a guess.
        keep = [j for j in range(len(channel_names)) if j not in drop]
        part = identify(t, Y[:, keep], [channel_names[j] for j in keep], p, baseline)
        part.channels = list(channel_names)
        for md in part.modes:
            shape = np.full(len(channel_names), np.nan)
            shape[keep] = md.shape
            md.shape = shape
        part.excluded_channels = [{"channel": channel_names[j], **why} for j, why in drop.items()]
        part.warnings = notes + part.warnings
        return part
    result = identify_uniform(t - t0, Y, uni, list(channel_names), p)
    result.t_start_s, result.t_end_s = result.t_start_s + t0, result.t_end_s + t0
    result.warnings = notes + result.warnings
    if baseline is not None:
        compare_baseline(result, baseline, p)
    return result


def _unusable_channels(Yu: np.ndarray, max_missing: float) -> dict[int, dict]:
    """Channels that cannot take part, {index: {missing_fraction, reason}}: too many missing cells, or constant."""
    out = {}
    for j in range(Yu.shape[1]):
        ok = np.isfinite(Yu[:, j])
        missing = round(float(1 - ok.mean()), 4)
        if missing > max_missing:
            out[j] = {"missing_fraction": missing, "reason": f"missing in {100 * missing:.0f} % of the record"}
        elif np.ptp(Yu[ok, j]) == 0:
            out[j] = {"missing_fraction": missing, "reason": "constant"}
    return out


def compare_baseline(result: ModalResult, baseline: ModalResult, p: ModalParams) -> None:
    """Match each mode to the baseline (nearest frequency among shapes with MAC ≥ baseline_mac_min)
    and flag the shift; sets ``result.alarm`` when any matched mode moved past ``alarm_shift_pct``."""
    common = [c for c in result.channels if c in baseline.channels]
    if not common:
        raise ModalInputError(f"the baseline's channels {baseline.channels[:4]} share none with {result.channels[:4]}")
    ia = [result.channels.index(c) for c in common]
    ib = [baseline.channels.index(c) for c in common]
    for md in result.modes:
        best = None
        for bm in baseline.modes:
            mac_v = ssi.mac(md.shape[ia], bm.shape[ib])
            shift = 100 * (md.frequency_hz - bm.frequency_hz) / bm.frequency_hz
            if mac_v >= p.baseline_mac_min and abs(shift) <= 25 and (best is None or abs(shift) < abs(best["shift_pct"])):
                best = {"frequency_hz": bm.frequency_hz, "shift_pct": shift, "mac": mac_v,
                        "alarm": abs(shift) > p.alarm_shift_pct}
        md.baseline = best
        result.alarm |= bool(best and best["alarm"])


@dataclass
class _Track:
    track_id: int
    freq_hz: float
    shape: np.ndarray
    history_hz: deque


class SlidingModalIdentifier:
    """Sliding-window identification with mode tracking.

    ``update(t_s, values)`` takes one sample (``values[m]``, NaN = missing) and
    returns a :class:`ModalResult` every ``hop_s`` of stamp time once a full
    window is buffered, else None. Modes are matched to tracks by frequency
    (within ``track_tol_freq``) and MAC (≥ ``track_mac_min``); each mode gets
    the track's id and the spread of its frequency over the last
    ``history_windows`` windows (overlapping windows share data, so this spread
    understates the uncertainty; Au's floor is kept as the minimum).
    """

    def __init__(self, channel_names: list[str], params: ModalParams | None = None, window_s: float = 30.0,
                 hop_s: float = 1.0, baseline: ModalResult | None = None, track_tol_freq: float = 0.05,
                 track_mac_min: float = 0.8, history_windows: int = 30):
        if window_s <= 0 or hop_s <= 0:
            raise ModalInputError("window_s and hop_s must be positive")
        self.channels = list(channel_names)
        self.params = params or ModalParams()
        self.window_s, self.hop_s = float(window_s), float(hop_s)
        self.baseline = baseline
        self.track_tol_freq, self.track_mac_min = track_tol_freq, track_mac_min
        self.history_windows = history_windows
        self._t: deque[float] = deque()
        self._y: deque[np.ndarray] = deque()
        self._next_s: float | None = None
        self._tracks: list[_Track] = []
        self._next_id = 0
        self.last_error: str | None = None
        self.n_out_of_order = 0
        self.n_failed = 0  # windows that could not be analysed (last_error says why)

    def update(self, t_s: float, values) -> ModalResult | None:
        v = np.asarray(values, float).reshape(-1)
        if v.size != len(self.channels):
            raise ModalInputError(f"{v.size} values for {len(self.channels)} channels")
        if self._t and t_s <= self._t[-1]:
            self.n_out_of_order += 1  # the buffer must stay sorted: drop it, count it
            return None
        self._t.append(float(t_s))
        self._y.append(v)
        while self._t and self._t[0] < t_s - self.window_s:
            self._t.popleft()
            self._y.popleft()
        if self._next_s is None:
            self._next_s = self._t[0] + self.window_s * (1 - 1e-6)
        if t_s < self._next_s:
            return None
        self._next_s = t_s + self.hop_s * (1 - 1e-6)
        try:
            res = identify(np.fromiter(self._t, float), np.array(self._y), self.channels, self.params, self.baseline)
        except InputError as exc:
            self.last_error = str(exc)
            self.n_failed += 1
            return None
        self.last_error = None
        self._track(res)
        return res

    def _track(self, res: ModalResult) -> None:
        used: set[int] = set()
        for md in res.modes:
            best, best_score = None, None
            for tr in self._tracks:
                if tr.track_id in used:
                    continue
                df = abs(md.frequency_hz - tr.freq_hz) / tr.freq_hz
                mac_v = ssi.mac(md.shape, tr.shape)
                if df <= self.track_tol_freq and mac_v >= self.track_mac_min:
                    score = df / self.track_tol_freq + (1 - mac_v)
                    if best_score is None or score < best_score:
                        best, best_score = tr, score
            if best is None:
                best = _Track(self._next_id, md.frequency_hz, md.shape, deque(maxlen=self.history_windows))
                self._next_id += 1
                self._tracks.append(best)
            used.add(best.track_id)
            best.freq_hz, best.shape = md.frequency_hz, md.shape
            best.history_hz.append(md.frequency_hz)
            md.track_id = best.track_id
            if len(best.history_hz) >= 3:
                md.window_std_hz = float(np.std(best.history_hz, ddof=1))
                md.frequency_cov = max(md.frequency_cov, md.window_std_hz / md.frequency_hz)


def attach_window_spread(result: ModalResult, windows: list[ModalResult], window_s: float,
                         tol_freq: float = 0.05, mac_min: float = 0.8) -> None:
    """Uncertainty of the whole-record modes from their spread across windows (or segments).

    Each whole-record mode is matched in every window (within ``tol_freq``, MAC ≥
    ``mac_min``); the standard deviation of the matched window frequencies (and damping
    ratios), divided by √(record / window) (the number of independent windows), is a
    data-driven standard error of the whole-record value; the reported ``frequency_cov``
    and ``damping_cov`` (and the ``_std`` fields) are the larger of it and the model-based value.
    """
    n_indep = max(1.0, result.duration_s / window_s)
    for md in result.modes:
        got = []
        for w in windows:
            best = [x for x in w.modes if abs(x.frequency_hz / md.frequency_hz - 1) <= tol_freq
                    and ssi.mac(x.shape, md.shape) >= mac_min]
            if best:
                got.append(min(best, key=lambda x: abs(x.frequency_hz - md.frequency_hz)))
        if len(got) >= 2:
            md.window_std_hz = float(np.std([x.frequency_hz for x in got], ddof=1))
            z_std = float(np.std([x.damping_ratio for x in got], ddof=1))
            md.frequency_cov = max(md.frequency_cov, md.window_std_hz / md.frequency_hz / math.sqrt(n_indep))
            md.damping_cov = max(md.damping_cov, z_std / max(md.damping_ratio, 1e-12) / math.sqrt(n_indep))
            md.frequency_std_hz = md.frequency_cov * md.frequency_hz
            md.damping_std = md.damping_cov * md.damping_ratio


def window_summary(res: ModalResult) -> dict:
    """A compact per-window record for modal.json ``windows``."""
    return {"t_start_s": res.t_start_s, "t_end_s": res.t_end_s, "excitation": res.excitation, "alarm": res.alarm,
            "modes": [{"frequency_hz": md.frequency_hz, "damping_ratio": md.damping_ratio, "track_id": md.track_id,
                       "frequency_cov": md.frequency_cov, "snr_db": md.snr_db} for md in res.modes]}


SEGMENTS = 4  # without windows, a long record is identified again in this many consecutive segments ...
SEGMENT_MIN_CYCLES = 15.0  # ... when each holds this many cycles of the lowest mode found


@dataclass
class RecordIdentification:
    """Whole-record modes with the sliding-window (or segment) history behind their uncertainty."""

    result: ModalResult  # windows summarised in result.windows
    n_failed_windows: int
    window_errors: list[str]
    n_segments: int = 0  # segments whose spread entered the uncertainty (0: none)


def identify_record(t_s, Y, channel_names: list[str], params: ModalParams | None = None, window_s: float = 0.0,
                    hop_s: float = 0.0, baseline: ModalResult | None = None) -> RecordIdentification:
    """:func:`identify` on the whole record and, with ``window_s``, on every window (hop ``hop_s``);
    without, on :data:`SEGMENTS` consecutive segments of a long record.

    The windows are those the live ``modal_identifier`` node would analyse over
    the same samples; the windows' or segments' spread sets each whole-record mode's
    data-driven uncertainty (:func:`attach_window_spread`; segments: :func:`segment_spread`).
    """
    result = identify(t_s, Y, channel_names, params, baseline)
    if not window_s:
        return RecordIdentification(result, 0, [], segment_spread(result, t_s, Y, channel_names, params))
    slider = SlidingModalIdentifier(channel_names, params, window_s=window_s, hop_s=hop_s or window_s, baseline=baseline)
    windows, errors = [], []
    for t, y in zip(np.asarray(t_s, float), np.asarray(Y, float)):
        w = slider.update(t, y)
        if w is not None:
            windows.append(w)
        elif slider.last_error and slider.last_error not in errors:
            errors.append(slider.last_error)
    attach_window_spread(result, windows, window_s)
    result.windows = [window_summary(w) for w in windows]
    return RecordIdentification(result, slider.n_failed, errors)


def segment_spread(result: ModalResult, t_s, Y, channel_names: list[str], params: ModalParams | None) -> int:
    """Stability of the whole record's modes over :data:`SEGMENTS` consecutive segments, as their uncertainty.

    Only a record whose segments each hold :data:`SEGMENT_MIN_CYCLES` cycles of its lowest
    mode is split; each segment is identified alone (a segment that cannot be is left out)
    and the modes' spread across segments, over √(segments), bounds their uncertainty from
    below (:func:`attach_window_spread`): Au's floor assumes the model, the segments measure
    the data. Returns the number of segments used (0: not split); ``result.params["segments"]``.
    """
    seg_s = result.duration_s / SEGMENTS
    if not result.modes or min(md.frequency_hz for md in result.modes) * seg_s < SEGMENT_MIN_CYCLES:
        return 0
    t = np.asarray(t_s, float)
    Y = np.asarray(Y, float)
    edges = result.t_start_s + seg_s * np.arange(SEGMENTS + 1)
    segments = []
    for a, b in zip(edges[:-1], edges[1:]):
        inside = (t >= a) & (t < b) if b < edges[-1] else (t >= a)
        try:
            segments.append(identify(t[inside], Y[inside], channel_names, params))
        except InputError:
            continue
    if len(segments) < 2:
        return 0
    attach_window_spread(result, segments, seg_s)
    result.params["segments"] = len(segments)
    return len(segments)


SETTINGS = (
    Setting("window_s", 30.0, "analysis window (s)", 2.0, 3600.0),
    Setting("hop_s", 1.0, "time between windows (s of stamp time)", 0.05, 3600.0),
    Setting("freq_min_hz", 0.0, "lowest frequency of interest (0 = from the window: >= 10 cycles)", 0.0, 1e5),
    Setting("freq_max_hz", 0.0, "highest frequency of interest (0 = from the spectra, at most 0.95 x Nyquist)", 0.0, 1e5),
    Setting("exclude_hz", "", "comma-separated non-structural frequencies to reject (rotor 1P, 3P)"),
    Setting("alarm_shift_pct", 3.0, "WARN when a mode moves more than this vs baseline (%)", 0.0, 100.0),
    Setting("snr_min_db", 6.0, "detection SNR of a mode (dB)", 0.0, 60.0),
)


@dataclass(frozen=True)
class ModalSettings:
    params: ModalParams
    window_s: float
    hop_s: float


def modal_settings(values: Mapping) -> ModalSettings:
    """ModalParams and the window of ``modal_identifier`` from its parameters (:data:`SETTINGS`)."""
    v = resolve(SETTINGS, values)
    try:
        exclude = tuple(float(x) for x in v["exclude_hz"].split(",") if x.strip())
    except ValueError:
        raise ModalInputError(f"exclude_hz: expected comma-separated numbers, got {v['exclude_hz']!r}") from None
    params = ModalParams(freq_min_hz=v["freq_min_hz"], freq_max_hz=v["freq_max_hz"] or None, exclude_hz=exclude,
                         alarm_shift_pct=v["alarm_shift_pct"], snr_min_db=v["snr_min_db"])
    return ModalSettings(params, v["window_s"], v["hop_s"])

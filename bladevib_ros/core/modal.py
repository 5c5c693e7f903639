"""Automatic modal identification of multichannel signals, per window and tracked over time.

Pipeline of :func:`identify` (no hand picking anywhere):

1. irregular stamps → uniform grid with gaps reported (core/resample.py);
2. Welch cross-spectral matrix + FDD (core/spectral.py): detection SNR and first shapes;
3. SSI-cov with an automatic stabilisation diagram (core/ssi.py): frequencies
   beyond the bin width, damping, shapes;
4. free decay: when a fit of damped sinusoids at the raw stamps leaves a
   residual without peaks at the modes (≤ ``decay_peak_max_db`` over its floor), it refines frequencies, damping and shapes
   (core/decay.py, maximum likelihood under white noise); otherwise the
   response is treated as ambient and SSI-cov's values stand;
5. rejection of given non-structural frequencies (rotor 1P/3P), SNR threshold,
   alias flags; uncertainty per mode; optional baseline comparison.

Uncertainty floor for ambient data, Au's law (Au 2017, *Operational Modal
Analysis*, Springer, ch. 15): ``c.o.v.(f) ≈ √(ζ / (2π f T))``,
``c.o.v.(ζ) ≈ √(1 / (2π ζ f T))`` for a record of length T.

:class:`SlidingModalIdentifier` runs :func:`identify` on a sliding window and
tracks modes across windows by frequency and MAC; the spread of a track's
frequency over the recent windows is its uncertainty (never below Au's floor).
"""
from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field

import numpy as np

from bladevib_ros.core import decay, spectral, ssi
from bladevib_ros.core.resample import SamplingReport, to_uniform
from bladevib_ros.core.settings import Setting, resolve
from bladevib_ros.errors import InputError


class ModalInputError(InputError):
    """Signals that cannot be identified (shape mismatch, too short)."""


@dataclass
class ModalParams:
    freq_min_hz: float = 0.2
    freq_max_hz: float | None = None  # None: 0.95 × Nyquist
    snr_min_db: float = 6.0  # ambient detection: FDD s1 over its local floor at the mode
    decay_snr_min_db: float = 15.0  # free decay detection: mode energy over a fitted noise component's (2mσ²)
    welch_segments: int = 4  # window length / Welch segment length (50 % overlap)
    exclude_hz: tuple[float, ...] = ()  # non-structural frequencies (1P, 3P, ...)
    exclude_tol_pct: float = 2.0  # a mode within this of an excluded frequency is rejected
    alias_guard: float = 0.8  # modes above this fraction of Nyquist are flagged as possible aliases
    decay_start_drop_db: float = 10.0  # free decay: the starting poles must lower the peaks this much
    decay_peak_max_db: float = 8.0  # free decay: the fit's residual keeps no more than this at the modes
    max_gap_periods: float = 3.0  # longest gap (in sample periods) interpolated across
    max_missing_fraction: float = 0.25  # a channel missing more of the record is left out (its shape entry too)
    alarm_shift_pct: float = 3.0  # |frequency shift| vs baseline that raises the alarm
    baseline_mac_min: float = 0.8  # a baseline mode matches only with at least this MAC
    whittle: bool = True  # ambient: refine SSI modes by a Whittle fit of the modal coordinate
    whittle_min_bins: float = 2.0  # ... when the half-power bandwidth 2ζf spans this many FFT bins
    ssi: ssi.SsiParams = field(default_factory=ssi.SsiParams)


@dataclass
class Mode:
    frequency_hz: float
    damping_ratio: float
    shape: np.ndarray  # [m] real, max abs 1, largest component positive
    snr_db: float
    n_stable_poles: int
    frequency_cov: float  # reported relative standard uncertainty of f (max of the estimates below)
    damping_cov: float
    au_frequency_cov: float  # Au's floor for this record length
    au_damping_cov: float
    method: str  # "ssi-cov", "ssi-cov+whittle" (ambient) or "decay-fit" (free decay)
    mac_fdd: float  # MAC between this shape and the FDD first singular vector at the mode
    energy_snr_db: float = float("nan")  # free decay: mode energy / noise energy over the record, all channels
    possible_alias: bool = False
    alias_candidates_hz: list[float] = field(default_factory=list)
    track_id: int | None = None
    window_std_hz: float | None = None  # spread across windows (sliding or sub-windows)
    baseline: dict | None = None  # {frequency_hz, shift_pct, mac, alarm}


@dataclass
class ModalResult:
    channels: list[str]
    modes: list[Mode]
    t_start_s: float
    t_end_s: float
    sampling: SamplingReport | None
    excitation: str  # "free_decay", "ambient" or "none" (no stable mode)
    rejected: list[dict] = field(default_factory=list)  # {frequency_hz, reason}
    excluded_channels: list[dict] = field(default_factory=list)  # {channel, missing_fraction}: not used
    windows: list[dict] = field(default_factory=list)
    alarm: bool = False
    params: dict = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s

    def to_dict(self) -> dict:
        """The modal.json document (interfaces §2) plus the extra keys."""
        modes = []
        for md in self.modes:
            d = {"frequency_hz": md.frequency_hz, "damping_ratio": md.damping_ratio,
                 "shape": {c: float(v) for c, v in zip(self.channels, md.shape) if np.isfinite(v)}}
            d.update({k: v for k, v in asdict(md).items() if k not in d})
            modes.append(d)
        return {"modes": modes, "channels": list(self.channels), "t_start_s": self.t_start_s,
                "t_end_s": self.t_end_s, "duration_s": self.duration_s, "excitation": self.excitation,
                "sampling": self.sampling.to_dict() if self.sampling else None, "rejected": self.rejected,
                "excluded_channels": self.excluded_channels, "alarm": self.alarm, "windows": self.windows, "params": self.params}

    @classmethod
    def from_dict(cls, doc: dict) -> ModalResult:
        """Rebuild from a modal.json document (only the §2 keys are required)."""
        if not isinstance(doc, dict) or not isinstance(doc.get("modes"), list):
            raise ModalInputError("modal.json needs a 'modes' list")
        channels: list[str] = list(doc.get("channels") or [])
        modes = []
        for i, raw in enumerate(doc["modes"]):
            try:
                f, z, shape = float(raw["frequency_hz"]), float(raw["damping_ratio"]), dict(raw["shape"])
            except (KeyError, TypeError, ValueError):
                raise ModalInputError(f"modal.json mode {i}: needs frequency_hz, damping_ratio and shape") from None
            for c in shape:
                if c not in channels:
                    channels.append(c)
            modes.append((f, z, shape, raw))
        out = []
        nan = float("nan")
        for f, z, shape, raw in modes:
            vec = np.array([float(shape.get(c, np.nan)) for c in channels])
            out.append(Mode(f, z, vec, float(raw.get("snr_db", nan)), int(raw.get("n_stable_poles", 0)),
                            float(raw.get("frequency_cov", nan)), float(raw.get("damping_cov", nan)),
                            float(raw.get("au_frequency_cov", nan)), float(raw.get("au_damping_cov", nan)),
                            str(raw.get("method", "unknown")), float(raw.get("mac_fdd", nan)),
                            track_id=raw.get("track_id")))
        return cls(channels, sorted(out, key=lambda m: m.frequency_hz), float(doc.get("t_start_s", nan)),
                   float(doc.get("t_end_s", nan)), None, str(doc.get("excitation", "unknown")))


def real_shape(phi: np.ndarray) -> np.ndarray:
    """Complex shape → real: rotate by the phase of its largest component, keep the real part,
    scale to max abs 1 with the largest component positive."""
    phi = np.asarray(phi, complex)
    phi = np.where(np.isfinite(phi), phi, 0)
    k = int(np.argmax(np.abs(phi)))
    if abs(phi[k]) == 0:
        return np.zeros(phi.size)
    v = (phi * np.exp(-1j * np.angle(phi[k]))).real
    return v / v[k]


def au_cov(freq_hz: float, damping: float, duration_s: float) -> tuple[float, float]:
    """Au's asymptotic c.o.v. of frequency and damping for an ambient record of ``duration_s``."""
    x = 2 * math.pi * freq_hz * duration_s
    z = max(damping, 1e-6)
    return math.sqrt(z / x), math.sqrt(1 / (z * x))


def alias_candidates(freq_hz: float, fs_hz: float, freq_limit_hz: float) -> list[float]:
    """Frequencies above Nyquist that fold onto ``freq_hz`` when sampled at ``fs_hz``: k·fs ± f."""
    out = []
    k = 1
    while k * fs_hz - freq_hz <= freq_limit_hz:
        out += [c for c in (k * fs_hz - freq_hz, k * fs_hz + freq_hz) if c <= freq_limit_hz]
        k += 1
    return out


def _alias_test(t_s: np.ndarray, q: np.ndarray, freq_hz: float, damping: float, candidates: list[float]) -> list[float]:
    """Jittered stamps break aliasing: content truly at ``f_c`` stays coherent at ``f_c`` in a
    non-uniform DFT at the real stamps and smears at its alias ``f``. A candidate whose band
    power (±max(2ζf, 3/T)) exceeds the mode's own is the likelier origin. Only informative when
    the jitter dephases the candidates (2π·f_c·jitter ≳ 0.3; checked by the caller)."""
    ok = np.isfinite(q)
    t, q = t_s[ok], q[ok] - np.mean(q[ok])
    hw = max(2 * damping * freq_hz, 3.0 / (t[-1] - t[0]))
    offsets = np.linspace(-hw, hw, 9)

    def band_power(f):
        return float(np.sum(np.abs(np.exp(-2j * np.pi * np.outer(f + offsets, t)) @ q) ** 2))

    p0 = band_power(freq_hz)
    power = {c: band_power(c) for c in candidates}
    return sorted((c for c in candidates if power[c] > p0), key=lambda c: -power[c])


def identify(t_s, Y, channel_names: list[str], params: ModalParams | None = None,
             baseline: ModalResult | None = None) -> ModalResult:
    """Identify the modes of ``Y[n, m]`` sampled at ``t_s`` (s, may be irregular; NaN = missing)."""
    p = params or ModalParams()
    t = np.asarray(t_s, float)
    Y = np.asarray(Y, float)
    if Y.ndim != 2 or Y.shape[0] != t.size or Y.shape[1] != len(channel_names):
        raise ModalInputError(f"signals {Y.shape} do not match {t.size} stamps × {len(channel_names)} channels")
    uni = to_uniform(t, Y, max_gap_periods=p.max_gap_periods)
    missing = np.mean(~np.isfinite(uni.Y), axis=0)
    drop = missing > p.max_missing_fraction
    if drop.any() and not drop.all():
        # Welch skips every segment a sparse channel leaves gaps in, and SSI's correlations
        # would be dominated by its gaps: identify on the well-sampled channels, the others'
        # shape entries are unknown (NaN) rather than a guess.
        keep = np.flatnonzero(~drop)
        part = identify(t, Y[:, keep], [channel_names[j] for j in keep], p, baseline)
        part.channels = list(channel_names)
        for md in part.modes:
            shape = np.full(len(channel_names), np.nan)
            shape[keep] = md.shape
            md.shape = shape
        part.excluded_channels = [{"channel": channel_names[j], "missing_fraction": round(float(missing[j]), 4)}
                                  for j in np.flatnonzero(drop)]
        return part
    fs, n, m = uni.fs_hz, uni.Y.shape[0], Y.shape[1]
    nyq = fs / 2
    f_hi = min(p.freq_max_hz or 0.95 * nyq, 0.95 * nyq)
    duration = float(t[-1] - t[0])
    result = ModalResult(list(channel_names), [], float(t[0]), float(t[-1]), uni.report, "none",
                         params={"freq_min_hz": p.freq_min_hz, "freq_max_hz": f_hi, "exclude_hz": list(p.exclude_hz),
                                 "snr_min_db": p.snr_min_db, "alarm_shift_pct": p.alarm_shift_pct})
    if n < 64 or duration * p.freq_min_hz < 1:
        raise ModalInputError(f"{n} samples over {duration:.1f} s: too short for modes above {p.freq_min_hz} Hz")
    nperseg = max(32, n // p.welch_segments)
    spec = spectral.welch_csd(uni.Y, fs, nperseg)
    i = ssi.auto_block_rows(fs, p.freq_min_hz, m, p.ssi)
    if n < 4 * i:
        i = max(2, n // 4)
    # Cells bridged across a dropped frame stay in: leaving them out of the correlations
    # (they could be skipped) weights a non-stationary free decay unevenly across lags and
    # breaks the exact T = OΓ structure, which costs more than the spline's error.
    poles = ssi.poles_by_order(uni.Y, fs, i, p.ssi)
    ssi.stabilise(poles, p.ssi, n / fs)
    found = ssi.select_modes(poles, p.freq_min_hz, f_hi, p.ssi)
    s1, u1 = spectral.fdd(spec)
    # Excluded (non-structural) frequencies stay in the model until the end: a free-decay
    # fit must still explain the rotor harmonic, it is only not reported as a mode.
    kept = list(found)
    if not kept:
        return result
    freq = np.array([sm.freq_hz for sm in kept])
    zeta = np.array([sm.damping for sm in kept])
    data_db = _peaks_left_db(spec, freq, zeta)

    def residual_db(R: np.ndarray, sel: np.ndarray) -> float:
        ru = to_uniform(t, R, fs_hz=fs, max_gap_periods=p.max_gap_periods, cubic=False)
        return _peaks_left_db(spectral.welch_csd(ru.Y, fs, nperseg), freq[sel], zeta[sel])

    # Free decay? The starting poles must already remove most of the resonance peaks
    # (an ambient response keeps them), and the converged fit must leave ~white noise.
    # Poles the fit cannot support (damping <= 0, moved > 5 %, not significant) are dropped
    # and the rest refitted.
    all_ = np.arange(len(kept))
    fit = decay.fit_decay(t, Y, freq, zeta, gate=lambda R: data_db - residual_db(R, all_) >= p.decay_start_drop_db)
    sel = all_
    decay_rejects: list[dict] = []
    while fit is not None and sel.size:
        bad = ((fit.damping <= 0) | (np.abs(fit.freq_hz - freq[sel]) > 0.05 * freq[sel])
               | ~(fit.detect_snr_db >= p.decay_snr_min_db))
        if not bad.any():
            break
        decay_rejects += [{"frequency_hz": float(freq[j]), "reason": f"free-decay fit: not significant "
                           f"(SNR {fit.detect_snr_db[q]:.1f} dB, damping {fit.damping[q]:.3g})"}
                          for q, j in enumerate(sel) if bad[q]]
        sel = sel[~bad]
        fit = decay.fit_decay(t, Y, freq[sel], zeta[sel]) if sel.size else None
    if fit is not None and fit.converged and residual_db(fit.residual, sel) <= p.decay_peak_max_db:
        method = "decay-fit"
        result.rejected += decay_rejects
        kept = [kept[j] for j in sel]
        freq, zeta, shapes = fit.freq_hz, fit.damping, fit.shapes
        f_std, z_std, energy_snr = fit.freq_std_hz, fit.damping_std, fit.snr_db
        snrs = fit.detect_snr_db
    else:
        method = "ssi-cov"
        kept, snrs = _claim_fdd_peaks(kept, spec, p, f_hi, result.rejected)
        freq = np.array([sm.freq_hz for sm in kept])
        zeta = np.array([sm.damping for sm in kept])
        shapes = np.array([sm.shape for sm in kept]).reshape(len(kept), m)
        f_std = np.array([sm.freq_spread_hz for sm in kept])
        z_std = np.zeros(len(kept))
        energy_snr = np.full(len(kept), np.nan)
    snr_min = p.decay_snr_min_db if method == "decay-fit" else p.snr_min_db
    ok = snrs >= snr_min
    for k in np.flatnonzero(~ok):
        result.rejected.append({"frequency_hz": float(freq[k]), "reason": f"SNR {snrs[k]:.1f} dB < {snr_min:g} dB"})
    tol = np.maximum(p.exclude_tol_pct / 100 * freq, spec.freq_hz[1] / 2)
    for k in np.flatnonzero(ok):
        near = [x for x in p.exclude_hz if abs(x - freq[k]) <= tol[k]]
        if near:
            ok[k] = False
            result.rejected.append({"frequency_hz": float(freq[k]),
                                    "reason": f"excluded non-structural frequency {near[0]:g} Hz"})
    kept = [sm for sm, o in zip(kept, ok) if o]
    freq, zeta, shapes, f_std, z_std, snrs = freq[ok], zeta[ok], shapes[ok], f_std[ok], z_std[ok], snrs[ok]
    energy_snr = energy_snr[ok]
    if not kept:
        return result
    if method == "ssi-cov":
        method = _whittle_refine(uni.Y, fs, freq, zeta, shapes, p)
    result.excitation = "free_decay" if method == "decay-fit" else "ambient"
    for k, sm in enumerate(kept):
        shape = real_shape(shapes[k])
        au_f, au_z = au_cov(freq[k], zeta[k], duration)
        if method == "decay-fit":
            f_cov, z_cov = f_std[k] / freq[k], z_std[k] / zeta[k]
        else:
            f_cov, z_cov = max(au_f, f_std[k] / freq[k]), au_z
        kb = int(np.argmin(np.abs(spec.freq_hz - freq[k])))
        cands = alias_candidates(freq[k], fs, fs + freq[k])
        alias = freq[k] > p.alias_guard * nyq
        stronger = []
        if 2 * np.pi * uni.report.jitter_rms_s * (fs - freq[k]) >= 0.3:
            q = np.where(np.isfinite(Y).any(axis=1), np.nansum(Y * shape, axis=1), np.nan)  # modal coordinate
            stronger = _alias_test(t, q, freq[k], zeta[k], cands)
        result.modes.append(Mode(float(freq[k]), float(zeta[k]), shape, float(snrs[k]), sm.n_poles, float(f_cov),
                                 float(z_cov), au_f, au_z, method, ssi.mac(u1[kb], shape),
                                 energy_snr_db=float(energy_snr[k]), possible_alias=bool(alias or stronger),
                                 alias_candidates_hz=[float(c) for c in (stronger or (cands[:2] if alias else []))]))
    result.modes.sort(key=lambda md: md.frequency_hz)
    if baseline is not None:
        compare_baseline(result, baseline, p)
    return result


def _peaks_left_db(spec: spectral.Spectrum, freq: np.ndarray, zeta: np.ndarray) -> float:
    """Largest band-mean of the PSD trace at the modes over its local floor, in dB.

    Applied to a free decay's fit residual it is ≈ 0 dB (white noise left);
    an ambient response keeps its resonances (≫ 0 dB)."""
    if spec.n_segments == 0:
        return float("inf")
    tr = np.real(np.trace(spec.G, axis1=1, axis2=2))
    floor = spectral.noise_floor(tr, max(9, tr.size // 4))
    df = spec.freq_hz[1] - spec.freq_hz[0]
    worst = -np.inf
    for f, z in zip(freq, zeta):
        band = np.abs(spec.freq_hz - f) <= max(df, z * f)
        k = int(np.argmin(np.abs(spec.freq_hz - f)))
        worst = max(worst, 10 * np.log10(np.mean(tr[band]) / floor[k]) if floor[k] > 0 else np.inf)
    return float(worst)


def _whittle_refine(Yu: np.ndarray, fs_hz: float, freq: np.ndarray, zeta: np.ndarray, shapes: np.ndarray,
                    p: ModalParams) -> str:
    """Ambient: refine each SSI mode by a Whittle (Bayesian-FFT-like) fit of its modal coordinate.

    The modal filter ``Q = Y pinv(Φ)ᵀ`` (real shapes) separates the modes; a fit that
    leaves the SSI frequency by more than 2ζf is not trusted and the SSI value stays.
    Updates ``freq`` and ``zeta`` in place; returns the method label.
    """
    if not p.whittle:
        return "ssi-cov"
    Phi = np.array([real_shape(s) for s in shapes])  # [K, m]
    Z = np.where(np.isfinite(Yu), Yu - np.nanmean(Yu, axis=0), 0.0)
    Q = Z @ np.linalg.pinv(Phi)
    used = False
    T = Yu.shape[0] / fs_hz
    for k in range(freq.size):
        if 2 * zeta[k] * freq[k] * T < p.whittle_min_bins:
            continue  # peak narrower than the FFT resolution: the periodogram cannot resolve it
        w = spectral.whittle_sdof(Q[:, k], fs_hz, freq[k], zeta[k])
        if w.success and abs(w.freq_hz - freq[k]) <= 2 * zeta[k] * freq[k]:
            freq[k], zeta[k], used = w.freq_hz, w.damping, True
    return "ssi-cov+whittle" if used else "ssi-cov"


def _claim_fdd_peaks(cands: list[ssi.SsiMode], spec: spectral.Spectrum, p: ModalParams, f_hi: float,
                     rejected: list[dict]) -> tuple[list[ssi.SsiMode], np.ndarray]:
    """Ambient response: FDD detects, SSI refines. Each FDD peak with SNR ≥ ``snr_min_db`` is
    claimed by the SSI mode within ``max(2 bins, 2ζf)`` holding the most stable poles;
    SSI modes without a peak (split or noise poles) are rejected."""
    peaks = spectral.fdd_peaks(spec, p.freq_min_hz, f_hi, p.snr_min_db) if spec.n_segments else []
    df_bin = spec.freq_hz[1] - spec.freq_hz[0] if spec.freq_hz.size > 1 else np.inf
    claimed: dict[int, float] = {}
    for pk in peaks:
        near = [j for j, sm in enumerate(cands)
                if abs(sm.freq_hz - pk.freq_hz) <= max(2 * df_bin, 2 * sm.damping * sm.freq_hz)]
        if near:
            j = max(near, key=lambda j: (cands[j].n_poles, -abs(cands[j].freq_hz - pk.freq_hz)))
            claimed[j] = max(claimed.get(j, -np.inf), pk.snr_db)
    for j, sm in enumerate(cands):
        if j not in claimed:
            rejected.append({"frequency_hz": sm.freq_hz, "reason": f"no FDD peak with SNR >= {p.snr_min_db:g} dB"})
    # One physical mode can leave two SSI clusters (pole splitting, a noise ripple on a broad
    # peak): same shape, nearby frequency; keep the stronger one. Distinct modes have
    # (mass-)orthogonal shapes, so with >= 3 channels a MAC >= 0.95 within 25 % is one mode;
    # with fewer channels every MAC is high and only 10 % apart counts.
    m = cands[0].shape.size if cands else 0
    span, mac_twin = (0.25, 0.95) if m >= 3 else (0.10, 0.9)
    order = sorted(claimed, key=lambda j: (-claimed[j], -cands[j].n_poles))
    keep: list[int] = []
    for j in order:
        twin = [q for q in keep if abs(cands[q].freq_hz / cands[j].freq_hz - 1) <= span
                and ssi.mac(cands[q].shape, cands[j].shape) >= mac_twin]
        if twin:
            rejected.append({"frequency_hz": cands[j].freq_hz, "reason": f"split pole of {cands[twin[0]].freq_hz:.4g} Hz"})
        else:
            keep.append(j)
    order = sorted(keep)
    return [cands[j] for j in order], np.array([claimed[j] for j in order])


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
    """Uncertainty of the whole-record modes from their spread across windows.

    Each whole-record mode is matched in every window (within ``tol_freq``, MAC ≥
    ``mac_min``); the standard deviation of the matched window frequencies,
    divided by √(record / window) (the number of independent windows), is a
    data-driven standard error of the whole-record frequency; the reported
    ``frequency_cov`` is the larger of it and the model-based value.
    """
    n_indep = max(1.0, result.duration_s / window_s)
    for md in result.modes:
        f = []
        for w in windows:
            best = [x for x in w.modes if abs(x.frequency_hz / md.frequency_hz - 1) <= tol_freq
                    and ssi.mac(x.shape, md.shape) >= mac_min]
            if best:
                f.append(min(best, key=lambda x: abs(x.frequency_hz - md.frequency_hz)).frequency_hz)
        if len(f) >= 2:
            md.window_std_hz = float(np.std(f, ddof=1))
            md.frequency_cov = max(md.frequency_cov, md.window_std_hz / md.frequency_hz / math.sqrt(n_indep))


def window_summary(res: ModalResult) -> dict:
    """A compact per-window record for modal.json ``windows``."""
    return {"t_start_s": res.t_start_s, "t_end_s": res.t_end_s, "excitation": res.excitation, "alarm": res.alarm,
            "modes": [{"frequency_hz": md.frequency_hz, "damping_ratio": md.damping_ratio, "track_id": md.track_id,
                       "frequency_cov": md.frequency_cov, "snr_db": md.snr_db} for md in res.modes]}


@dataclass
class RecordIdentification:
    """Whole-record modes with the sliding-window history behind their uncertainty."""

    result: ModalResult  # windows summarised in result.windows
    n_failed_windows: int
    window_errors: list[str]


def identify_record(t_s, Y, channel_names: list[str], params: ModalParams | None = None, window_s: float = 0.0,
                    hop_s: float = 0.0, baseline: ModalResult | None = None) -> RecordIdentification:
    """:func:`identify` on the whole record and, with ``window_s``, on every window (hop ``hop_s``).

    The windows are those the live ``modal_identifier`` node would analyse over
    the same samples; their frequency spread sets each whole-record mode's
    data-driven uncertainty (:func:`attach_window_spread`).
    """
    result = identify(t_s, Y, channel_names, params, baseline)
    if not window_s:
        return RecordIdentification(result, 0, [])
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


SETTINGS = (
    Setting("window_s", 30.0, "analysis window (s)", 2.0, 3600.0),
    Setting("hop_s", 1.0, "time between windows (s of stamp time)", 0.05, 3600.0),
    Setting("freq_min_hz", 0.2, "lowest frequency of interest", 0.001, 1000.0),
    Setting("freq_max_hz", 0.0, "highest frequency of interest (0 = 0.95 x Nyquist)", 0.0, 1000.0),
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

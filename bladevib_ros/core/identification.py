"""The steps of modal identification on a uniform grid (called by core/modal.py ``identify``).

Bands (core/bands.py) → SSI-cov per band (core/ssi.py) → pole clustering
(core/clustering.py) → free-decay fit (core/decay.py) or, for a random
response, FDD peaks claimed by SSI modes and a Whittle refinement
(core/spectral.py) → SNR, exclusion, alias tests, flags and uncertainty.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from bladevib_ros.core import bands, clustering, decay, spectral, ssi, transient
from bladevib_ros.core.modal_types import ModalInputError, ModalParams, ModalResult, Mode
from bladevib_ros.core.resample import to_uniform

HARMONIC_MAX_ORDER = 4  # a mode is checked against 2..4 × each lower mode's frequency
WEAK_MARGIN_DB = 6.0  # a mode detected less than this above the SNR threshold is flagged weak
FDD_ONLY_PROMINENCE_DB = 10.0  # ... and its peak a bell of its own, not a ripple on another mode's skirt
WHITTLE_SLOPE_LRT = 6.63  # likelihood-ratio statistic for the spectral slope γ (χ²₁, 1 % level)
CLOSE_MODE_SPAN = 0.25  # relative distance within which a weaker mode can hide under a stronger one's s1
FDD_ONLY_MAC_MAX = 0.8  # an FDD-only candidate's shape must differ from every other mode's (MAC below this)
LOCAL_BAND_RATIO = 1.6  # more modes than channels: a mode again by SSI-cov in [f/1.6, 1.6 f] (_local_band)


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
    # e^{-2πi(f+o)t} = e^{-2πi o t} e^{-2πi f t}: the offsets' phasors (times q) once for every candidate
    shifted = np.exp(-2j * np.pi * np.outer(np.linspace(-hw, hw, 9), t)) * q

    def band_power(f):
        return float(np.sum(np.abs(shifted @ np.exp(-2j * np.pi * f * t)) ** 2))

    p0 = band_power(freq_hz)
    power = {c: band_power(c) for c in candidates}
    return sorted((c for c in candidates if power[c] > p0), key=lambda c: -power[c])


def _band_candidates(uni, plan: bands.BandPlan, p: ModalParams, spec: spectral.Spectrum, result: ModalResult):
    """SSI-cov modes of every band with the band's spectrum (``spec``, that of the whole record, for a
    band at the full rate without filter): [(SsiMode, band index)], [Spectrum]."""
    m = uni.Y.shape[1]
    cands, specs, skipped = [], [], 0
    for b, band in enumerate(plan.bands):
        Yb = bands.band_signals(uni.Y, uni.fs_hz, band)
        nb = Yb.shape[0]
        specs.append(spec if Yb is uni.Y else spectral.welch_csd(Yb, band.fs_hz, max(32, nb // p.welch_segments)))
        i = min(ssi.auto_block_rows(band.fs_hz, band.f_lo_hz, m, p.ssi), max(2, (nb + 2) // 4))
        # Cells bridged across a dropped frame stay in: leaving them out of the correlations
        # (they could be skipped) weights a non-stationary free decay unevenly across lags and
        # breaks the exact T = OΓ structure, which costs more than the spline's error.
        poles, n_skip = ssi.poles_by_order(Yb, band.fs_hz, i, p.ssi)
        skipped += n_skip
        ssi.stabilise(poles, p.ssi, nb / band.fs_hz)
        modes, rejected = clustering.cluster_modes(poles, band.f_lo_hz, band.f_hi_hz, p.ssi)
        result.rejected += rejected
        cands += [(sm, b) for sm in modes]
    if skipped:
        result.warnings.append(f"SSI: {skipped} model orders skipped (singular, or beyond the numerical rank of the data)")
    return cands, specs


@dataclass
class _Estimates:
    """The candidate modes of one method, entry k of each field for mode k."""

    kept: list[ssi.SsiMode]  # the SSI (or FDD) candidate behind each
    freq: np.ndarray
    zeta: np.ndarray
    shapes: np.ndarray  # [K, m] complex
    f_std: np.ndarray  # Hz
    z_std: np.ndarray
    snr: np.ndarray  # dB, the detection statistic of the method
    energy_snr: np.ndarray  # dB (free decay), else NaN
    methods: list[str]

    def select(self, ok: np.ndarray) -> _Estimates:
        ok = np.asarray(ok, bool)
        return _Estimates([c for c, o in zip(self.kept, ok) if o], self.freq[ok], self.zeta[ok], self.shapes[ok],
                          self.f_std[ok], self.z_std[ok], self.snr[ok], self.energy_snr[ok],
                          [x for x, o in zip(self.methods, ok) if o])


def identify_uniform(t: np.ndarray, Y: np.ndarray, uni, channel_names: list[str], p: ModalParams) -> ModalResult:
    """:func:`identify` on usable channels, stamps from 0."""
    fs, n, m = uni.fs_hz, uni.Y.shape[0], Y.shape[1]
    nperseg = max(32, n // p.welch_segments)
    spec = spectral.welch_csd(uni.Y, fs, nperseg)
    try:
        plan = bands.plan_bands(fs, n, p.freq_min_hz or None, p.freq_max_hz, ssi.max_block_rows(m, p.ssi))
    except bands.BandError as exc:
        raise ModalInputError(str(exc)) from None
    result = ModalResult(channel_names, [], float(t[0]), float(t[-1]), uni.report, "none", warnings=list(plan.warnings),
                         params={"freq_min_hz": plan.freq_min_hz, "freq_max_hz": plan.freq_max_hz,
                                 "bands": [asdict(b) for b in plan.bands], "exclude_hz": list(p.exclude_hz),
                                 "snr_min_db": p.snr_min_db, "alarm_shift_pct": p.alarm_shift_pct,
                                 "min_cycles": bands.MIN_CYCLES})
    cands, specs = _band_candidates(uni, plan, p, spec, result)
    cands = _merge_bands(cands, p, result.rejected)
    if not cands:
        return result
    est, decaying = _free_decay(t, Y, [sm for sm, _ in cands], spec, nperseg, fs, p, result)
    if est is None:
        est = _claimed(cands, specs, plan, p, m, result.rejected)
    snr_min = p.decay_snr_min_db if est.methods and est.methods[0] == "decay-fit" else p.snr_min_db
    est = _screen(est, snr_min, spec.freq_hz[1] / 2, p, result.rejected)
    if est.kept and est.methods[0] != "decay-fit":
        est = _refine_ambient(est, uni, p, result.rejected)
    if not est.kept:
        return result
    # "mixed": a decaying response the free-decay model does not fully explain (ambient forcing on
    # top of it, an impact inside the record); SSI-cov's values stand, as for a random response.
    result.excitation = "free_decay" if est.methods[0] == "decay-fit" else "mixed" if decaying else "ambient"
    result.modes = _modes(est, t, Y, spec, uni.report.jitter_rms_s, fs, p, snr_min)
    result.modes += _leading(uni, plan, result.modes, p, snr_min, result.rejected)
    result.modes.sort(key=lambda md: md.frequency_hz)
    _flag_harmonics(result.modes)
    return result


def _flag_harmonics(modes: list[Mode]) -> None:
    """Flag ``harmonic`` a mode at k × a lower mode's frequency (k = 2, 3, ...) within three combined
    standard deviations, k = 2..:data:`HARMONIC_MAX_ORDER`: a drive's harmonic (a compressor's
    2 × 33.9 Hz) looks like a light mode. A structure's modes can fall there too, so it is a
    flag, not a rejection; higher k would flag by chance (the tolerance grows with k: every
    mode of the beam at 15 kHz was within 3σ of some k × its 59 Hz suspension pole)."""
    for md in modes:
        for low in modes:
            k = round(md.frequency_hz / low.frequency_hz)
            if low is md or not 2 <= k <= HARMONIC_MAX_ORDER:
                continue
            tol = 3 * math.hypot(md.frequency_std_hz, k * low.frequency_std_hz)
            if abs(md.frequency_hz - k * low.frequency_hz) <= tol:
                md.flags.append("harmonic")
                break


def _free_decay(t, Y, kept: list[ssi.SsiMode], spec: spectral.Spectrum, nperseg: int, fs: float, p: ModalParams,
                result: ModalResult) -> tuple[_Estimates | None, bool]:
    """The free-decay fit's estimates, or None for a response it does not explain; and whether the
    starting poles already explained most of the peaks (a decaying response).

    The starting poles must already remove most of the resonance peaks (an ambient response
    keeps them), and the converged fit must leave ~white noise. Poles the fit cannot support
    (damping <= 0, moved > 5 %, not significant) are dropped and the rest refitted. Excluded
    (non-structural) frequencies stay in: the fit must still explain a rotor harmonic."""
    freq = np.array([sm.freq_hz for sm in kept])
    zeta = np.array([sm.damping for sm in kept])
    data_db = _peaks_left_db(spec, freq, zeta)

    def residual_db(R: np.ndarray, sel: np.ndarray) -> float:
        ru = to_uniform(t, R, fs_hz=fs, max_gap_periods=p.max_gap_periods, cubic=False)
        return _peaks_left_db(spectral.welch_csd(ru.Y, fs, nperseg), freq[sel], zeta[sel])

    every = np.arange(len(kept))
    fit = _try_decay(t, Y, freq, zeta, result, gate=lambda R: data_db - residual_db(R, every) >= p.decay_start_drop_db)
    sel = every
    decaying = fit is not None
    rejects: list[dict] = []
    while fit is not None and sel.size:
        bad = ((fit.damping <= 0) | (np.abs(fit.freq_hz - freq[sel]) > 0.05 * freq[sel])
               | ~(fit.detect_snr_db >= p.decay_snr_min_db))
        if not bad.any():
            break
        rejects += [{"frequency_hz": float(freq[j]), "reason": f"free-decay fit: not significant "
                     f"(SNR {fit.detect_snr_db[q]:.1f} dB, damping {fit.damping[q]:.3g})"}
                    for q, j in enumerate(sel) if bad[q]]
        sel = sel[~bad]
        fit = _try_decay(t, Y, freq[sel], zeta[sel], result) if sel.size else None
    if fit is None or not fit.converged or residual_db(fit.residual, sel) > p.decay_peak_max_db:
        return None, decaying
    result.rejected += rejects
    return _Estimates([kept[j] for j in sel], fit.freq_hz, fit.damping, fit.shapes, fit.freq_std_hz, fit.damping_std,
                      fit.detect_snr_db, fit.snr_db, ["decay-fit"] * sel.size), decaying


def _claimed(cands: list, specs: list[spectral.Spectrum], plan: bands.BandPlan, p: ModalParams, m: int,
             rejected: list[dict]) -> _Estimates:
    """A random response: per band, the SSI modes that claim an FDD peak (and strong FDD-only peaks)."""
    kept, snrs = [], []
    for b, band in enumerate(plan.bands):
        got, s = _claim_fdd_peaks([sm for sm, cb in cands if cb == b], specs[b], p, band.f_lo_hz, band.f_hi_hz, rejected)
        kept += got
        snrs += list(s)
    order = np.argsort([sm.freq_hz for sm in kept]).astype(int)
    kept = [kept[j] for j in order]
    return _Estimates(kept, np.array([sm.freq_hz for sm in kept]), np.array([sm.damping for sm in kept]),
                      np.array([sm.shape for sm in kept]).reshape(len(kept), m),
                      np.array([sm.freq_spread_hz for sm in kept]), np.array([sm.damping_spread for sm in kept]),
                      np.array(snrs, float)[order], np.full(len(kept), np.nan),
                      ["fdd" if sm.n_poles == 0 else "ssi-cov" for sm in kept])


def _screen(est: _Estimates, snr_min: float, tol_min_hz: float, p: ModalParams, rejected: list[dict]) -> _Estimates:
    """Leave out modes under the SNR threshold and at a given non-structural frequency, with the reason."""
    ok = est.snr >= snr_min
    for k in np.flatnonzero(~ok):
        rejected.append({"frequency_hz": float(est.freq[k]), "reason": f"SNR {est.snr[k]:.1f} dB < {snr_min:g} dB"})
    tol = np.maximum(p.exclude_tol_pct / 100 * est.freq, tol_min_hz)
    for k in np.flatnonzero(ok):
        near = [x for x in p.exclude_hz if abs(x - est.freq[k]) <= tol[k]]
        if near:
            ok[k] = False
            rejected.append({"frequency_hz": float(est.freq[k]), "reason": f"excluded non-structural frequency {near[0]:g} Hz"})
    return est.select(ok)


def _refine_ambient(est: _Estimates, uni, p: ModalParams, rejected: list[dict]) -> _Estimates:
    """Whittle refinement of a random response's modes (with more modes than channels, the
    band-limited SSI-cov of :func:`_local_band` instead); an FDD-only peak neither settles is
    left out (a bin-wide FDD estimate is not a result)."""
    if 2 <= uni.Y.shape[1] < est.freq.size:
        refined, label = _local_band(est, uni, p), "+band"
    else:
        refined, label = _whittle_refine(uni.Y, uni.fs_hz, est.freq, est.zeta, est.shapes, p), "+whittle"
    est.methods = [mt + (label if r else "") for mt, r in zip(est.methods, refined)]
    ok = np.array([sm.n_poles > 0 or r for sm, r in zip(est.kept, refined)], bool)
    for k in np.flatnonzero(~ok):
        rejected.append({"frequency_hz": float(est.freq[k]),
                         "reason": "FDD peak without stable SSI poles: the Whittle fit did not settle"})
    return est.select(ok)


def _modes(est: _Estimates, t, Y, spec: spectral.Spectrum, jitter_rms_s: float, fs: float, p: ModalParams,
           snr_min: float) -> list[Mode]:
    """The reported modes: real shapes, uncertainty (never below Au's floor for a random response),
    alias tests, flags."""
    duration = float(t[-1] - t[0])
    _, u1 = spectral.fdd(spec)
    out = []
    for k, sm in enumerate(est.kept):
        f, z = est.freq[k], est.zeta[k]
        shape = real_shape(est.shapes[k])
        au_f, au_z = au_cov(f, z, duration)
        if est.methods[k] == "decay-fit":
            f_cov, z_cov = est.f_std[k] / f, est.z_std[k] / max(z, 1e-12)
        else:
            f_cov, z_cov = max(au_f, est.f_std[k] / f), max(au_z, est.z_std[k] / max(z, 1e-12))
        kb = int(np.argmin(np.abs(spec.freq_hz - f)))
        cands_hz = alias_candidates(f, fs, fs + f)
        alias = f > p.alias_guard * fs / 2
        stronger = []
        if 2 * np.pi * jitter_rms_s * (fs - f) >= 0.3:
            q = np.where(np.isfinite(Y).any(axis=1), np.nansum(Y * shape, axis=1), np.nan)  # modal coordinate
            stronger = _alias_test(t, q, f, z, cands_hz)
        md = Mode(float(f), float(z), shape, float(est.snr[k]), sm.n_poles, float(f_cov), float(z_cov),
                  au_f, au_z, est.methods[k], ssi.mac(u1[kb], shape), energy_snr_db=float(est.energy_snr[k]),
                  possible_alias=bool(alias or stronger),
                  alias_candidates_hz=[float(c) for c in (stronger or (cands_hz[:2] if alias else []))],
                  frequency_std_hz=float(f_cov * f), damping_std=float(z_cov * z))
        md.flags = mode_flags(md, fs, duration, Y.shape[1], snr_min)
        out.append(md)
    return out


def _leading(uni, plan: bands.BandPlan, modes: list[Mode], p: ModalParams, snr_min: float,
             rejected: list[dict]) -> list[Mode]:
    """Modes of an impact record that only its leading quarter shows (core/transient.py), flagged
    ``leading_window`` and ``weak``: frequency, damping and shape from SSI-cov on that window,
    uncertainty at least Au's for its length; none at a given non-structural frequency."""
    out = []
    for lm in transient.leading_modes(uni.Y, uni.fs_hz, plan.freq_min_hz, plan.freq_max_hz,
                                      [(md.frequency_hz, md.shape) for md in modes], p.ssi):
        sm = lm.mode
        near = [x for x in p.exclude_hz if abs(x - sm.freq_hz) <= p.exclude_tol_pct / 100 * sm.freq_hz]
        if near:
            rejected.append({"frequency_hz": sm.freq_hz, "reason": f"excluded non-structural frequency {near[0]:g} Hz"})
            continue
        au_f, au_z = au_cov(sm.freq_hz, sm.damping, lm.window_s)
        f_cov = max(au_f, sm.freq_spread_hz / sm.freq_hz)
        z_cov = max(au_z, sm.damping_spread / max(sm.damping, 1e-12))
        md = Mode(sm.freq_hz, sm.damping, real_shape(sm.shape), lm.snr_db, sm.n_poles, f_cov, z_cov, au_f, au_z,
                  "ssi-cov-leading", float("nan"), frequency_std_hz=f_cov * sm.freq_hz, damping_std=z_cov * sm.damping,
                  false_alarm=lm.false_alarm)
        md.flags = mode_flags(md, uni.fs_hz, lm.window_s, uni.Y.shape[1], snr_min)
        md.flags += [f for f in ("weak", "leading_window") if f not in md.flags]
        out.append(md)
    return out


def _try_decay(t, Y, freq, zeta, result: ModalResult, gate=None) -> decay.DecayFit | None:
    """:func:`decay.fit_decay`, or None with a warning when its basis is singular (two starting
    poles at one frequency): the record is then treated as a random response."""
    try:
        return decay.fit_decay(t, Y, freq, zeta, gate=gate)
    except np.linalg.LinAlgError:
        result.warnings.append("free-decay fit singular (coincident poles): treated as a random response")
        return None


def mode_flags(md: Mode, fs_hz: float, duration_s: float, n_channels: int, snr_min_db: float) -> list[str]:
    """What could make a mode mislead (interfaces §2): ``near_nyquist`` (above 0.4 × fs: may be an
    alias of fs − f), ``possible_alias`` (the jittered stamps point to content above Nyquist),
    ``few_cycles`` (under :data:`bands.FEW_CYCLES` cycles in the record), ``weak`` (SNR within
    :data:`WEAK_MARGIN_DB` of the detection threshold), ``single_channel`` (no shape check possible),
    ``fdd_only`` (a spectral peak no stable SSI pole confirms: frequency and damping from a Whittle fit);
    ``harmonic`` is added by :func:`_flag_harmonics`, ``leading_window`` by :func:`_leading`."""
    flags = []
    if md.frequency_hz > 0.4 * fs_hz:
        flags.append("near_nyquist")
    if md.possible_alias and md.frequency_hz <= 0.4 * fs_hz:
        flags.append("possible_alias")
    if md.frequency_hz * duration_s < bands.FEW_CYCLES:
        flags.append("few_cycles")
    if md.snr_db < snr_min_db + WEAK_MARGIN_DB:
        flags.append("weak")
    if n_channels == 1:
        flags.append("single_channel")
    if md.n_stable_poles == 0:
        flags.append("fdd_only")
    return flags


def _merge_bands(cands: list, p: ModalParams, rejected: list[dict]) -> list:
    """One mode found by two neighbouring bands (near their common edge) is kept once: the estimate
    with more stable poles."""
    cands = sorted(cands, key=lambda c: c[0].freq_hz)
    out: list = []
    for sm, b in cands:
        twin = [k for k, (o, ob) in enumerate(out) if ob != b and abs(o.freq_hz / sm.freq_hz - 1) <= 2 * p.ssi.cluster_tol_freq
                and ssi.mac(o.shape, sm.shape) >= clustering.MAC_CLUSTER]
        if not twin:
            out.append((sm, b))
            continue
        k = twin[0]
        weaker, stronger = sorted([out[k], (sm, b)], key=lambda c: c[0].n_poles)
        rejected.append({"frequency_hz": weaker[0].freq_hz, "reason": f"also found in a neighbouring band at "
                         f"{stronger[0].freq_hz:.5g} Hz"})
        out[k] = stronger
    return out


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
                    p: ModalParams) -> np.ndarray:
    """Ambient: refine each mode by a Whittle (Bayesian-FFT-like) fit of its modal coordinate.

    Mode k's coordinate comes from the modal filter ``q = Y pinv(Φ)ᵀ`` over every mode, an exact
    separation only when the modes are no more than the channels: with more (and two or more
    channels) the filter mixes them, which biases the fit, and SSI-cov's values stand (the
    close-mode frame of docs/bench/modal.md). One channel has no filter (q = y). A fit that leaves the starting frequency
    by more than 2ζf is not trusted and the start stays. The spectral slope γ of
    :func:`spectral.whittle_sdof` (acceleration channels, coloured forcing) is fitted only
    when the likelihood-ratio test says the data need it (2 Δ ln L > :data:`WHITTLE_SLOPE_LRT`):
    a free γ trades off against the frequency and costs variance where γ = 0 holds. Updates ``freq`` and ``zeta`` in
    place; returns which modes were refined.
    """
    refined = np.zeros(freq.size, bool)
    if not p.whittle or 2 <= Yu.shape[1] < freq.size:
        return refined
    Phi = np.array([real_shape(s) for s in shapes])  # [K, m]
    Z = np.where(np.isfinite(Yu), Yu - np.nanmean(Yu, axis=0), 0.0)
    T = Yu.shape[0] / fs_hz
    for k in range(freq.size):
        if 2 * zeta[k] * freq[k] * T < p.whittle_min_bins:
            continue  # peak narrower than the FFT resolution: the periodogram cannot resolve it
        near = np.argsort(np.abs(freq - freq[k]), kind="stable")[:Phi.shape[1]]
        q = Z @ np.linalg.pinv(Phi[near])[:, 0]  # near[0] is k itself (every mode, or one channel: q = y)
        w = spectral.whittle_sdof(q, fs_hz, freq[k], zeta[k])
        tilted = spectral.whittle_sdof(q, fs_hz, freq[k], zeta[k], slope=True, start=w)
        if tilted.success and 2 * (w.nll - tilted.nll) > WHITTLE_SLOPE_LRT:
            w = tilted
        if w.success and abs(w.freq_hz - freq[k]) <= 2 * zeta[k] * freq[k]:
            freq[k], zeta[k], refined[k] = w.freq_hz, w.damping, True
    return refined


def _local_band(est: _Estimates, uni, p: ModalParams) -> np.ndarray:
    """More modes than channels: each SSI-cov mode with a mode below its band identified again in
    that band, its frequency the mean of both estimates. Returns which modes were refined
    (``est.freq`` updated in place).

    The band ``[f/ρ, ρ f]`` (ρ = :data:`LOCAL_BAND_RATIO`) is high-passed at half its lower edge and
    decimated as core/bands.py does; the mode found there within ``max(2ζf, 2 %)`` with the same
    shape (MAC ≥ 0.9) is the band's estimate. With more modes than channels the whole-range model
    carries the lower modes' correlation errors (long, slowly decaying lags) into the higher ones
    (a mode identified alone, or with its neighbours only, is far nearer its truth than with all
    the modes); the band's estimate is free of them but has its filters' edges, so
    the errors are partly independent and their mean scatters less than either (docs/bench/modal.md,
    the close-mode frame). A mode with none below its band keeps the whole range's estimate.
    Damping and shapes stay the whole range's (the band's filters widen the damping's scatter)."""
    fs, m = uni.fs_hz, uni.Y.shape[1]
    refined = np.zeros(est.freq.size, bool)
    for k, sm in enumerate(est.kept):
        f0 = est.freq[k]
        if sm.n_poles == 0 or not np.any(est.freq < f0 / LOCAL_BAND_RATIO):
            continue  # an FDD-only peak (no SSI estimate to average with), or no lower mode to leave out
        hi = min(LOCAL_BAND_RATIO * f0, 0.95 * fs / 2)
        q = max(1, int(bands.BAND_TOP_FRACTION * fs / hi))
        band = bands.Band(f0 / LOCAL_BAND_RATIO, hi, q, fs / q, 0.5 * f0 / LOCAL_BAND_RATIO)
        Yb = bands.band_signals(uni.Y, fs, band)
        i = min(ssi.auto_block_rows(band.fs_hz, band.f_lo_hz, m, p.ssi), max(2, (Yb.shape[0] + 2) // 4))
        poles, _ = ssi.poles_by_order(Yb, band.fs_hz, i, p.ssi)
        ssi.stabilise(poles, p.ssi, Yb.shape[0] / band.fs_hz)
        modes, _ = clustering.cluster_modes(poles, band.f_lo_hz, band.f_hi_hz, p.ssi)
        tol = max(2 * est.zeta[k] * f0, 0.02 * f0)
        near = [b for b in modes if abs(b.freq_hz - f0) <= tol and ssi.mac(b.shape, est.shapes[k]) >= clustering.MAC_CLUSTER]
        if near:
            best = max(near, key=lambda b: (b.n_poles, -abs(b.freq_hz - f0)))
            est.freq[k], refined[k] = 0.5 * (f0 + best.freq_hz), True
    return refined


def _claim_fdd_peaks(cands: list[ssi.SsiMode], spec: spectral.Spectrum, p: ModalParams, f_lo: float, f_hi: float,
                     rejected: list[dict]) -> tuple[list[ssi.SsiMode], np.ndarray]:
    """Ambient response: FDD detects, SSI refines. Each FDD peak with SNR ≥ ``snr_min_db`` is
    claimed by the SSI mode within ``max(2 bins, 2ζf)`` holding the most stable poles; with
    ≥ 3 channels an SSI mode of a shape of its own within :data:`CLOSE_MODE_SPAN` of an s1
    mode is also claimed by a peak of the PSD seen through that shape
    (:func:`spectral.shape_peak_snr`: a close mode under the stronger one's s1). SSI modes without a peak (split or noise poles) are rejected."""
    peaks = spectral.fdd_peaks(spec, f_lo, f_hi, p.snr_min_db) if spec.n_segments else []
    df_bin = spec.freq_hz[1] - spec.freq_hz[0] if spec.freq_hz.size > 1 else np.inf
    claimed: dict[int, float] = {}
    unclaimed = []
    m = cands[0].shape.size if cands else 0
    for pk in peaks:
        near = [j for j, sm in enumerate(cands)
                if abs(sm.freq_hz - pk.freq_hz) <= max(2 * df_bin, 2 * sm.damping * sm.freq_hz)]
        if near:
            j = max(near, key=lambda j: (cands[j].n_poles, -abs(cands[j].freq_hz - pk.freq_hz)))
            claimed[j] = max(claimed.get(j, -np.inf), pk.snr_db)
        else:
            unclaimed.append(pk)
    by_s1 = [cands[j] for j in claimed]
    for j, sm in enumerate(cands):
        if j in claimed:
            continue
        # A close mode (within CLOSE_MODE_SPAN of an s1 mode) hidden under the stronger one's s1
        # shows through its own shape, which must differ from the s1 modes' (a skirt ripple
        # keeps their shape). Far from any s1 mode, a peak is not hidden: no s1 peak, no mode.
        snr = spectral.shape_peak_snr(spec, sm.shape, sm.freq_hz, max(2 * df_bin, 2 * sm.damping * sm.freq_hz))
        own = all(ssi.mac(o.shape, sm.shape) < FDD_ONLY_MAC_MAX for o in by_s1)
        hidden = any(abs(o.freq_hz / sm.freq_hz - 1) <= CLOSE_MODE_SPAN for o in by_s1)
        if m >= 3 and own and hidden and snr >= p.snr_min_db:
            claimed[j] = snr
        else:
            rejected.append({"frequency_hz": sm.freq_hz, "reason": f"no FDD peak with SNR >= {p.snr_min_db:g} dB "
                             "(s1 nor through its shape)"})
    # One physical mode can leave two SSI clusters (pole splitting, a noise ripple on a broad
    # peak): same shape, nearby frequency; keep the stronger one. Distinct modes have
    # (mass-)orthogonal shapes, so with >= 3 channels a MAC >= 0.95 within 25 % is one mode;
    # with fewer channels every MAC is high and only 10 % apart counts.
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
    out = [(cands[j], claimed[j]) for j in keep]
    for sm, snr in _fdd_only(unclaimed, spec, p, rejected):
        # Near a dominant mode s1 keeps that mode's shape far out on its skirt, where the local
        # floor is low: a peak there is a ripple of that mode, not another one (measured: 14
        # such in 80 synthetic 120 s records). A new mode must have a shape of its own.
        same = [o for o, _ in out if ssi.mac(o.shape, sm.shape) >= FDD_ONLY_MAC_MAX]
        if same:
            rejected.append({"frequency_hz": sm.freq_hz, "reason": f"FDD peak without stable SSI poles, with the shape "
                             f"of {same[0].freq_hz:.4g} Hz (on its skirt)"})
        else:
            out.append((sm, snr))
    out.sort(key=lambda c: c[0].freq_hz)
    return [sm for sm, _ in out], np.array([snr for _, snr in out], float)


def _fdd_only(peaks: list[spectral.FddPeak], spec: spectral.Spectrum, p: ModalParams,
              rejected: list[dict]) -> list[tuple[ssi.SsiMode, float]]:
    """FDD peaks no stable SSI pole claims, kept as candidates (``n_poles`` 0, flagged ``fdd_only``)
    with ≥ 3 channels, when strong (SNR ≥ ``fdd_only_snr_db``), prominent (a bell of its own,
    :data:`FDD_ONLY_PROMINENCE_DB` over the higher of its valleys) and coherent: the first singular
    vector keeps its shape (MAC ≥ 0.9) over the neighbouring bins, as across a mode's bell and not
    across noise. Damping starts from the half-power width of s1; the Whittle fit decides."""
    out = []
    if not peaks or spec.G.shape[1] < 3:
        return out  # with one or two channels every shape looks alike: no check that it is a mode of its own
    s1, u1 = spectral.fdd(spec)
    f = spec.freq_hz
    for pk in peaks:
        k = int(np.argmin(np.abs(f - pk.freq_hz)))
        side = [q for q in (k - 1, k + 1) if 0 <= q < f.size]
        coherent = min(ssi.mac(u1[q], u1[k]) for q in side) >= 0.9
        prominence = pk.prominence_db
        if pk.snr_db < p.fdd_only_snr_db or not coherent or prominence < FDD_ONLY_PROMINENCE_DB:
            rejected.append({"frequency_hz": pk.freq_hz, "reason": f"FDD peak (SNR {pk.snr_db:.1f} dB, prominence "
                             f"{prominence:.1f} dB) without stable SSI poles"
                             + ("" if coherent else ", shape not coherent across the peak")})
            continue
        lo, hi = k, k
        while lo > 0 and s1[lo] > s1[k] / 2:
            lo -= 1
        while hi < f.size - 1 and s1[hi] > s1[k] / 2:
            hi += 1
        zeta0 = float(np.clip((f[hi] - f[lo]) / (4 * f[k]), 1e-3, 0.1))  # half-power width ≈ 2ζf, here 2 × that
        out.append((ssi.SsiMode(float(f[k]), zeta0, u1[k], 0, 0.0, 0.0), pk.snr_db))
    return out

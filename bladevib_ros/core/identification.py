"""The steps of modal identification on a uniform grid (called by core/modal.py ``identify``).

Bands (core/bands.py) → SSI-cov per band (core/ssi.py) → pole clustering
(core/clustering.py) → free-decay fit (core/decay.py) or, for a random
response, FDD peaks claimed by SSI modes and a Whittle refinement
(core/spectral.py) → SNR, exclusion, alias tests, flags and uncertainty.
"""
from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np

from bladevib_ros.core import bands, clustering, decay, spectral, ssi
from bladevib_ros.core.modal_types import ModalInputError, ModalParams, ModalResult, Mode
from bladevib_ros.core.resample import to_uniform

WEAK_MARGIN_DB = 6.0  # a mode detected less than this above the SNR threshold is flagged weak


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


def identify_uniform(t: np.ndarray, Y: np.ndarray, uni, channel_names: list[str], p: ModalParams) -> ModalResult:
    """:func:`identify` on usable channels, stamps from 0."""
    fs, n, m = uni.fs_hz, uni.Y.shape[0], Y.shape[1]
    duration = float(t[-1] - t[0])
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
    kept = [sm for sm, _ in cands]
    s1, u1 = spectral.fdd(spec)
    # Excluded (non-structural) frequencies stay in the model until the end: a free-decay
    # fit must still explain the rotor harmonic, it is only not reported as a mode.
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
    sel = all_
    fit = _try_decay(t, Y, freq, zeta, result, gate=lambda R: data_db - residual_db(R, all_) >= p.decay_start_drop_db)
    decaying = fit is not None  # the starting poles already explain most of the peaks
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
        fit = _try_decay(t, Y, freq[sel], zeta[sel], result) if sel.size else None
    if fit is not None and fit.converged and residual_db(fit.residual, sel) <= p.decay_peak_max_db:
        method = "decay-fit"
        result.rejected += decay_rejects
        kept = [kept[j] for j in sel]
        freq, zeta, shapes = fit.freq_hz, fit.damping, fit.shapes
        f_std, z_std, energy_snr = fit.freq_std_hz, fit.damping_std, fit.snr_db
        snrs = fit.detect_snr_db
    else:
        method = "ssi-cov"
        kept, snrs = [], []
        for b in range(len(plan.bands)):
            band = plan.bands[b]
            got, s = _claim_fdd_peaks([sm for sm, cb in cands if cb == b], specs[b], p, band.f_lo_hz, band.f_hi_hz,
                                      result.rejected)
            kept += got
            snrs += list(s)
        order = np.argsort([sm.freq_hz for sm in kept])
        kept, snrs = [kept[j] for j in order], np.array(snrs)[order] if kept else np.zeros(0)
        freq = np.array([sm.freq_hz for sm in kept])
        zeta = np.array([sm.damping for sm in kept])
        shapes = np.array([sm.shape for sm in kept]).reshape(len(kept), m)
        f_std = np.array([sm.freq_spread_hz for sm in kept])
        z_std = np.array([sm.damping_spread for sm in kept])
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
    methods = [method] * len(kept)
    if method == "ssi-cov":
        refined = _whittle_refine(uni.Y, fs, freq, zeta, shapes, p)
        methods = [("fdd" if sm.n_poles == 0 else "ssi-cov") + ("+whittle" if r else "") for sm, r in zip(kept, refined)]
        ok = np.array([sm.n_poles > 0 or r for sm, r in zip(kept, refined)])  # a bin-wide FDD estimate is not a result
        for k in np.flatnonzero(~ok):
            result.rejected.append({"frequency_hz": float(freq[k]), "reason": "FDD peak without stable SSI poles: "
                                    "the Whittle fit did not settle"})
        kept, methods = [sm for sm, o in zip(kept, ok) if o], [mt for mt, o in zip(methods, ok) if o]
        freq, zeta, shapes, f_std, z_std, snrs = freq[ok], zeta[ok], shapes[ok], f_std[ok], z_std[ok], snrs[ok]
        energy_snr = energy_snr[ok]
        if not kept:
            return result
    # "mixed": a decaying response the free-decay model does not fully explain (ambient forcing on
    # top of it, an impact inside the record); SSI-cov's values stand, as for a random response.
    result.excitation = "free_decay" if method == "decay-fit" else "mixed" if decaying else "ambient"
    for k, sm in enumerate(kept):
        shape = real_shape(shapes[k])
        au_f, au_z = au_cov(freq[k], zeta[k], duration)
        if method == "decay-fit":
            f_cov, z_cov = f_std[k] / freq[k], z_std[k] / max(zeta[k], 1e-12)
        else:
            f_cov, z_cov = max(au_f, f_std[k] / freq[k]), max(au_z, z_std[k] / max(zeta[k], 1e-12))
        kb = int(np.argmin(np.abs(spec.freq_hz - freq[k])))
        cands_hz = alias_candidates(freq[k], fs, fs + freq[k])
        alias = freq[k] > p.alias_guard * fs / 2
        stronger = []
        if 2 * np.pi * uni.report.jitter_rms_s * (fs - freq[k]) >= 0.3:
            q = np.where(np.isfinite(Y).any(axis=1), np.nansum(Y * shape, axis=1), np.nan)  # modal coordinate
            stronger = _alias_test(t, q, freq[k], zeta[k], cands_hz)
        md = Mode(float(freq[k]), float(zeta[k]), shape, float(snrs[k]), sm.n_poles, float(f_cov), float(z_cov),
                  au_f, au_z, methods[k], ssi.mac(u1[kb], shape), energy_snr_db=float(energy_snr[k]),
                  possible_alias=bool(alias or stronger),
                  alias_candidates_hz=[float(c) for c in (stronger or (cands_hz[:2] if alias else []))],
                  frequency_std_hz=float(f_cov * freq[k]), damping_std=float(z_cov * zeta[k]))
        md.flags = mode_flags(md, fs, duration, m, snr_min)
        result.modes.append(md)
    result.modes.sort(key=lambda md: md.frequency_hz)
    return result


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
    ``fdd_only`` (a spectral peak no stable SSI pole confirms: frequency and damping from a Whittle fit)."""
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

    The modal filter ``Q = Y pinv(Φ)ᵀ`` (real shapes) separates the modes; a fit that
    leaves the starting frequency by more than 2ζf is not trusted and the start stays.
    Updates ``freq`` and ``zeta`` in place; returns which modes were refined.
    """
    refined = np.zeros(freq.size, bool)
    if not p.whittle:
        return refined
    Phi = np.array([real_shape(s) for s in shapes])  # [K, m]
    Z = np.where(np.isfinite(Yu), Yu - np.nanmean(Yu, axis=0), 0.0)
    Q = Z @ np.linalg.pinv(Phi)
    T = Yu.shape[0] / fs_hz
    for k in range(freq.size):
        if 2 * zeta[k] * freq[k] * T < p.whittle_min_bins:
            continue  # peak narrower than the FFT resolution: the periodogram cannot resolve it
        w = spectral.whittle_sdof(Q[:, k], fs_hz, freq[k], zeta[k])
        if w.success and abs(w.freq_hz - freq[k]) <= 2 * zeta[k] * freq[k]:
            freq[k], zeta[k], refined[k] = w.freq_hz, w.damping, True
    return refined


def _claim_fdd_peaks(cands: list[ssi.SsiMode], spec: spectral.Spectrum, p: ModalParams, f_lo: float, f_hi: float,
                     rejected: list[dict]) -> tuple[list[ssi.SsiMode], np.ndarray]:
    """Ambient response: FDD detects, SSI refines. Each FDD peak with SNR ≥ ``snr_min_db`` is
    claimed by the SSI mode within ``max(2 bins, 2ζf)`` holding the most stable poles;
    SSI modes without a peak (split or noise poles) are rejected."""
    peaks = spectral.fdd_peaks(spec, f_lo, f_hi, p.snr_min_db) if spec.n_segments else []
    df_bin = spec.freq_hz[1] - spec.freq_hz[0] if spec.freq_hz.size > 1 else np.inf
    claimed: dict[int, float] = {}
    unclaimed = []
    for pk in peaks:
        near = [j for j, sm in enumerate(cands)
                if abs(sm.freq_hz - pk.freq_hz) <= max(2 * df_bin, 2 * sm.damping * sm.freq_hz)]
        if near:
            j = max(near, key=lambda j: (cands[j].n_poles, -abs(cands[j].freq_hz - pk.freq_hz)))
            claimed[j] = max(claimed.get(j, -np.inf), pk.snr_db)
        else:
            unclaimed.append(pk)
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
    out = [(cands[j], claimed[j]) for j in keep]
    for sm, snr in _fdd_only(unclaimed, spec, p, rejected):
        if not any(abs(o.freq_hz / sm.freq_hz - 1) <= span and ssi.mac(o.shape, sm.shape) >= mac_twin for o, _ in out):
            out.append((sm, snr))
    out.sort(key=lambda c: c[0].freq_hz)
    return [sm for sm, _ in out], np.array([snr for _, snr in out], float)


def _fdd_only(peaks: list[spectral.FddPeak], spec: spectral.Spectrum, p: ModalParams,
              rejected: list[dict]) -> list[tuple[ssi.SsiMode, float]]:
    """FDD peaks no stable SSI pole claims, kept as candidates (``n_poles`` 0, flagged ``fdd_only``)
    when strong (SNR ≥ ``fdd_only_snr_db``) and, with ≥ 2 channels, coherent: the first singular
    vector keeps its shape (MAC ≥ 0.9) over the neighbouring bins, as across a mode's bell and not
    across noise. Damping starts from the half-power width of s1; the Whittle fit decides."""
    out = []
    if not peaks:
        return out
    s1, u1 = spectral.fdd(spec)
    f = spec.freq_hz
    for pk in peaks:
        k = int(np.argmin(np.abs(f - pk.freq_hz)))
        side = [q for q in (k - 1, k + 1) if 0 <= q < f.size]
        coherent = u1.shape[1] == 1 or min(ssi.mac(u1[q], u1[k]) for q in side) >= 0.9
        if pk.snr_db < p.fdd_only_snr_db or not coherent:
            rejected.append({"frequency_hz": pk.freq_hz, "reason": f"FDD peak (SNR {pk.snr_db:.1f} dB) without stable "
                             "SSI poles" + ("" if coherent else ", shape not coherent across the peak")})
            continue
        lo, hi = k, k
        while lo > 0 and s1[lo] > s1[k] / 2:
            lo -= 1
        while hi < f.size - 1 and s1[hi] > s1[k] / 2:
            hi += 1
        zeta0 = float(np.clip((f[hi] - f[lo]) / (4 * f[k]), 1e-3, 0.1))  # half-power width ≈ 2ζf, here 2 × that
        out.append((ssi.SsiMode(float(f[k]), zeta0, u1[k], 0, 0.0, 0.0), pk.snr_db))
    return out

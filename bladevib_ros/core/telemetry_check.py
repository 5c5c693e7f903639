"""Is this telemetry the flight the images were taken on, and on their clock?

The camera motion the telemetry predicts (:func:`predicted_drift`) is compared with the
drift of the fixed points the images show (:func:`measured_drift`, px), as velocities,
at every clock offset tau in +- ``max_offset_s`` (:func:`scan_offsets`): the multiple
correlation R(tau) of a least-squares fit, computed by FFT cross-correlations. Telemetry
of another flight explains nothing (R at chance level everywhere) and is refused; a wrong
clock explains the images at the wrong offset and is corrected (:func:`check_telemetry`).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import correlate

from bladevib_ros.core.drift import DriftCompensator, DriftParams, TelemetryBuffer
from bladevib_ros.core.similarity import fit_similarity
from bladevib_ros.core.types import PointsConfig, TelemetrySample, TrackFrame

VELOCITY_S = 0.3  # moving average and difference of the velocities
FIT_HALF_WIDTH_S = 0.1  # local quadratic fit of the telemetry at each grid point
MAX_GAP_FRAMES = 2.5  # a grid point further than this from a frame (in frame periods) has no measurement


@dataclass(frozen=True)
class CheckParams:
    max_offset_s: float = 10.0  # clock offsets searched: +- this
    min_overlap: float = 0.8  # fraction of the image record that telemetry must cover
    # over 13 sessions and 120 foreign logs (docs/bench/telemetry.md has more): aligned logs had R >= 0.87 and
    # contrast >= 3.1, foreign ones R <= 0.71 and contrast <= 1.4
    min_agreement: float = 0.75  # multiple correlation R at the peak ...
    min_contrast: float = 2.0  # ... and its contrast against the best offset further than exclusion_s from it
    exclusion_s: float = 0.5
    min_record_s: float = 4.0  # a shorter record is not checked (too few independent samples)


@dataclass
class TelemetryCheck:
    """The decision on one session's telemetry (``run.json`` ``telemetry``, interfaces §2)."""

    used: bool
    reason: str
    offset_s: float  # applied: telemetry stamps are moved back by this
    overlap_fraction: float  # of the image record covered by telemetry at the applied (or raw) offset
    agreement: float | None  # multiple correlation R of image vs telemetry drift velocity at the peak
    estimated_offset_s: float | None = None  # the peak's offset, applied or not
    contrast: float | None = None  # unexplained variance away from the peak over that at it (check_telemetry)
    warning: str | None = None  # one line for the user when telemetry is refused or its clock corrected

    def apply(self, samples: list[TelemetrySample]) -> list[TelemetrySample]:
        """The samples to fuse: none if refused, else moved by ``offset_s`` (the same objects at 0)."""
        if not self.used:
            return []
        shift_ns = int(round(self.offset_s * 1e9))
        return samples if shift_ns == 0 else [replace(s, stamp_ns=s.stamp_ns - shift_ns) for s in samples]


@dataclass
class OffsetScan:
    """R(tau) and the overlap at every searched offset (:func:`scan_offsets`)."""

    offsets_s: np.ndarray
    agreement: np.ndarray  # NaN where not computable
    overlap: np.ndarray

    def peak(self, params: CheckParams) -> tuple[float, float, float] | None:
        """(offset_s, R, contrast) of the best offset with overlap enough, or None."""
        r = np.where(self.overlap >= params.min_overlap, self.agreement, np.nan)
        if not np.isfinite(r).any():
            return None
        k = int(np.nanargmax(r))
        step = float(self.offsets_s[1] - self.offsets_s[0]) if len(self.offsets_s) > 1 else 0.0
        offset = float(self.offsets_s[k])
        if 0 < k < len(r) - 1 and np.isfinite(r[k - 1:k + 2]).all():
            a, b, c = r[k - 1:k + 2] ** 2
            den = a - 2 * b + c
            if den < 0:
                offset += 0.5 * (a - c) / den * step
        away = np.abs(self.offsets_s - self.offsets_s[k]) > params.exclusion_s
        rest = r[away & np.isfinite(r)]
        unexplained = max(1.0 - float(r[k]) ** 2, 1e-12)
        away_r = float(rest.max()) if len(rest) else 0.0  # nothing searched away from it: as if R were 0 there
        contrast = (1.0 - away_r ** 2) / unexplained
        return float(offset), float(r[k]), contrast


def _velocity(x: np.ndarray, width: int) -> np.ndarray:
    """Moving average over ``width`` samples, differenced over ``width`` (NaN where a window has a NaN)."""
    kernel = np.ones(width) / width
    sm = np.column_stack([np.convolve(x[:, c], kernel, mode="valid") for c in range(x.shape[1])])
    v = np.full_like(x, np.nan)
    d = sm[width:] - sm[:-width]
    v[width:width + len(d)] = d  # half a sample after the span's centre: alike on both sides, no lag between them
    return v


def measured_drift(tracks: list[TrackFrame], points: PointsConfig) -> tuple[np.ndarray, np.ndarray]:
    """Stamps [n] (ns) and the fixed points' drift [n, 2] (px; NaN without a fixed point): the translation
    of the similarity mapping them onto the first frame's, about their centroid there."""
    fixed = np.array([i for i, p in enumerate(points.points) if p.is_fixed], int)
    stamps = np.array([t.stamp_ns for t in tracks], np.int64)
    drift = np.full((len(tracks), 2), np.nan)
    if len(fixed) == 0:
        return stamps, drift
    ref = None
    for k, tr in enumerate(tracks):
        pts = np.column_stack([tr.x, tr.y])[fixed]
        ok = np.asarray(tr.valid, bool)[fixed] & np.isfinite(pts).all(axis=1)
        if ref is None:
            if not ok.all():
                continue
            ref = pts.copy()
            pivot = ref.mean(axis=0)
        if ok.any():
            sim = fit_similarity(pts[ok], ref[ok], pivot=pivot).transform
            drift[k] = sim.tx_px, sim.ty_px
    return stamps, drift


def _buffer(samples: list[TelemetrySample], params: DriftParams) -> TelemetryBuffer:
    """All of ``samples`` in one buffer (the compensator's keeps only its last minute)."""
    span_s = (samples[-1].stamp_ns - samples[0].stamp_ns) / 1e9 if samples else 0.0
    buf = TelemetryBuffer(params.telemetry_timeout_s, keep_s=span_s + 1.0)
    for s in samples:
        buf.add(s)
    return buf


def predicted_drift(samples: list[TelemetrySample], points: PointsConfig, camera, params: DriftParams,
                    grid_ns: np.ndarray, pivot_px: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """The rotation part r [n, 2] (px), the camera translation p [n, 2] (m, None without positions) and
    where telemetry has an attitude [n] (bool), at telemetry stamps ``grid_ns`` (below).

    ::

        r(t) = -pi(K R_rel(t)^T K^-1 c)        the fixed points' centroid c under the camera rotation
        p(t) = R_cam,mid^T (c_mid - c(t))_xy   the camera's translation in its own axes (m)

    with R_rel from the camera attitude exactly as the drift compensator builds it (body,
    gimbal, mount).
    """
    comp = DriftCompensator(points, camera, params, telemetry=_buffer(samples, params))
    fit_ns = int(FIT_HALF_WIDTH_S * 1e9)
    R, ok = comp.camera_attitude(grid_ns, None, half_width_ns=fit_ns)
    if not ok.any():
        return np.zeros((len(grid_ns), 2)), None, ok
    mid = np.flatnonzero(ok)[ok.sum() // 2]
    R_ref = R[mid]
    H = comp.K @ np.transpose(np.einsum("ji,njk->nik", R_ref, R), (0, 2, 1)) @ comp.K_inv
    h = H @ np.append(pivot_px, 1.0)
    rot = -(h[:, :2] / h[:, 2:3])
    if not comp.telemetry.has("position_m"):
        return rot, None, ok
    c, cok = comp.telemetry.at("position_m", grid_ns, None, fit_ns)
    if cok.sum() < 0.5 * ok.sum():  # too few positions to use: the rotation alone
        return rot, None, ok
    c_ref = c[np.flatnonzero(cok)[cok.sum() // 2]]
    tau = (c_ref - np.where(cok[:, None], c, np.nan)) @ R_ref
    return rot, tau[:, :2], ok


def _distance_ns(sorted_ns: np.ndarray, query_ns: np.ndarray) -> np.ndarray:
    """Distance of each query stamp to the nearest of ``sorted_ns``."""
    j = np.searchsorted(sorted_ns, query_ns)
    after = sorted_ns[np.minimum(j, len(sorted_ns) - 1)]
    before = sorted_ns[np.maximum(j - 1, 0)]
    return np.minimum(np.abs(after - query_ns), np.abs(query_ns - before))


def _xcorr(meas: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """sum_i meas[i] pred[i + m] (summed over the columns) for every m with pred[i + m] inside."""
    return sum(correlate(pred[:, c], meas[:, c], mode="valid", method="fft") for c in range(meas.shape[1]))


def scan_offsets(stamps_ns: np.ndarray, drift_px: np.ndarray, samples: list[TelemetrySample],
                 points: PointsConfig, camera, params: DriftParams, max_offset_s: float) -> OffsetScan:
    """R(tau) and overlap for tau in +- ``max_offset_s``.

    Both sides are velocities (0.3 s moving average, differenced over 0.3 s: the slow hover
    wander would flatten the peak, a shorter span leaves the telemetry's noise in) on a
    uniform grid at the frame period. For every tau (whole grid steps) the measured velocity
    m is fitted as m(t) ~ a r'(t + tau) + g p'(t + tau) (a ~ 1, g = -f / Z with the unknown
    depth Z), and::

        R(tau) = sqrt((a S_mr + g S_mp) / S_mm),

    all sums over the grid points where both sides exist. The overlap is the fraction of the
    image grid that has telemetry at that offset.
    """
    dt_ns = int(np.median(np.diff(stamps_ns)))
    n = int((stamps_ns[-1] - stamps_ns[0]) // dt_ns) + 1
    lags = int(max_offset_s * 1e9 // dt_ns)
    grid = stamps_ns[0] + np.arange(n, dtype=np.int64) * dt_ns
    meas = np.column_stack([np.interp(grid, stamps_ns, drift_px[:, c]) for c in range(2)])
    both_valid = np.interp(grid, stamps_ns, np.isfinite(drift_px).all(axis=1).astype(float)) == 1.0
    meas[~both_valid | (_distance_ns(stamps_ns, grid) > MAX_GAP_FRAMES * dt_ns)] = np.nan
    tel_grid = grid[0] - lags * dt_ns + np.arange(n + 2 * lags, dtype=np.int64) * dt_ns
    tel_grid = tel_grid + int(round(params.telemetry_latency_s * 1e9))
    pivot = np.array([[p.x, p.y] for p in points.fixed]).mean(axis=0)
    rot, pos, att_ok = predicted_drift(samples, points, camera, params, tel_grid, pivot)
    width = max(int(round(VELOCITY_S * 1e9 / dt_ns)), 1)
    v_meas = _velocity(meas, width)
    parts = [_velocity(np.where(att_ok[:, None], rot, np.nan), width)]
    if pos is not None:
        parts.append(_velocity(pos, width))
    w_m = np.isfinite(v_meas).all(axis=1)
    w_p = np.logical_and.reduce([np.isfinite(p).all(axis=1) for p in parts])
    m0 = np.where(w_m[:, None], v_meas, 0.0)
    ps = [np.where(w_p[:, None], p, 0.0) for p in parts]
    count = correlate(w_p.astype(float), w_m.astype(float), mode="valid", method="fft")
    s_mm = correlate(w_p.astype(float), np.sum(m0 * m0, axis=1), mode="valid", method="fft")
    s_m = np.stack([_xcorr(m0, p) for p in ps], axis=-1)  # [lag, part]
    gram = np.empty((len(count), len(ps), len(ps)))
    for a in range(len(ps)):
        for b in range(a, len(ps)):
            gram[:, a, b] = gram[:, b, a] = _xcorr(w_m[:, None].astype(float), np.sum(ps[a] * ps[b], axis=1)[:, None])
    r2 = np.full(len(count), np.nan)
    scale = np.einsum("kii->k", gram)
    solvable = (count > 10 * len(ps)) & (s_mm > 0) & (np.linalg.det(gram) > 1e-12 * scale ** len(ps))
    coef = np.linalg.solve(gram[solvable], s_m[solvable][..., None])[..., 0]
    r2[solvable] = np.sum(coef * s_m[solvable], axis=1) / s_mm[solvable]
    # which image grid points have telemetry at all at each lag (the velocity's edges aside)
    has = correlate(att_ok.astype(float), np.ones(n), mode="valid", method="fft") / n
    offsets = (np.arange(-lags, lags + 1) * dt_ns) / 1e9
    return OffsetScan(offsets, np.sqrt(np.clip(r2, 0.0, 1.0)), np.clip(has, 0.0, 1.0))


def _span(stamps_ns) -> str:
    return f"{stamps_ns[0] / 1e9:.1f}-{stamps_ns[-1] / 1e9:.1f} s"


def _raw_overlap(stamps_ns: np.ndarray, samples: list[TelemetrySample], params: DriftParams) -> float:
    """Fraction of the frames with a telemetry sample within ``telemetry_timeout_s`` of their stamp."""
    t = np.array([s.stamp_ns for s in samples], np.int64)
    return float(np.mean(_distance_ns(t, stamps_ns) <= params.telemetry_timeout_s * 1e9))


def _why_unchecked(stamps_ns: np.ndarray, drift_px: np.ndarray, samples: list[TelemetrySample],
                   check: CheckParams) -> str | None:
    """Why the images and the telemetry cannot be compared (None: they can)."""
    record_s = (stamps_ns[-1] - stamps_ns[0]) / 1e9
    if not np.isfinite(drift_px).all(axis=1).any():
        return "no fixed point to compare with"
    if record_s < check.min_record_s:
        return f"record of {record_s:.1f} s too short to compare"
    if all(s.orientation is None and s.gimbal_orientation is None for s in samples):
        return "no attitude to compare with"
    return None


def unused_by(params: DriftParams) -> TelemetryCheck | None:
    """The decision for a drift mode that fuses no telemetry (None: it does)."""
    if params.mode in ("fused", "telemetry"):
        return None
    return TelemetryCheck(False, f"drift mode {params.mode} uses no telemetry", 0.0, 0.0, None)


def check_telemetry(tracks: list[TrackFrame], samples: list[TelemetrySample], points: PointsConfig, camera,
                    params: DriftParams, check: CheckParams = CheckParams()) -> TelemetryCheck:
    """Decide whether ``samples`` (sorted by stamp) may be fused with the frames ``tracks``, and with which
    clock offset (below). Refused telemetry leaves the image-only drift compensation.

    The offset is R's peak (parabolic refinement); it is *clear* when R there is at least
    ``min_agreement`` and its contrast, (1 - R_away^2) / (1 - R^2) with R_away the best more
    than ``exclusion_s`` away (the F ratio of the two fits), is at least ``min_contrast``. An
    offset within the drift compensator's own latency search (``max_latency_s``) is left to it
    and applied as exactly 0, so an aligned log gives the numbers it gives without the check
    (and the live graph, which does not run it).
    """
    if not samples:
        return TelemetryCheck(False, "no telemetry", 0.0, 0.0, None)
    if (unused := unused_by(params)) is not None:
        return unused
    stamps, drift = measured_drift(tracks, points)
    overlap = _raw_overlap(stamps, samples, params)
    tel_stamps = [samples[0].stamp_ns, samples[-1].stamp_ns]
    unchecked = _why_unchecked(stamps, drift, samples, check)
    if unchecked:  # the overlap is all that can be checked
        if overlap < check.min_overlap:
            return _refused(f"no time overlap: telemetry {_span(tel_stamps)} covers {100 * overlap:.0f} % of the "
                            f"images {_span(stamps)}", overlap)
        return TelemetryCheck(True, f"overlap only: {unchecked}", 0.0, overlap, None)
    scan = scan_offsets(stamps, drift, samples, points, camera, params, check.max_offset_s)
    peak = scan.peak(check)
    if peak is None:
        return _refused(f"no time overlap: telemetry {_span(tel_stamps)} covers {100 * overlap:.0f} % of the images "
                        f"{_span(stamps)}, at most {100 * float(scan.overlap.max()):.0f} % within "
                        f"+-{scan.offsets_s[-1]:.1f} s", overlap)
    offset, agreement, contrast = peak
    if agreement < check.min_agreement or contrast < check.min_contrast:
        k0 = int(np.argmin(np.abs(scan.offsets_s)))
        return _refused(f"telemetry does not match the camera motion (agreement {agreement:.2f} at best, contrast "
                        f"{contrast:.1f}, within +-{scan.offsets_s[-1]:.1f} s): another flight?",
                        float(scan.overlap[k0]), agreement, offset, contrast)
    frame_s = float(np.median(np.diff(stamps))) / 1e9
    tolerance_s = params.max_latency_s if params.estimate_latency else 0.5 * frame_s
    if abs(offset) <= tolerance_s:  # the compensator's latency search takes it from here
        return TelemetryCheck(True, "aligned", 0.0, overlap, agreement, offset, contrast)
    k = int(np.argmin(np.abs(scan.offsets_s - offset)))
    return TelemetryCheck(True, "clock offset corrected", offset, float(scan.overlap[k]), agreement, offset, contrast,
                          warning=f"telemetry clock corrected: its stamps are {offset:+.3f} s off the images' "
                                  f"(agreement {agreement:.2f})")


def _refused(reason: str, overlap: float, agreement: float | None = None, offset: float | None = None,
             contrast: float | None = None) -> TelemetryCheck:
    return TelemetryCheck(False, reason, 0.0, overlap, agreement, offset, contrast,
                          warning=f"telemetry not fused: {reason}; drift compensated from the images only")

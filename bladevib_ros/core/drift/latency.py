"""Residual telemetry latency: the fixed points' image motion cross-correlated with the motion that the
telemetry predicts for them, over a sliding window."""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from bladevib_ros.core.drift.params import DriftParams
from bladevib_ros.core.drift.telemetry_buffer import TelemetryBuffer
from bladevib_ros.core.drift.telemetry_fusion import TelemetryFusion
from bladevib_ros.core.similarity import fit_similarity

LATENCY_GRID_NS = 2_000_000  # the search's telemetry prediction is made on this grid ...
LATENCY_FIT_S = 0.1  # ... from local quadratic fits over +- this
LATENCY_AVERAGED = 5  # the applied latency is the median of this many confirmed estimates (one per latency_every_s)


@dataclass
class _LatencyBuf:
    stamps: list = field(default_factory=list)
    fixed_t: list = field(default_factory=list)  # raw fixed-point similarity translation [2]
    appended: int = 0  # frames ever appended (the window drops the oldest)


class LatencyEstimator:
    """Estimates the residual latency and applies it to ``fusion.lookahead.residual_latency_s``."""

    def __init__(self, params: DriftParams, fusion: TelemetryFusion):
        self.params = params
        self.fusion = fusion
        self.latency_corr = float("nan")
        self._lat = _LatencyBuf()
        self._last_latency_ns = None
        self._latency_previous = math.inf  # the last estimate, applied or not
        self._latency_confirmed: deque[float] = deque(maxlen=LATENCY_AVERAGED)
        self.cache: dict[bool, tuple] = {}  # by translation: see cached_fixed_motion
        self.rows: dict[bool, tuple] = {}  # by translation: see estimate
        self.depth = None  # depth_ratio.DepthRatio, from the first frame

    @property
    def telemetry(self) -> TelemetryBuffer:
        return self.fusion.telemetry

    def add_frame(self, stamp: int, pts: np.ndarray, ok: np.ndarray, fixed_idx: np.ndarray) -> None:
        """The frame's raw fixed-point translation into the window; a new estimate when one is due."""
        p = self.params
        ref = self.fusion.ref
        self._lat.stamps.append(stamp)
        raw = fit_similarity(pts[fixed_idx[ok[fixed_idx]]], ref.pts[fixed_idx[ok[fixed_idx]]],
                             pivot=ref.pivot, outlier_px=p.outlier_px).transform
        self._lat.fixed_t.append((raw.tx_px, raw.ty_px))
        self._lat.appended += 1
        while self._lat.stamps[-1] - self._lat.stamps[0] > p.latency_window_s * 1e9:
            self._lat.stamps.pop(0)
            self._lat.fixed_t.pop(0)
        self._maybe_estimate(stamp)

    def _maybe_estimate(self, stamp_ns: int) -> None:
        p = self.params
        if not p.estimate_latency or len(self._lat.stamps) < 20:
            return
        if self._last_latency_ns is not None and stamp_ns - self._last_latency_ns < p.latency_every_s * 1e9:
            return
        if (self._lat.stamps[-1] - self._lat.stamps[0]) < p.latency_min_window_s * 1e9:
            return
        self._last_latency_ns = stamp_ns
        lat, corr = self.estimate(attitude_only=True)
        if not corr >= p.latency_min_corr:  # the attitude does not explain the fixed points' motion: add the translation
            lat, corr = self.estimate()
        self.latency_corr = corr
        previous, self._latency_previous = self._latency_previous, lat
        # a wrong latency is worse than none: only a clear peak, confirmed by the estimate before;
        # applied as the median of the last confirmed ones (one search scatters by milliseconds,
        # and can lock on a peak one frame period off)
        if corr >= p.latency_min_corr and abs(lat - previous) <= p.latency_agree_s:
            self._latency_confirmed.append(lat)
            self.fusion.lookahead.residual_latency_s = float(np.median(self._latency_confirmed))

    def estimate(self, attitude_only: bool = False) -> tuple[float, float]:
        """Residual telemetry latency (s) and the peak correlation.

        Correlates the image velocity of the fixed points (raw similarity
        translation, px) with the velocity that telemetry attitude and position
        (not with ``attitude_only``) predict for their centroid, over lags of
        +- ``max_latency_s`` in 2 ms steps. Both are smoothed over 0.1 s (moving
        average) and differenced over 0.1 s (the hover's slow wander would flatten
        the peak); parabolic refinement of the peak.

        A frame's search uses the attitude alone where it explains the motion
        (correlation >= ``latency_min_corr``: a hard-mounted camera), since
        position and range would only add their noise to the prediction.
        Otherwise (a gimbal: the image moves with the UAV's
        translation) with position and range.

        The prediction is made once, on a 2 ms grid, from local quadratic fits
        (:func:`local_quadratic`, +- :data:`LATENCY_FIT_S`) of every telemetry field,
        and each lag interpolates that grid. Linearly interpolated 20-50 Hz samples
        instead have a noise power that depends on the lag's phase against the
        samples (between two samples it is averaged, at one it is not), which moves
        the correlation peak by milliseconds with centimetres of position and range
        noise. A local fit over
        ~0.2 s has nearly the same number of samples at any phase.
        """
        stamps = np.asarray(self._lat.stamps, np.int64)
        frame_s = float(np.median(np.diff(stamps))) / 1e9
        width = max(int(round(0.1 / frame_s)), 1)  # 0.1 s moving average

        def velocity(x):  # along the frames axis (-2): 0.1 s moving average, differenced over 0.1 s
            c = np.cumsum(x, axis=-2)
            c = np.concatenate([np.zeros_like(c[..., :1, :]), c], axis=-2)
            sm = (c[..., width:, :] - c[..., :-width, :]) / width
            return sm[..., width:, :] - sm[..., :-width, :]

        meas = velocity(np.asarray(self._lat.fixed_t, float))  # row i: frames i .. i + 2 width - 1
        base_ns = int(round(self.params.telemetry_latency_s * 1e9))
        max_ns = int(round(self.params.max_latency_s * 1e9))
        first = (stamps[0] + base_ns - max_ns) // LATENCY_GRID_NS * LATENCY_GRID_NS - LATENCY_GRID_NS
        grid = np.arange(first, stamps[-1] + base_ns + max_ns + 2 * LATENCY_GRID_NS, LATENCY_GRID_NS, dtype=np.int64)
        translation = not attitude_only
        pred, ok = self.cached_fixed_motion(grid, translation)
        final_ns = self.cache[translation][4]
        step = LATENCY_GRID_NS / 1e9  # the prediction is smooth at this scale
        lag_steps = np.arange(-(max_ns // LATENCY_GRID_NS), max_ns // LATENCY_GRID_NS + 1)
        lags = lag_steps * step
        # Every lag is a whole number of grid steps, so each frame's interpolation weight is the same at
        # every lag: all lags at once, [lag, frame] grid indices (within the grid by its construction).
        # A row's products with the measured velocity (per lag) stay the same in later searches once the
        # prediction it uses is final (see cached_fixed_motion): those are kept, by the row's first frame.
        key = (self.cache[translation][0], width, base_ns, max_ns)
        first_frame = self._lat.appended - len(stamps)  # count of frames before this window's first
        rows = len(meas)
        kept = self.rows.get(translation)
        start, n_kept = 0, 0
        if kept is not None and kept[0] == key and first_frame >= kept[1]:
            start = first_frame - kept[1]
            n_kept = min(max(len(kept[2]) - start, 0), rows)
        j0 = (stamps[n_kept:] + base_ns - grid[0]) // LATENCY_GRID_NS
        frac = (((stamps[n_kept:] + base_ns) % LATENCY_GRID_NS) / LATENCY_GRID_NS)[None, :, None]
        j = j0[None, :] + lag_steps[:, None]  # [lag, frame]
        dp = velocity(pred[j] + frac * (pred[j + 1] - pred[j]))  # [lag, row, 2]
        bad = ~(ok[j] & ok[j + 1]).T  # [frame, lag]
        bad_rows = np.cumsum(np.vstack([np.zeros_like(bad[:1], int), bad]), axis=0)
        bad_rows = (bad_rows[2 * width:] - bad_rows[:-2 * width]) > 0  # [row, lag]: a frame of the row unusable
        new = (np.einsum("lfk,fk->fl", dp, meas[n_kept:]), np.einsum("lfk,lfk->fl", dp, dp), bad_rows)
        parts = [np.concatenate([kept[2 + m][start:start + n_kept], new[m]]) if n_kept else new[m] for m in range(3)]
        final = int(np.searchsorted(stamps[2 * width - 1:] + base_ns + max_ns + LATENCY_GRID_NS, final_ns, side="right"))
        self.rows[translation] = (key, first_frame, *(part[:final] for part in parts))
        num = parts[0].sum(axis=0)
        den = np.sqrt(parts[1].sum(axis=0) * np.sum(meas * meas))
        usable = ~parts[2].any(axis=0)
        scores = np.where(usable & (den > 0), num / np.where(den > 0, den, 1.0), -np.inf)
        k = int(np.argmax(scores))
        if not np.isfinite(scores[k]):
            return 0.0, float("nan")
        lag = lags[k]
        if 0 < k < len(lags) - 1 and np.all(np.isfinite(scores[k - 1:k + 2])):
            a, b, c = scores[k - 1:k + 2]
            den = a - 2 * b + c
            if den < 0:
                lag += 0.5 * (a - c) / den * step
        return float(lag), float(scores[k])

    def cached_fixed_motion(self, grid_ns: np.ndarray, translation: bool) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predicted_fixed_motion` on the latency grid, reusing the values that cannot change.

        The grid is made of multiples of :data:`LATENCY_GRID_NS`, so successive
        searches share most of it. A value at t depends on the samples within
        +- :data:`LATENCY_FIT_S` of t that are stamped up to the horizon; once
        t + LATENCY_FIT_S is at or before the newest sample of every field in use
        (and the horizon), later telemetry, which arrives in stamp order, falls
        outside its window, so only the rest is computed.
        """
        ref = self.fusion.ref
        key = (translation, ref.stamp_ns, ref.c_m is not None, ref.range_m is not None)
        pred = np.zeros((len(grid_ns), 2))
        ok = np.zeros(len(grid_ns), bool)
        todo = np.ones(len(grid_ns), bool)
        cached = self.cache.get(translation)
        if cached is not None and cached[0] == key:
            _, start_ns, c_pred, c_ok, final_ns = cached
            k = (grid_ns - start_ns) // LATENCY_GRID_NS
            hit = (k >= 0) & (k < len(c_pred)) & (grid_ns <= final_ns)
            pred[hit], ok[hit] = c_pred[k[hit]], c_ok[k[hit]]
            todo = ~hit
        if todo.any():
            pred[todo], ok[todo] = self.predicted_fixed_motion(grid_ns[todo], translation)
        horizon = self.fusion.lookahead.horizon_now_ns  # the frame's, set by DriftCompensator.update
        fields = [f for f in self.telemetry.FIELDS if self.telemetry.has(f, horizon)
                  and (translation or f.endswith("orientation"))]
        newest = [min(self.telemetry.newest_ns(f), horizon) for f in fields]
        final_ns = (min(newest) if newest else int(grid_ns[0])) - int(LATENCY_FIT_S * 1e9)
        self.cache[translation] = (key, int(grid_ns[0]), pred, ok, final_ns)
        return pred, ok

    def predicted_fixed_motion(self, grid_ns: np.ndarray, translation: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The raw similarity translation [n, 2] (px) that telemetry predicts at ``grid_ns``
        (stamps of the telemetry clock), and where it can: minus the motion of the image of
        the reference pivot, through the attitude and (``translation``, with range and
        position) the translation over the fixed points' depth (-f tau / Z_F, scale about
        the pivot)."""
        fit_ns = int(LATENCY_FIT_S * 1e9)
        fusion, ref, intr = self.fusion, self.fusion.ref, self.fusion.intrinsics
        horizon = fusion.lookahead.horizon_now_ns
        R, ok = fusion.attitude.at(grid_ns, horizon, half_width_ns=fit_ns)
        Rrel = np.einsum("ji,njk->nik", ref.R_cam, R)  # R_ref^T R_i: camera i -> ref
        H = intr.K @ np.transpose(Rrel, (0, 2, 1)) @ intr.K_inv  # ref -> camera i
        h = H @ np.append(ref.pivot, 1.0)
        pred = -(h[:, :2] / h[:, 2:3])
        z_blade = fusion.blade_depth_ref()
        if translation and z_blade is not None and ref.c_m is not None and self.telemetry.has("position_m", horizon):
            c, cok = self.telemetry.at("position_m", grid_ns, horizon, fit_ns)
            ok &= cok
            tau = (ref.c_m - np.where(cok[:, None], c, ref.c_m)) @ ref.R_cam
            # measured, the fixed points' own depth: constant, as the cached predictions need (cached_fixed_motion)
            z_fixed_m = self.depth.z_fixed_m
            z_f = z_fixed_m if self.params.depth_ratio == 0.0 and z_fixed_m else z_blade * self.depth.value
            tau_z = tau[:, 2]
            if ref.range_m is not None:
                rng, rok = self.telemetry.at("range_m", grid_ns, horizon, fit_ns)
                # the reference's optical axis for the normal: the cached predictions must not change with the
                # hover's mean (cached_fixed_motion); the latency is found from changes, which it does not move
                rng_m = rng[:, 0] * fusion.beam.factors(self.telemetry, grid_ns, R, ref.R_cam[:, 2], horizon, fit_ns)
                tau_z = np.where(rok, rng_m - z_blade, tau_z)
            s = (z_f + tau_z) / z_f
            pred = pred - intr.f_px * tau[:, :2] / z_f + (s - 1.0)[:, None] * (ref.pivot - intr.pp)
        return pred, ok

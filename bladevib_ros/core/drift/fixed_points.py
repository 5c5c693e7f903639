"""Fixed-point similarity: the study's Eq. 1 generalised to a per-frame similarity of the fixed points,
its scale and rotation Kalman-filtered to their noise, bridged by telemetry where they are lost."""
from __future__ import annotations

import math

import numpy as np

from bladevib_ros.core.drift.kalman import CVKalman
from bladevib_ros.core.drift.params import DriftParams
from bladevib_ros.core.drift.rts import _Step
from bladevib_ros.core.drift.state import Reference
from bladevib_ros.core.similarity import fit_similarity


def fixed_measurement(q: np.ndarray, ok: np.ndarray, pred: np.ndarray, fixed_idx: np.ndarray, ref: Reference,
                      params: DriftParams) -> tuple[np.ndarray, np.ndarray, dict]:
    """Similarity parameters (log s, theta, tx, ty) measured from the fixed points (NaN where not measurable),
    their variances and flags. ``q``: every point (de-rotated), ``pred``: the parameters predicted for this frame.

    T_i (translation, in-plane rotation, scale) is fitted robustly to the fixed points
    (``core.similarity``) about the pivot, var theta = var log s = sigma^2 / sum |F - F_mean|^2;
    with one fixed point T_i is a translation given the predicted scale and rotation (Eq. 1).
    """
    idx = fixed_idx[ok[fixed_idx]]
    z = np.full(4, np.nan)
    r = np.full(4, np.inf)
    flags = {"fixed_point_outlier": False}
    if len(idx) == 0:
        return z, r, flags
    src, dst = q[idx], ref.pts[idx]
    sigma2 = params.fixed_noise_px ** 2
    if len(idx) >= 2:
        fit = fit_similarity(src, dst, pivot=ref.pivot, outlier_px=params.outlier_px)
        flags["fixed_point_outlier"] = not fit.inliers.all()
        sim = fit.transform
        z[:] = [math.log(sim.scale), sim.angle_rad, sim.tx_px, sim.ty_px]
        used = dst[fit.inliers]
        spread = float(np.sum((used - used.mean(axis=0)) ** 2))
        n = int(fit.inliers.sum())
        if n > 2:  # the residuals say how noisy the points are now
            sigma2 = max(sigma2, fit.rms_px ** 2 * n / (n - 2))
        r[:2] = sigma2 / spread  # translation is used as measured: no variance needed
    else:  # one fixed point: translation given the predicted scale and rotation (Eq. 1)
        a = math.exp(pred[0]) * complex(math.cos(pred[1]), math.sin(pred[1]))
        d = complex(*(src[0] - ref.pivot))
        t = complex(*(dst[0] - ref.pivot)) - a * d
        z[2:] = (t.real, t.imag)
    return z, r, flags


class FixedPointFilter:
    """The fixed points' plane similarity of each frame, per parameter k (log s, theta, tx, ty).

    Scale and rotation (about the fixed points' centroid) are each tracked by a
    constant-velocity Kalman filter (:class:`~.kalman.CVKalman`) whose r comes from the
    fixed-point noise and geometry: smoothed to their noise, which a lever arm of hundreds of
    pixels would amplify; the translation is used as measured (Eq. 1), smoothing it only adds
    lag to a fast drift. Where the fixed points do not give a parameter (lost, or one left: no
    scale and rotation; for those once that lasts ``recovery_gap_s``, before which their
    filter's prediction carries them), a telemetry prediction carries it from where the
    filter was: pred_k + o_k, o_k = x_k - pred_k averaged over the last ~0.1 s with fixed
    points. When they come back, the correction is blended in over ``recovery_s`` (an offset
    that decays exponentially): no step at loss or at recovery.
    """

    def __init__(self, params: DriftParams, ref: Reference, fixed_idx: np.ndarray):
        self.params = params
        self.ref = ref
        self.fixed_idx = fixed_idx
        floor = (1e-4 * params.fixed_noise_px) ** 2
        # scale's noise learned from its measurements (CVKalman's learn_noise): with fixed_noise_px alone the filter
        # smooths a hard-mounted camera's in-band range jitter away. Rotation keeps fixed_noise_px: learned too, it
        # gains nothing on the dev sessions and loses up to 1 % RMSE on the simulator's ambient scene.
        self._kf = [CVKalman(floor, learn_noise=True), CVKalman(floor), CVKalman(floor), CVKalman(floor)]
        self._offset = np.zeros(4)
        self._tel_offset = np.full(4, np.nan)  # filter state - telemetry prediction, per parameter
        self._gap_s = np.zeros(4)
        self.angle_rad = math.nan  # the last frame's measured rotation (theta of fixed_measurement)

    def step(self, q: np.ndarray, ok: np.ndarray, pred_f: np.ndarray | None, dt: float, flags: dict,
             steps: list) -> tuple[np.ndarray | None, bool]:
        """This frame's similarity (None: none), and whether its scale was measured.

        ``pred_f``: the telemetry prediction (None: no bridge, fixed_point mode). Scale's and
        rotation's filter steps are appended to ``steps`` (:class:`~.rts._Step`, for
        :func:`~.rts.rts_smoothed`).
        """
        previous = np.array([kf.x[0] if kf.x is not None else 0.0 for kf in self._kf]) + self._offset
        z, r, fflags = fixed_measurement(q, ok, previous, self.fixed_idx, self.ref, self.params)
        self.angle_rad = float(z[1])  # this frame's measured rotation (NaN: none), for the mount (mount.py)
        flags.update(fflags)
        measured = np.isfinite(z).tolist()
        z, r = z.tolist(), r.tolist()  # scalar arithmetic below: Python floats are faster than numpy's
        gap = self.params.recovery_gap_s
        for k in range(4):
            kf = self._kf[k]
            bridged = not measured[k] and pred_f is not None
            hold = bool(self._gap_s[k] >= gap) and not bridged
            had = kf.x is not None
            kf.predict(dt, hold_trend=hold)
            prior = (tuple(kf.x), kf.P) if had and not hold else None  # a held trend is not the model's step
            modelled = prior is not None
            if measured[k]:
                recovering = self._gap_s[k] >= gap and kf.x is not None
                before = kf.x[0] if kf.x is not None else None
                if recovering:
                    kf.reset_history()  # second differences across a gap are not process noise
                jump = self.params.outlier_px / self.ref.lever_px
                if k < 2:  # scale and rotation: smoothed to their noise (a lever arm amplifies it)
                    change, accepted = kf.update(z[k], r[k], dt, self.params.gate_sigma, math.inf if recovering else jump)
                    modelled = kf.modelled  # not while it follows the measurements until q is learned
                else:  # translation: as measured (Eq. 1); smoothing it only adds lag
                    change, accepted = (z[k] - before if before is not None else 0.0), True
                    kf.follow(z[k])
                if not accepted:
                    flags["fixed_point_outlier"] = True
                if recovering and before is not None:
                    self._offset[k] -= change  # blend the correction in: continuity now, decay below
                self._gap_s[k] = 0.0
                if pred_f is not None:
                    self._learn_telemetry(k, kf.x[0] - pred_f[k])
            else:
                self._gap_s[k] += dt
                # a gap shorter than recovery_gap_s (a fixed point dropped for a frame or two) leaves scale
                # and rotation to their filter's prediction, trend included: telemetry's noise is larger
                if bridged and not (k < 2 and kf.x is not None and self._gap_s[k] < gap):
                    off = self._tel_offset[k] if np.isfinite(self._tel_offset[k]) else 0.0
                    kf.follow(pred_f[k] + off)  # never measured (no fixed points at all): the prediction itself
                    prior, modelled = None, False
            if k < 2:
                steps.append(_Step(prior, dt, (tuple(kf.x), kf.P), modelled) if kf.x is not None else None)
        tau = self.params.recovery_s
        self._offset *= math.exp(-dt / tau) if tau > 0 else 0.0
        flags["recovering"] = bool(np.any(np.abs(self._offset[2:]) > 0.01) or np.any(np.abs(self._offset[:2]) > 1e-5))
        if any(kf.x is None for kf in self._kf[2:]):
            return None, measured[0]
        # never measured (one fixed point: scale and rotation) is identity, not lost
        lost = (self._gap_s >= gap) & np.array([kf.x is not None for kf in self._kf])
        if lost.any() and pred_f is None:
            flags["no_drift_source"] = True
            return None, measured[0]
        flags["bridging"] = bool(lost.any())
        return np.array([kf.x[0] if kf.x is not None else 0.0 for kf in self._kf]) + self._offset, measured[0]

    def _learn_telemetry(self, k: int, offset: float) -> None:
        """Offset o_k = filter - telemetry prediction, averaged over ~0.1 s (6 frames at 60 fps)
        so that a bridge does not start from one noisy telemetry sample."""
        a = 0.15
        self._tel_offset[k] = offset if not np.isfinite(self._tel_offset[k]) else self._tel_offset[k] + a * (offset - self._tel_offset[k])

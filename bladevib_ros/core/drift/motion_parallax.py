"""Motion parallax: the depth ratio from the blade's and the fixed points' low-frequency image motion."""
from __future__ import annotations

import math

import numpy as np
from scipy import signal

LOWPASS_HZ = 1.0  # the hover's wander is below it, a blade's vibration above (readings of both are filtered alike)
MAX_REL_ERROR = 0.002  # the gate: the ratio's standard error over the ratio within this ...
MIN_GAIN = 3.0  # ... or this many times smaller than 1's error (the ratio assumed until then)
MIN_SPAN_S = 1.0  # ... over at least this much of the record
MIN_N_EFF = 4.0  # ... and this many independent readings
MIN_SPREAD_PX = 2.0  # ... of a translation this large (rms; below it the parallax is (r - 1) of a few pixels)


class ParallaxRatio:
    """Z_F / Z_P from the camera's translation seen at two depths (``depth_ratio`` 0 without ``reference_length_mm``).

    Once the swing is de-rotated (telemetry attitude), a rotation has moved every point
    alike; a camera translation tau = c_0 - c_i (reference camera axes) takes a point at
    depth Z from x_0 to x_i (pixels from the principal point) with

        x_0 = s x_i + t,   s - 1 = tau_z / Z,   t = f tau_xy / Z,

    both linear in 1 / Z: the fixed points' similarity, which maps a frame back onto the
    reference, is a = s_F e^{i theta} and t_F about the principal point, and the blade
    plane's s_P - 1 = r (s_F - 1), t_P = r t_F with the same twist theta, r = Z_F / Z_P
    (:meth:`~.depth_ratio.DepthRatio.blade_plane`). For a blade point,
    x_0 = (1 + r (s_F - 1)) e^{i theta} x_i + r t_F - v, v its own motion, so

        y = x_0 - e^{i theta} x_i = r w - v,   w = (s_F - 1) e^{i theta} x_i + t_F,

    exactly: y and w (their x and y, or across the edge for an edge point) lie on a line
    of slope r through an offset c of the reference frame. Both come from points tracked to
    hundredths of a pixel; the telemetry's position, centimetres off, is not used. v is
    noise in y, the dependent variable, so it leaves the slope unbiased; both are low-passed
    alike below the vibration band (:data:`LOWPASS_HZ`, zero-phase over the readings so far)
    to take most of it out, which leaves the hover's wander, and so the line, as it is. A
    blade's quasi-static deflection is not correlated with the hover's wander: noise too.
    What the de-rotation leaves of a rotation moves both alike, in w too: it pulls the
    slope toward 1.

    Robust as :class:`~.depth_ratio.GatedMean`: the line is fitted over all readings so
    far (the last ``keep``) at n = 1, 2, 4, ... and then every ``refresh`` frames (n / 32 once
    that is more), frames
    whose residual is more than k 1.4826 MAD from it left out (before the low-pass, which
    would spread them) and the line fitted again; the low-pass is linear and the same on
    both, so frames left out or lost leave the line as it is.

    The gate (:attr:`ratio` None until then, the caller assuming 1): the slope's standard
    error sigma / (sd(w) sqrt(n_eff)) within :data:`MAX_REL_ERROR` of r, or :data:`MIN_GAIN`
    times smaller than r - 1 (the error of assuming 1); sigma the low-passed residuals'
    robust spread, sd(w) the translation's spread (at least :data:`MIN_SPREAD_PX`), n_eff
    the independent readings (2 LOWPASS_HZ a second on each image axis read, at least
    :data:`MIN_N_EFF`). A later fit replaces the ratio when it passes or is as precise, so
    that an early, loose pass does not stay. A hover that barely moves sideways gives no
    ratio (nor needs one: the displacement's error is the ratio's times w).
    """

    def __init__(self, pp_px: np.ndarray, pivot_px: np.ndarray, blade_ref_px: np.ndarray, k: float = 5.0,
                 keep: int = 36000, refresh: int = 30):
        self.x_0 = (blade_ref_px[:, 0] - pp_px[0]) + 1j * (blade_ref_px[:, 1] - pp_px[1])  # from the principal point
        self.d_pivot = complex(*(pivot_px - pp_px))  # the fixed points' similarity is about the pivot
        self.pp = complex(*pp_px)
        self.k, self.keep, self.refresh = k, keep, refresh
        self._layout: np.ndarray | None = None  # which blade points are edge points (read across the edge only)
        self._w: np.ndarray | None = None  # [keep, readings a frame], from the first reading
        self._y: np.ndarray | None = None
        self._t_ns = np.empty(keep, np.int64)
        self.n = 0  # frames read
        self._due = refresh  # the next fit
        self.n_used = 0  # ... in the last fit
        self.ratio: float | None = None  # gated
        self.slope = math.nan  # the last fit's, gated or not
        self._held_rel_error = 0.0  # rel_error of the fit that gave ratio
        self.rel_error = math.inf  # the slope's standard error over the slope at the last fit

    def add(self, stamp_ns: int, x: np.ndarray, blade_px: np.ndarray, normals: np.ndarray | None = None) -> None:
        """Adds a frame: the fixed points' similarity x (log s, theta, tx, ty) about ``pivot_px`` where they
        measured it, the blade points de-rotated and their edge normals (``TrackFrame.edge_normal``, NaN rows
        or None: 2-D points). An edge point is read across its edge only: along it, the tracker gives the
        fixed points' similarity (``core/tracker.py``), a ratio of 1."""
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(blade_px))):
            return
        edge = np.zeros(len(blade_px), bool) if normals is None else np.isfinite(normals).all(axis=1)
        if self._layout is None:
            self._layout = edge
            m = int(np.sum(np.where(edge, 1, 2)))
            self._w, self._y = np.empty((self.keep, m)), np.empty((self.keep, m))
        elif not np.array_equal(edge, self._layout):
            return  # another set of readings: not on the same line's axes
        s_f, twist = math.exp(x[0]), complex(math.cos(x[1]), math.sin(x[1]))
        t_f = complex(x[2], x[3]) - (s_f * twist - 1.0) * self.d_pivot  # about the principal point
        x_i = twist * ((blade_px[:, 0] + 1j * blade_px[:, 1]) - self.pp)  # twisted back
        w, y = (s_f - 1.0) * x_i + t_f, self.x_0 - x_i
        i = self.n % self.keep
        self._w[i], self._y[i] = _readings(w, normals, edge), _readings(y, normals, edge)
        self._t_ns[i] = stamp_ns
        self.n += 1
        if self.n & (self.n - 1) == 0 or self.n >= self._due:
            self._due = self.n + max(self.refresh, self.n // 32)  # a fit costs n: every n/32 frames, late on
            self._refit()

    def _refit(self) -> None:
        m = min(self.n, self.keep)
        order = np.argsort(self._t_ns[:m], kind="stable")  # the ring's readings in time order
        t_ns, w, y = self._t_ns[:m][order], self._w[:m][order], self._y[:m][order]
        span_s = (int(t_ns[-1]) - int(t_ns[0])) / 1e9
        if m < 16 or span_s < MIN_SPAN_S:
            return
        keep = np.ones(m, bool)
        for _ in range(2):  # the line, then again without the frames far from it (on the readings as they are)
            if keep.sum() < 16:
                return
            r, c = _line(w[keep], y[keep])
            if not r > 0:  # no sideways motion yet (or a wrong one)
                return
            res = y - r * w - c
            sigma = 1.4826 * float(np.median(np.abs(res[keep])))
            keep = np.all(np.abs(res) <= max(self.k * sigma, 1e-12), axis=1)
        if keep.sum() < 16:
            return
        w, y = w[keep], y[keep]
        fs_hz = (len(w) - 1) / span_s
        if fs_hz > 4 * LOWPASS_HZ and len(w) > 30:  # else the readings are below the vibration band already
            sos = signal.butter(4, LOWPASS_HZ, fs=fs_hz, output="sos")
            w, y = signal.sosfiltfilt(sos, w, axis=0), signal.sosfiltfilt(sos, y, axis=0)
        r, c = _line(w, y)
        if not r > 0:
            return
        sigma = 1.4826 * float(np.median(np.abs(y - r * w - c)))
        spread_px = float(np.sqrt(np.mean((w - w.mean(axis=0)) ** 2)))
        if spread_px < MIN_SPREAD_PX:
            return
        # independent readings: 2 LOWPASS_HZ a second on each image axis read (the points' are not independent)
        n_eff = 2.0 * LOWPASS_HZ * span_s * (1 if self._layout.all() else 2)
        if n_eff < MIN_N_EFF:  # too few for sigma to say how far the slope may be off
            return
        self.n_used, self.slope = int(keep.sum()), r
        self.rel_error = sigma / (spread_px * math.sqrt(n_eff) * r)
        # a fit that passes, or one as precise as the ratio held (a loose early pass is replaced)
        if self.rel_error <= max(MAX_REL_ERROR, abs(r - 1.0) / r / MIN_GAIN, self._held_rel_error):
            self.ratio, self._held_rel_error = r, self.rel_error


class KnownRatio:
    """A ratio :class:`ParallaxRatio` has already measured over the whole record (the offline second pass,
    :func:`~.record.compensate_record`), in use from the first frame: nothing more is read."""

    def __init__(self, ratio: float):
        self.ratio = ratio

    def add(self, stamp_ns: int, x: np.ndarray, blade_px: np.ndarray, normals: np.ndarray | None = None) -> None:
        """Nothing to measure (:meth:`ParallaxRatio.add`'s signature)."""


def _readings(z: np.ndarray, normals: np.ndarray | None, edge: np.ndarray) -> np.ndarray:
    """Complex image vectors z [n] as readings: across the edge for edge points, x and y for the others."""
    out = []
    for k in range(len(z)):
        if edge[k]:
            out.append(z[k].real * normals[k, 0] + z[k].imag * normals[k, 1])
        else:
            out += [z[k].real, z[k].imag]
    return np.array(out)


def _line(w: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray]:
    """Least squares y_k = r w_k + c_k over the readings k: one slope, one intercept each (r NaN: w constant)."""
    dw, dy = w - w.mean(axis=0), y - y.mean(axis=0)
    sww = float(np.sum(dw * dw))
    r = float(np.sum(dw * dy)) / sww if sww > 0 else math.nan
    return r, y.mean(axis=0) - r * w.mean(axis=0)

"""Telemetry fields on the image clock: stored in stamp order, interpolated or locally fitted at any stamp."""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from bladevib_ros.core.drift.local_fit import local_quadratic, local_quadratic_one
from bladevib_ros.core.drift.params import DriftError
from bladevib_ros.core.types import GIMBAL_FRAMES, TelemetrySample


class _Series:
    """One telemetry field: stamps [n] (int64, ascending) and values [n, k] in growable arrays.

    Appending in stamp order is amortised O(1) and reading is a view, where lists turned
    into arrays at every query cost O(n) per frame (n: the ``keep_s`` of samples).
    """

    def __init__(self):
        self._tb = np.empty(0, np.int64)
        self._vb = np.empty((0, 0))
        self._lo = self._hi = 0

    def __len__(self) -> int:
        return self._hi - self._lo

    @property
    def t(self) -> np.ndarray:
        return self._tb[self._lo:self._hi]

    @property
    def v(self) -> np.ndarray:
        return self._vb[self._lo:self._hi]

    @property
    def oldest_ns(self) -> int:
        return int(self._tb[self._lo])

    @property
    def newest_ns(self) -> int:
        return int(self._tb[self._hi - 1])

    def clear(self) -> None:
        self._lo = self._hi = 0

    def insert(self, stamp_ns: int, value: np.ndarray) -> None:
        """After the samples stamped at or before ``stamp_ns`` (out-of-order arrivals sorted in)."""
        n = len(self)
        if self._hi == len(self._tb):  # full: into arrays with room for as many again
            tb, vb = np.empty(max(64, 2 * (n + 1)), np.int64), np.empty((max(64, 2 * (n + 1)), len(value)))
            if n:
                tb[:n], vb[:n] = self.t, self.v
            self._tb, self._vb, self._lo, self._hi = tb, vb, 0, n
        i = self._hi
        if n and stamp_ns < self._tb[i - 1]:
            i = self._lo + int(np.searchsorted(self.t, stamp_ns, side="right"))
            self._tb[i + 1:self._hi + 1] = self._tb[i:self._hi].copy()
            self._vb[i + 1:self._hi + 1] = self._vb[i:self._hi].copy()
        self._tb[i] = stamp_ns
        self._vb[i] = value
        self._hi += 1

    def trim_before(self, stamp_ns: int) -> None:
        """Drop the samples stamped before ``stamp_ns``."""
        self._lo += int(np.searchsorted(self.t, stamp_ns, side="left"))


class TelemetryBuffer:
    """Telemetry fields on the image clock, interpolated at any stamp.

    Quaternions are interpolated by normalised linear interpolation (sign
    aligned), which equals slerp to < 1e-6 rad for the 10-50 Hz autopilot rates
    here; positions and range linearly. A query beyond the newest sample holds it
    for up to ``timeout_s``; a gap longer than ``timeout_s`` between samples, or a
    query before the first sample, gives None.

    Each field keeps the last ``keep_s`` of stamps. A sample more than
    ``jump_back_s`` older than the newest of its field starts that field over: the
    stamps jumped back (a replay loop, an autopilot reboot), so the older samples
    belong to another timeline; kept, a loop shorter than ``keep_s`` would never be
    trimmed and its passes would be interpolated into one another. Later
    out-of-order arrivals (topics interleave) are inserted in stamp order.

    A range reading more than ``range_gate`` (relative) off the median of the previous
    five readings is dropped and counted (``range_outliers``): a rangefinder's 0, a
    beam that hit the tower or the ground. Interpolated and smoothed over
    ``position_smoothing_s``, one such reading would bend the range of every frame
    near it. 5 % of the range is what a UAV closing in at 2.5 m/s changes it by over
    two 10 Hz readings at 10 m, the median's lag.
    """

    GIMBAL_FIELDS = {frame: f"gimbal_{frame}_orientation" for frame in GIMBAL_FRAMES}  # by TelemetrySample.gimbal_frame
    FIELDS = ("orientation", "position_m", "range_m", *GIMBAL_FIELDS.values())

    def __init__(self, timeout_s: float = 0.3, keep_s: float = 60.0, jump_back_s: float = 1.0,
                 range_gate: float = 0.05):
        self.timeout_ns = int(timeout_s * 1e9)
        self.keep_ns = int(keep_s * 1e9)
        self.jump_back_ns = int(jump_back_s * 1e9)
        self.range_gate = range_gate
        self._series = {f: _Series() for f in self.FIELDS}
        self._recent_ranges: deque[float] = deque(maxlen=5)  # every reading, dropped ones too
        self.range_outliers = 0

    @property
    def _t(self) -> dict[str, np.ndarray]:
        """Stamps of every field (views, oldest first)."""
        return {f: s.t for f, s in self._series.items()}

    def add(self, sample: TelemetrySample) -> None:
        if sample.gimbal_frame not in self.GIMBAL_FIELDS:
            raise DriftError(f"telemetry gimbal frame {sample.gimbal_frame!r} is not one of {', '.join(GIMBAL_FRAMES)}")
        fields = {"orientation": sample.orientation, "position_m": sample.position_m, "range_m": sample.range_m,
                  self.GIMBAL_FIELDS[sample.gimbal_frame]: sample.gimbal_orientation}
        stamp_ns = int(sample.stamp_ns)
        for f, value in fields.items():
            if value is None:
                continue
            value = np.atleast_1d(np.asarray(value, float))
            if not np.all(np.isfinite(value)):
                raise DriftError(f"telemetry {f} is not finite at {stamp_ns}")
            if f.endswith("orientation"):
                value = value / math.sqrt(float(value @ value))  # unit quaternions from here on
            series = self._series[f]
            if len(series) and stamp_ns < series.newest_ns - self.jump_back_ns:
                series.clear()
                if f == "range_m":
                    self._recent_ranges.clear()
            if f == "range_m" and self._range_is_outlier(float(value[0])):
                self.range_outliers += 1
                continue
            series.insert(stamp_ns, value)
            series.trim_before(series.newest_ns - self.keep_ns)

    def _range_is_outlier(self, r: float) -> bool:
        recent = self._recent_ranges
        median = float(np.median(recent)) if len(recent) >= 3 else None
        recent.append(r)
        return median is not None and abs(r - median) > self.range_gate * median

    def has(self, name: str, upto_ns: int | None = None) -> bool:
        """True if field ``name`` has a sample (stamped at or before ``upto_ns``, if given)."""
        s = self._series[name]
        return len(s) > 0 and (upto_ns is None or s.oldest_ns <= upto_ns)

    def newest_ns(self, name: str | None = None) -> int | None:
        """Stamp of the newest sample of field ``name`` (of any field if None); None if there is none."""
        stamps = [s.newest_ns for f, s in self._series.items() if len(s) and name in (None, f)]
        return max(stamps) if stamps else None

    def at(self, name: str, stamps_ns, upto_ns: int | None = None, half_width_ns: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Values [n, k] at ``stamps_ns`` [n] and a bool [n] of which are available.

        ``upto_ns``: use only the samples stamped at or before it (a later query holds the
        last of them), as if the later ones had not arrived yet. ``half_width_ns`` > 0: where
        there are samples on both sides, the value of a local quadratic fit
        (:func:`local_quadratic`) to those within +- it instead of the interpolation.
        """
        stamps_ns = np.atleast_1d(np.asarray(stamps_ns, np.int64))
        if len(stamps_ns) == 1:
            return self._at_one(name, int(stamps_ns[0]), upto_ns, half_width_ns)
        t, v = self.samples(name, upto_ns)
        if len(t) == 0:
            return np.full((len(stamps_ns), 1), np.nan), np.zeros(len(stamps_ns), bool)
        last = len(t) - 1
        rotation = name.endswith("orientation")
        j = t.searchsorted(stamps_ns, side="right")
        i0, i1 = np.clip(j - 1, 0, last), np.minimum(j, last)  # the samples on either side (one at the ends)
        t0 = t[i0]
        span = t[i1] - t0
        alpha = np.clip((stamps_ns - t0) / np.maximum(span, 1), 0.0, 1.0)[:, None]
        v0, v1 = v[i0], v[i1]
        if rotation:
            v1 = np.copysign(1.0, np.sum(v0 * v1, axis=1, keepdims=True)) * v1  # the nearer of q and -q
        val = v0 + alpha * (v1 - v0)
        if rotation:
            val /= np.sqrt(np.sum(val * val, axis=1, keepdims=True))
        inside = (stamps_ns >= t[0]) & (stamps_ns <= t[last]) & (span <= self.timeout_ns)
        ok = inside | ((stamps_ns > t[last]) & (stamps_ns - t[last] <= self.timeout_ns))  # or held
        if half_width_ns > 0 and inside.any():
            fit, fok = local_quadratic(t, v, stamps_ns, half_width_ns, rotation)
            val = np.where((inside & fok)[:, None], fit, val)
        return np.where(ok[:, None], val, np.nan), ok

    def samples(self, name: str, upto_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Stamps [n] and values [n, k] of ``name`` stamped at or before ``upto_ns`` (all with None): views."""
        series = self._series[name]
        if upto_ns is None:
            return series.t, series.v
        end = int(series.t.searchsorted(upto_ns, side="right"))
        return series.t[:end], series.v[:end]

    def _at_one(self, name: str, stamp_ns: int, upto_ns: int | None, half_width_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`at` for one stamp (a frame's query), in scalar arithmetic: numpy's per-call
        overhead on [1, k] arrays had cost several times the maths."""
        t, v = self.samples(name, upto_ns)
        if len(t) == 0:
            return np.full((1, 1), np.nan), np.zeros(1, bool)
        last = len(t) - 1
        j = int(t.searchsorted(stamp_ns, side="right"))
        i0, i1 = min(max(j - 1, 0), last), min(j, last)
        t0, t_last = int(t[i0]), int(t[last])
        span = int(t[i1]) - t0
        inside = int(t[0]) <= stamp_ns <= t_last and span <= self.timeout_ns
        if not (inside or 0 < stamp_ns - t_last <= self.timeout_ns):  # neither inside nor held
            return np.full((1, v.shape[1]), np.nan), np.zeros(1, bool)
        rotation = name.endswith("orientation")
        val = local_quadratic_one(t, v, stamp_ns, half_width_ns, rotation) if inside and half_width_ns > 0 else None
        if val is None:
            alpha = min(max((stamp_ns - t0) / max(span, 1), 0.0), 1.0)
            v0, v1 = v[i0], v[i1]
            if rotation and float(v0 @ v1) < 0:
                v1 = -v1
            val = v0 + alpha * (v1 - v0)
            if rotation:
                val = val / math.sqrt(float(val @ val))
        return val[None, :], np.ones(1, bool)

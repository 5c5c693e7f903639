"""High-pass drift removal: d_mm = S_i HP(P_i - P_0), the causal elliptic high-pass of ``core.filters``
(the study's alternative to a fixed point) with the adaptive scale S_i of Eq. 3."""
from __future__ import annotations

import numpy as np

from bladevib_ros.core.drift.params import DriftParams
from bladevib_ros.core.drift.scale import spacing_ratio
from bladevib_ros.core.filters import StreamingHighpass


class HighpassDrift:
    """The filter, designed once the frame rate is known (``frame_rate_hz``, else from the first 10 stamps)."""

    def __init__(self, params: DriftParams, fixed_idx: np.ndarray, blade_idx: np.ndarray):
        self.params = params
        self.fixed_idx = fixed_idx
        self.blade_idx = blade_idx
        self._hp: StreamingHighpass | None = None
        self._pending: list = []
        self._scale = 1.0

    def step(self, pts: np.ndarray, ok: np.ndarray, ref_pts: np.ndarray, stamp: int, flags: dict) -> tuple[np.ndarray, float]:
        """Eq. 4 with d_uav removed by the causal high-pass instead of a fixed point: (d_px [n_blade, 2], S_i / S_0)."""
        blade_raw = np.where(ok[self.blade_idx, None], pts[self.blade_idx] - ref_pts[self.blade_idx], np.nan)
        # adaptive scale (Eq. 3) from F1, F2 when both are seen, else the last one
        if len(self.fixed_idx) >= 2 and ok[self.fixed_idx[:2]].all():
            self._scale = spacing_ratio(pts, ref_pts, self.fixed_idx)
        s = self._scale
        if self._hp is None:
            fs = self.params.frame_rate_hz
            self._pending.append((stamp, blade_raw))
            if fs <= 0:
                if len(self._pending) < 10:
                    flags["highpass_settling"] = True
                    return np.full_like(blade_raw, np.nan), s
                fs = 1e9 / float(np.median(np.diff([t for t, _ in self._pending])))
            self._hp = StreamingHighpass(fs, blade_raw.size, self.params.highpass)
            for _, v in self._pending[:-1]:
                self._hp.step(v.ravel())
            self._pending = []
        out = self._hp.step(blade_raw.ravel()).reshape(blade_raw.shape)
        return s * out, s

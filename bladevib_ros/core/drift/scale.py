"""Scale: the reference frame's mm/px (Eq. 2 from the fixed points' known spacing, or Z / f from the range)
and the adaptive scale ratio of a frame (Eq. 3)."""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from bladevib_ros.core.types import PointsConfig


def from_fixed_spacing(points: PointsConfig, ref_pts: np.ndarray, fixed_idx: np.ndarray, blade_depth_m: float | None,
                       f_px: float, depth_ratio: Callable[[], float]) -> tuple[float, str] | None:
    """Eq. 2: S = L / ||F1 - F2|| at the fixed points' depth, over ``depth_ratio()`` to the blade's (None: no L)."""
    if points.reference_length_mm is None or len(fixed_idx) < 2:
        return None
    f1, f2 = ref_pts[fixed_idx[:2]]
    return points.reference_length_mm / float(np.hypot(*(f1 - f2))) / depth_ratio(), "fixed"


def from_range(points: PointsConfig, ref_pts: np.ndarray, fixed_idx: np.ndarray, blade_depth_m: float | None,
               f_px: float, depth_ratio: Callable[[], float]) -> tuple[float, str] | None:
    """S = Z / f from the blade's depth (None: unknown)."""
    if blade_depth_m is None:
        return None
    return 1000.0 * blade_depth_m / f_px, "range"


FIXED_FIRST = (from_fixed_spacing, from_range)  # the source order of the modes with fixed points ...
RANGE_FIRST = (from_range, from_fixed_spacing)  # ... and of telemetry alone


def reference_mm_per_px(points: PointsConfig, ref_pts: np.ndarray, fixed_idx: np.ndarray, blade_depth_m: float | None,
                        f_px: float, depth_ratio: Callable[[], float], order: tuple) -> tuple[float, str]:
    """mm/px at the blade in the reference frame and its source: ``points_mm_per_px`` (given), else the first
    of ``order`` (:data:`FIXED_FIRST`, :data:`RANGE_FIRST`) that has one, else NaN and ``none``."""
    if points.mm_per_px is not None:
        return points.mm_per_px, "points_mm_per_px"
    for source in order:
        found = source(points, ref_pts, fixed_idx, blade_depth_m, f_px, depth_ratio)
        if found is not None:
            return found
    return float("nan"), "none"


def spacing_ratio(pts: np.ndarray, ref_pts: np.ndarray, fixed_idx: np.ndarray) -> float:
    """S_i / S_0 = ||F1_0 - F2_0|| / ||F1_i - F2_i|| (Eqs. 2-3): the adaptive scale factor's ratio."""
    d_i = np.hypot(*(pts[fixed_idx[0]] - pts[fixed_idx[1]]))
    d_0 = np.hypot(*(ref_pts[fixed_idx[0]] - ref_pts[fixed_idx[1]]))
    return float(d_0 / d_i)

"""Data passed between the stages of the instrument.

Conventions (see shared interfaces): image coordinates are pixels in the
rectified image, origin at the centre of the top-left pixel, x right, y down.
Times are integer nanoseconds on the image header clock (``stamp_ns``).
Arrays are ordered like the points in :class:`PointsConfig`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class PointSpec:
    """One monitoring point from points.yaml."""

    id: str
    role: str  # "blade" or "fixed"
    x: float
    y: float
    width_px: int
    height_px: int

    @property
    def is_fixed(self) -> bool:
        return self.role == "fixed"


@dataclass(frozen=True)
class PointsConfig:
    """The monitoring set of a session (points.yaml)."""

    points: tuple[PointSpec, ...]
    measure_axis: str = "x"  # "x" or "y"
    reference_length_mm: float | None = None  # true distance F1-F2
    mm_per_px: float | None = None  # fixed scale instead of fixed points

    @property
    def ids(self) -> list[str]:
        return [p.id for p in self.points]

    @property
    def blade(self) -> list[PointSpec]:
        return [p for p in self.points if not p.is_fixed]

    @property
    def fixed(self) -> list[PointSpec]:
        return [p for p in self.points if p.is_fixed]

    def index(self, point_id: str) -> int:
        return self.ids.index(point_id)


@dataclass
class TrackFrame:
    """Tracker output for one image: one entry per point of the PointsConfig."""

    stamp_ns: int
    x: np.ndarray  # float64 [n] px, rectified image
    y: np.ndarray  # float64 [n] px
    scale: np.ndarray  # float64 [n], relative to the first frame
    confidence: np.ndarray  # float64 [n] in 0..1 (core/confidence.py); valid is confidence >= 0.5
    valid: np.ndarray  # bool [n]
    # float64 [n, 2]: the unit normal of an edge point's edge, NaN rows for points measured in 2-D; None: unknown.
    # An edge point is measured across its edge only; its along-edge coordinate is a prediction (core/tracker.py)
    edge_normal: np.ndarray | None = None


@dataclass
class DisplacementFrame:
    """Drift-compensated displacement of the blade points for one image."""

    stamp_ns: int
    ids: list[str]  # blade point ids, in PointsConfig order
    dx_mm: np.ndarray  # float64 [m], along the rectified first frame's image axes
    dy_mm: np.ndarray  # float64 [m]
    valid: np.ndarray  # bool [m]
    mm_per_px: float = float("nan")  # scale factor used for this frame
    drift_x_px: float = float("nan")  # estimated UAV-induced image drift (at the blade)
    drift_y_px: float = float("nan")
    quality: dict[str, bool] = field(default_factory=dict)  # per-frame flags


GIMBAL_FRAMES = ("base_link", "base_stabilized", "map")


@dataclass
class TelemetrySample:
    """UAV state on the image clock, mavros conventions (REP-103/105).

    Orientation quaternions are (x, y, z, w). ``orientation`` is the body (FLU)
    in ENU ``map``. ``gimbal_orientation`` is the camera mount (FLU) when a gimbal
    reports it, expressed in ``gimbal_frame``: ``base_link`` (relative to the
    body), ``base_stabilized`` (REP-120: roll and pitch relative to the horizon,
    yaw relative to the vehicle's heading, as a stabilised MAVLink gimbal
    reports it) or ``map`` (ENU). Missing fields are None.
    """

    stamp_ns: int
    orientation: tuple[float, float, float, float] | None = None
    position_m: tuple[float, float, float] | None = None  # ENU
    range_m: float | None = None
    gimbal_orientation: tuple[float, float, float, float] | None = None
    gimbal_frame: str = "base_link"

"""The drift compensator: blade-point tracks + telemetry -> blade displacements in millimetres.

It composes the estimators of this package: a mode (:mod:`~.modes`) chosen once from
``DriftParams.mode``, the fixed points' similarity, telemetry fusion with its look-ahead and
latency, the depth ratio, the scale and the fixed-lag smoother.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from bladevib_ros.core.drift.camera_attitude import CameraAttitude
from bladevib_ros.core.drift.depth_ratio import DepthRatio
from bladevib_ros.core.drift.edges import across_edges, checked_edge_normals
from bladevib_ros.core.drift.fixed_points import FixedPointFilter
from bladevib_ros.core.drift.latency import LatencyEstimator
from bladevib_ros.core.drift.lookahead import LookAhead
from bladevib_ros.core.drift.modes import make_mode
from bladevib_ros.core.drift.params import DriftError, DriftParams
from bladevib_ros.core.drift.range_beam import RANGE_BEAM
from bladevib_ros.core.drift.rts import smoothed_similarity
from bladevib_ros.core.drift.scale import reference_mm_per_px
from bladevib_ros.core.drift.state import Intrinsics, Reference, Unfinished
from bladevib_ros.core.drift.telemetry_buffer import TelemetryBuffer
from bladevib_ros.core.drift.telemetry_fusion import TelemetryFusion
from bladevib_ros.core.similarity import Similarity
from bladevib_ros.core.types import DisplacementFrame, PointsConfig, TelemetrySample, TrackFrame


class DriftCompensator:
    """Per-frame drift compensation (causal, or ``smoothing_lag_frames`` late).

    ``camera``: a ``core.camera.CameraModel`` (or anything with a 3x4 ``P``):
    the rectified camera matrix, since tracks are in rectified pixels. ``telemetry``: a buffer already
    filled (the telemetry check reads a whole record); None: an empty one, fed by :meth:`add_telemetry`.
    ``parallax_ratio``: the motion parallax's depth ratio already measured over the record (offline,
    :func:`~.record.compensate_record`), used from the first frame instead of being measured.
    """

    def __init__(self, points: PointsConfig, camera, params: DriftParams = DriftParams(),
                 telemetry: TelemetryBuffer | None = None, parallax_ratio: float | None = None):
        self.points = points
        self.params = params
        self.parallax_ratio = parallax_ratio
        self.intrinsics = Intrinsics.of(camera)
        self.fixed_idx = np.array([i for i, p in enumerate(points.points) if p.is_fixed], int)
        self.blade_idx = np.array([i for i, p in enumerate(points.points) if not p.is_fixed], int)
        self.blade_ids = [points.points[i].id for i in self.blade_idx]
        self.mode = make_mode(params, self.fixed_idx, self.blade_idx)
        telemetry = TelemetryBuffer(params.telemetry_timeout_s) if telemetry is None else telemetry
        self.attitude = CameraAttitude(telemetry, params.mount_rpy_deg,
                                       int(round(params.attitude_smoothing_s * 1e9)))
        self.lookahead = LookAhead(int(round(params.telemetry_lead_s * 1e9)), params.telemetry_latency_s)
        self.fusion = TelemetryFusion(params, self.intrinsics, self.attitude, self.lookahead,
                                      RANGE_BEAM[params.range_beam](), self.mode.holds_pose)
        self.latency = LatencyEstimator(params, self.fusion)
        self.ref: Reference | None = None
        self.fixed: FixedPointFilter | None = None  # from the first frame, as the next two
        self.depth: DepthRatio | None = None
        self._last_ns = None
        self.edge_normals: np.ndarray | None = None  # this frame's (TrackFrame.edge_normal, checked)
        self.frames = 0
        self._unfinished: deque[Unfinished] = deque()  # measured, waiting for smoothing_lag_frames later ones

    # -------------------------------------------------------------- what the nodes and tools read

    @property
    def telemetry(self) -> TelemetryBuffer:
        """The telemetry every estimator reads (one buffer, given at construction or made here)."""
        return self.attitude.telemetry

    @property
    def K(self) -> np.ndarray:
        return self.intrinsics.K

    @property
    def K_inv(self) -> np.ndarray:
        return self.intrinsics.K_inv

    @property
    def mount(self) -> np.ndarray:
        """Camera optical axes in body FLU (``mount_rpy_deg`` after FLU -> optical)."""
        return self.attitude.mount

    @property
    def lead_ns(self) -> int:
        return self.lookahead.lead_ns

    @property
    def latency_s(self) -> float:
        """The estimated residual telemetry latency in use (s)."""
        return self.lookahead.residual_latency_s

    @property
    def latency_corr(self) -> float:
        """The peak correlation of the last latency search (NaN before one)."""
        return self.latency.latency_corr

    @property
    def attitude_smoothing_s_by_field(self) -> dict[str, float]:
        """Each attitude field's chosen half-width (``attitude_smoothing_auto``), empty until chosen."""
        return self.attitude.smoothing_s_by_field

    @property
    def last_stamp_ns(self) -> int | None:
        """Stamp of the last frame processed (None before the first)."""
        return self._last_ns

    @property
    def depth_ratio_measured(self) -> float | None:
        """Z_F / Z_P as measured so far (:attr:`DepthRatio.measured`; None: not measurable or no frame yet)."""
        return None if self.depth is None else self.depth.measured

    @property
    def depth_ratio(self) -> float:
        """The depth ratio in use: the parameter, else :attr:`depth_ratio_measured` (1 until it is known)."""
        if self.depth is None:
            return self.params.depth_ratio if self.params.depth_ratio > 0 else 1.0
        return self.depth.value

    def add_telemetry(self, sample: TelemetrySample) -> None:
        self.telemetry.add(sample)

    def camera_attitude(self, stamps_ns, upto_ns: int | None = None, half_width_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Camera (optical) attitude in ENU at each stamp and which have it (:meth:`CameraAttitude.at`)."""
        return self.attitude.at(stamps_ns, upto_ns, half_width_ns)

    def estimate_latency(self, attitude_only: bool = False) -> tuple[float, float]:
        """Residual telemetry latency (s) and the peak correlation (:meth:`LatencyEstimator.estimate`)."""
        return self.latency.estimate(attitude_only)

    def horizon_ns(self, stamp_ns: int) -> int:
        """Newest telemetry stamp that the frame stamped ``stamp_ns`` uses (stamp + ``telemetry_lead_s``)."""
        return self.lookahead.horizon_ns(stamp_ns)

    # -------------------------------------------------------------- per frame

    def _init_reference(self, tracks: TrackFrame) -> None:
        spec = np.array([[p.x, p.y] for p in self.points.points])
        pts = np.column_stack([tracks.x, tracks.y])
        ref_pts = np.where((tracks.valid & np.isfinite(pts).all(axis=1))[:, None], pts, spec)
        anchor = self.fixed_idx if len(self.fixed_idx) else self.blade_idx
        pivot = ref_pts[anchor].mean(axis=0)
        lever_px = max(float(np.max(np.hypot(*(ref_pts - pivot).T))), 1.0)  # px per unit of log s / theta
        self.ref = Reference(int(tracks.stamp_ns), ref_pts, pivot, lever_px)
        self.fixed = FixedPointFilter(self.params, self.ref, self.fixed_idx)
        self.depth = DepthRatio(self.params, self.intrinsics, self.ref, self.fixed_idx, self.blade_idx,
                                self.points.reference_length_mm, np.asarray(tracks.valid)[self.fixed_idx],
                                self.parallax_ratio)
        self.fusion.start(self.ref, self.depth)
        self.latency.depth = self.depth

    def update(self, tracks: TrackFrame) -> DisplacementFrame | None:
        """Displacement of the blade points in this frame (causal), or with ``smoothing_lag_frames``
        of that many frames before (None while fewer have come; :meth:`flush` gives the rest).

        Uses the telemetry stamped up to :meth:`horizon_ns` of the frame's stamp, whatever
        else the buffer holds; the query instant is stamp + ``telemetry_latency_s`` + the
        estimated residual latency, and where that lies beyond the horizon the newest sample
        before it is held (flag ``telemetry_beyond_lead``).
        """
        p = self.params
        n = len(self.points.points)
        if len(tracks.x) != n:
            raise DriftError(f"track frame has {len(tracks.x)} points, points.yaml has {n}")
        normals = checked_edge_normals(tracks.edge_normal, n)
        if self.ref is None:
            self._init_reference(tracks)
        stamp = int(tracks.stamp_ns)
        dt = 0.0 if self._last_ns is None else (stamp - self._last_ns) / 1e9
        if dt < 0:
            raise DriftError(f"track stamps go backwards ({self._last_ns} -> {stamp})")
        self._last_ns = stamp
        self.lookahead.horizon_now_ns = self.lookahead.horizon_ns(stamp)
        self.frames += 1
        pts = np.column_stack([tracks.x, tracks.y]).astype(float)
        ok = np.asarray(tracks.valid, bool) & np.isfinite(pts).all(axis=1)
        nfix = int(ok[self.fixed_idx].sum())
        flags = {"fixed_points_ok": nfix >= 2, "fixed_points_lost": len(self.fixed_idx) > 0 and nfix == 0,
                 "fixed_points_partial": 0 < nfix < len(self.fixed_idx)}
        pose = self.fusion.frame_pose(stamp, flags) if self.mode.uses_telemetry else None
        self.edge_normals = normals  # the modes' depth ratio from motion reads the blade points across their edges
        m = self.mode.measure(self, pts, ok, pose, dt, stamp, flags, nfix)
        # after the mapping: a measured depth_ratio (Eq. 2's S_0 = L / ||F1_0 - F2_0|| / ratio) has this frame's range
        mm_per_px_ref, scale_src = reference_mm_per_px(self.points, self.ref.pts, self.fixed_idx,
                                                       self.fusion.blade_depth_ref(), self.intrinsics.f_px,
                                                       lambda: self.depth.value, self.mode.scale_order)
        flags["scale_from_range"] = scale_src == "range"
        flags["no_scale"] = not np.isfinite(mm_per_px_ref)
        frame = Unfinished(stamp, m.x, m.ratio, None if m.q is None else m.q[self.blade_idx], m.d_px, m.scale, m.steps,
                           pts[self.blade_idx], ok[self.blade_idx], None if normals is None else normals[self.blade_idx],
                           mm_per_px_ref, flags)
        if p.smoothing_lag_frames == 0:
            return self._finish(frame, m.x)
        self._unfinished.append(frame)
        if len(self._unfinished) <= p.smoothing_lag_frames:
            return None
        return self._finish_oldest()

    def flush(self) -> list[DisplacementFrame]:
        """The frames that :meth:`update` still holds back (``smoothing_lag_frames``), smoothed over the
        later frames there are: at the end of a record, before a restart."""
        out = []
        while self._unfinished:
            out.append(self._finish_oldest())
        return out

    def _finish_oldest(self) -> DisplacementFrame:
        """The oldest held frame, its scale and rotation smoothed over the frames held after it."""
        frames = list(self._unfinished)
        self._unfinished.popleft()
        return self._finish(frames[0], smoothed_similarity(frames))

    def _finish(self, frame: Unfinished, x: np.ndarray | None) -> DisplacementFrame:
        """The displacement of a frame from its fixed-plane similarity ``x`` (None: ``frame.d_px`` as it is)."""
        d_px, s = frame.d_px, frame.scale
        ref_blade = self.ref.pts[self.blade_idx]
        if x is not None:
            if frame.ratio is not None:
                x = self.depth.blade_plane(x, frame.ratio)
            sim = Similarity(math.exp(x[0]), x[1], x[2], x[3], tuple(self.ref.pivot))
            d_px = sim.apply(frame.q_blade) - ref_blade
            s = sim.scale
        if frame.normals is not None:
            d_px = across_edges(d_px, frame.normals)
        mm_per_px_ref = frame.mm_per_px_ref
        valid = frame.blade_ok & np.isfinite(d_px).all(axis=1) & np.isfinite(mm_per_px_ref)
        d_px = np.where(valid[:, None], d_px, np.nan)
        d_mm = mm_per_px_ref * d_px
        raw = frame.blade - ref_blade
        drift = (raw[valid] - d_px[valid]).mean(axis=0) if valid.any() else np.full(2, np.nan)  # valid: finite
        return DisplacementFrame(frame.stamp_ns, list(self.blade_ids), d_mm[:, 0], d_mm[:, 1], valid,
                                 mm_per_px=float(mm_per_px_ref * s) if np.isfinite(s) else float("nan"),
                                 drift_x_px=float(drift[0]), drift_y_px=float(drift[1]), quality=frame.flags)

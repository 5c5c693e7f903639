"""The four drift modes (``DriftParams.mode``) as strategies: what a frame is measured with.

Each is usable alone for comparison; :func:`make_mode` gives the strategy of a mode's name, chosen once
when the compensator is made.
"""
from __future__ import annotations

import numpy as np

from bladevib_ros.core.drift.highpass import HighpassDrift
from bladevib_ros.core.drift.scale import FIXED_FIRST, RANGE_FIRST
from bladevib_ros.core.drift.state import Measured, Pose


class FixedPointMode:
    """``fixed_point``: the study's Eq. 1, d = (P_i - P_0) - (F_i - F_0), generalised to a per-frame
    similarity T_i (translation, in-plane rotation, scale) of the fixed points
    (:class:`~.fixed_points.FixedPointFilter`) applied to the blade points: d_px = T_i(P_i) - P_0,
    the blade point mapped back into the first frame's geometry. The scale of T_i is the adaptive
    scale factor ratio, S_i = L / ||F1_i - F2_i|| (Eqs. 2-3) = S_0 / s_i, and d_mm = S_i (d_rel - d_uav)
    (Eq. 4) is computed as S_0 d_px in the first frame's geometry, which is the same number.
    """

    uses_telemetry = False  # a pose per frame (telemetry_fusion)
    holds_pose = False  # a frame without telemetry keeps the last pose
    parallax = False  # the similarity carried to the blade's depth (depth_ratio)
    scale_order = FIXED_FIRST  # scale.reference_mm_per_px

    def measure(self, comp, pts: np.ndarray, ok: np.ndarray, pose: Pose | None, dt: float, stamp: int,
                flags: dict, nfix: int) -> Measured:
        steps = []
        x, ratio = self._similarity(comp, pts, ok, pose, None, dt, flags, steps)
        return Measured(x, ratio, pts, None if x is not None else _lost(comp), steps=steps)

    def _similarity(self, comp, q: np.ndarray, ok: np.ndarray, pose: Pose | None, pred_f: np.ndarray | None,
                    dt: float, flags: dict, steps: list) -> tuple[np.ndarray | None, float | None]:
        """The fixed points' plane similarity and the depth ratio to carry it to the blade's (None: not carried)."""
        x, scale_measured = comp.fixed.step(q, ok, pred_f, dt, flags, steps)
        if x is None:
            return None, None
        depth = comp.depth
        if depth.given == 0.0:
            if not depth.add(pose, x[0] if scale_measured else None):
                flags["range_outlier"] = True
            measured = flags["fixed_points_ok"] and not (flags["bridging"] or flags["recovering"])
            if depth.parallax is not None and pose is not None and measured and ok[comp.blade_idx].all():
                normals = None if comp.edge_normals is None else comp.edge_normals[comp.blade_idx]
                depth.parallax.add(comp.last_stamp_ns, x, q[comp.blade_idx], normals)
            flags["depth_ratio_unknown"] = depth.measured is None
        if self.parallax and pose is not None and depth.value != 1.0:
            flags["parallax_corrected"] = True
            return x, depth.for_pose(pose)
        return x, None


class FusedMode(FixedPointMode):
    """``fused`` (default): telemetry de-rotation of the swing first (the part of R_rel that tilts the
    optical axis): it removes the perspective, keystone part of pan/tilt that a similarity cannot
    represent. The twist about the optical axis (roll, with a hard-mounted camera's jitter) is an
    in-plane rotation that the similarity represents exactly and the fixed points measure far better
    than an autopilot, so it is left in. Then the fixed-point similarity on the de-rotated points,
    bridged by the telemetry's prediction where the fixed points do not give a parameter, and carried
    to the blade's depth (parallax, :class:`~.depth_ratio.DepthRatio`). The fixed points' motion also
    gives the residual telemetry latency (:class:`~.latency.LatencyEstimator`).
    """

    uses_telemetry = True
    holds_pose = True  # rather than jump by the attitude
    parallax = True

    def measure(self, comp, pts, ok, pose, dt, stamp, flags, nfix) -> Measured:
        # only the swing; the twist (roll about the optical axis) is left to the fixed points
        q = comp.intrinsics.derotate(pts, pose.swing if pose is not None else None)
        pred_f = comp.fusion.translation_similarity(pose, comp.depth.value, twist=True)
        steps = []
        x, ratio = self._similarity(comp, q, ok, pose, pred_f, dt, flags, steps)
        if nfix > 0 and pose is not None:
            comp.latency.add_frame(stamp, pts, ok, comp.fixed_idx)
        return Measured(x, ratio, q, None if x is not None else _lost(comp), steps=steps)


class TelemetryMode:
    """``telemetry``: the image drift predicted from the autopilot alone. The camera attitude
    R_cam = R_body R_gimbal R_mount M^T (M: body FLU -> optical) gives a de-rotation homography
    H_i = K R_rel_i^T K^-1, the position change tau over the range Z the remaining image translation
    -f tau_xy / Z and scale (Z + tau_z) / Z; mm/px S = Z / f from the rangefinder.
    """

    uses_telemetry = True
    holds_pose = False
    scale_order = RANGE_FIRST

    def measure(self, comp, pts, ok, pose, dt, stamp, flags, nfix) -> Measured:
        x = comp.fusion.translation_similarity(pose, 1.0) if pose is not None else None
        if pose is not None and x is None:
            x = np.zeros(4)  # attitude only: no range for the translation part
            flags["telemetry_no_range"] = True
        q = comp.intrinsics.derotate(pts, pose.rot_ref_from_i if pose is not None else None)
        return Measured(x, None, q, None if x is not None else _lost(comp))


class HighpassMode:
    """``highpass``: d_mm = S_i HP(P_i - P_0) with the causal 0.5 Hz elliptic high-pass
    (:class:`~.highpass.HighpassDrift`), the study's alternative to a fixed point."""

    uses_telemetry = False
    holds_pose = False
    scale_order = FIXED_FIRST

    def __init__(self, highpass: HighpassDrift):
        self.highpass = highpass

    def measure(self, comp, pts, ok, pose, dt, stamp, flags, nfix) -> Measured:
        d_px, s = self.highpass.step(pts, ok, comp.ref.pts, stamp, flags)
        return Measured(d_px=d_px, scale=s)


def _lost(comp) -> np.ndarray:
    """No displacement for any blade point."""
    return np.full((len(comp.blade_idx), 2), np.nan)


def make_mode(params, fixed_idx: np.ndarray, blade_idx: np.ndarray):
    """The strategy of ``params.mode``."""
    if params.mode == "highpass":
        return HighpassMode(HighpassDrift(params, fixed_idx, blade_idx))
    return {"fixed_point": FixedPointMode, "telemetry": TelemetryMode, "fused": FusedMode}[params.mode]()

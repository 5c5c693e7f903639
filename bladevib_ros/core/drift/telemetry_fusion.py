"""Telemetry fusion: a frame's camera pose relative to the reference from attitude, position and range.

R_rel_i = R_cam_i^T R_cam_0 de-rotates the image (H_i = K R_rel_i^T K^-1); the position change
tau = R_cam_0^T (c_0 - c_i) over the range Z gives the image translation -f tau_xy / Z and scale
(Z + tau_z) / Z. Telemetry is taken at the frame's query instant (:mod:`~.lookahead`); the attitude
from a local quadratic fit over +- ``attitude_smoothing_s``, position and range over +-
``position_smoothing_s`` (:func:`~.local_fit.local_quadratic`).
"""
from __future__ import annotations

import math

import numpy as np

from bladevib_ros.core.drift.attitude_smoothing import SMOOTHING_EVERY_S, choose_half_widths
from bladevib_ros.core.drift.camera_attitude import CameraAttitude
from bladevib_ros.core.drift.lookahead import LookAhead
from bladevib_ros.core.drift.params import DriftParams
from bladevib_ros.core.drift.rotations import matrix_to_rotvec, quat_to_matrix, rotvec_to_quat
from bladevib_ros.core.drift.state import Intrinsics, Pose, Reference
from bladevib_ros.core.drift.telemetry_buffer import TelemetryBuffer

REFERENCE_WINDOW_NS = 100_000_000  # position and range averaged into the reference pose
REFERENCE_BLEND_S = 1.0  # the reference attitude estimated again with the chosen smoothing is blended in over this


def line_at_end(t_ns: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Least-squares line through v [n, k] over t, evaluated at the last t."""
    if len(t_ns) < 3:
        return v[-1]
    x = (t_ns - t_ns[-1]) / 1e9
    A = np.column_stack([np.ones_like(x), x])
    return np.linalg.lstsq(A, v, rcond=None)[0][0]


class TelemetryFusion:
    """Frame poses (:class:`~.state.Pose`) against the reference frame's, from :class:`CameraAttitude`'s
    telemetry; ``beam``: a :mod:`~.range_beam` strategy, ``hold_pose``: a frame without telemetry keeps
    the last pose (fused) rather than have none."""

    def __init__(self, params: DriftParams, intrinsics: Intrinsics, attitude: CameraAttitude, lookahead: LookAhead,
                 beam, hold_pose: bool):
        self.params = params
        self.intrinsics = intrinsics
        self.attitude = attitude
        self.lookahead = lookahead
        self.beam = beam
        self.hold_pose = hold_pose
        self.position_smooth_ns = int(round(params.position_smoothing_s * 1e9))
        self.smoothing_auto = params.attitude_smoothing_auto and attitude.smooth_ns > 0
        self._smoothing_due_ns: int | None = None  # the next choice (None: once there is history enough)
        self._last_pose: Pose | None = None
        self._range_outliers_seen = 0  # TelemetryBuffer.range_outliers at the last frame
        self.ref: Reference | None = None
        self.depth = None  # depth_ratio.DepthRatio: the planes' normal

    @property
    def telemetry(self) -> TelemetryBuffer:
        return self.attitude.telemetry

    def start(self, ref: Reference, depth) -> None:
        self.ref, self.depth = ref, depth

    def frame_pose(self, stamp_ns: int, flags: dict) -> Pose | None:
        """The pose of the frame stamped ``stamp_ns`` (None: no telemetry), its telemetry flags set."""
        if self.smoothing_auto and (self._smoothing_due_ns is None or stamp_ns >= self._smoothing_due_ns):
            self.choose_smoothing(stamp_ns)
        pose = self.pose(stamp_ns)
        flags["telemetry_ok"] = pose is not None
        flags["range_outlier"] = self.telemetry.range_outliers > self._range_outliers_seen
        self._range_outliers_seen = self.telemetry.range_outliers
        flags["telemetry_beyond_lead"] = int(self.lookahead.query_ns(stamp_ns)) > self.lookahead.horizon_now_ns
        if pose is None and self._last_pose is not None and self.hold_pose:
            pose = self._last_pose  # hold the last attitude rather than jump by it
            flags["telemetry_stale"] = True
        elif pose is not None:
            self._last_pose = pose
        return pose

    def choose_smoothing(self, stamp_ns: int) -> None:
        """Each attitude field's half-width (:func:`~.attitude_smoothing.choose_half_widths`), chosen once every
        field has the history and again every :data:`SMOOTHING_EVERY_S` (the evidence grows with the record; a
        choice changes the frames' noise, not their mean). Whenever it changes, the reference attitude is
        estimated again with it (its samples on both sides of it are there by then; its error is a constant
        of the whole record) and the change is blended in over :data:`REFERENCE_BLEND_S`."""
        upto = self.lookahead.horizon_now_ns
        future_ns = max(self.lookahead.lead_ns - self.lookahead.latency_ns(), 0)
        chosen = choose_half_widths(self.telemetry, self.attitude.fields(upto), upto, future_ns,
                                    self.params.attitude_smoothing_s)
        if chosen is None:
            return
        self._smoothing_due_ns = stamp_ns + int(SMOOTHING_EVERY_S * 1e9)
        ref = self.ref
        if chosen == self.attitude.smoothing_s_by_field and (ref.refined is not None or ref.R_cam is None):
            return
        self.attitude.smoothing_s_by_field = chosen
        if ref.R_cam is not None:
            R, ok = self.attitude.at([ref.query_ns], upto)
            if ok[0]:
                ref.refined = (matrix_to_rotvec(ref.R_cam.T @ self.reference_attitude(stamp_ns)),
                               matrix_to_rotvec(ref.R_cam.T @ R[0]), stamp_ns)

    def reference_attitude(self, stamp_ns: int) -> np.ndarray:
        """R_cam of the reference, its latest estimate blended in linearly over :data:`REFERENCE_BLEND_S`."""
        ref = self.ref
        if ref.refined is None:
            return ref.R_cam
        r_from, r_to, since_ns = ref.refined
        a = min(max((stamp_ns - since_ns) / (REFERENCE_BLEND_S * 1e9), 0.0), 1.0)
        return ref.R_cam @ quat_to_matrix(rotvec_to_quat(r_from + a * (r_to - r_from)))

    def pose(self, stamp_ns: int) -> Pose | None:
        """The frame's pose from the telemetry up to its horizon; the reference's, from the first frame that has it."""
        horizon = self.lookahead.horizon_now_ns
        tq = self.lookahead.query_ns([stamp_ns])
        R, ok = self.attitude.at(tq, horizon)
        if not ok[0]:
            return None
        R = R[0]
        c, cok = self.telemetry.at("position_m", tq, horizon, self.position_smooth_ns)
        rng, rok = self.telemetry.at("range_m", tq, horizon, self.position_smooth_ns)
        ref = self.ref
        if ref.R_cam is None:  # telemetry reference: the first frame that has it, estimated as every frame is
            ref.R_cam, ref.query_ns = R, int(tq[0])
        R_ref = self.reference_attitude(stamp_ns)
        if ref.c_m is None and cok[0]:
            ref.c_m = self._reference_value("position_m", int(tq[0]), c[0])
        range_m = None
        if rok[0]:
            on_axis = self.beam.factors(self.telemetry, tq, R[None], R_ref @ self.depth.plane_normal_ref(), horizon,
                                        self.attitude.smooth_ns)[0]
            range_m = on_axis * float(rng[0, 0])
            if ref.range_m is None:
                ref.range_m = on_axis * float(self._reference_value("range_m", int(tq[0]), rng[0])[0])
        tau = R_ref.T @ (ref.c_m - c[0]) if (cok[0] and ref.c_m is not None) else None
        return Pose(R_ref.T @ R, tau, range_m)

    def _reference_value(self, name: str, t_ns: int, raw: np.ndarray) -> np.ndarray:
        """A position or range at the reference instant from a line through the last 0.1 s.

        Every later frame is measured against the reference, so its noise would be
        a constant error for the whole record (a 2 cm position sample: a constant
        parallax offset); the past 0.1 s of samples average it down. The attitude is
        not treated so (:meth:`pose`): its per-frame estimate, a local quadratic over
        +- ``attitude_smoothing_s``, is already averaged, and a line through the past
        0.1 s is bent by a hard-mounted camera's jitter (a constant tilt error, a
        keystone that the fixed points' similarity carries to the blade as a rotation).
        """
        grid = t_ns + np.arange(-REFERENCE_WINDOW_NS, 1, 10_000_000, dtype=np.int64)
        v, ok = self.telemetry.at(name, grid, self.lookahead.horizon_now_ns)
        return line_at_end(grid[ok], v[ok]) if ok.sum() >= 3 else raw

    def blade_depth_ref(self) -> float | None:
        """The blade's depth in the reference frame: its range on the optical axis, else ``blade_range_m``."""
        if self.ref.range_m is not None:
            return self.ref.range_m
        return self.params.blade_range_m or None

    def translation_similarity(self, pose: Pose | None, depth_factor: float, twist: bool = False) -> np.ndarray | None:
        """(log s, theta, tx, ty) about the pivot predicted by telemetry for a plane at
        depth_factor * blade depth, after de-rotation (``twist``: only the swing was removed,
        so theta is the camera's twist about the optical axis)."""
        z_blade = self.blade_depth_ref()
        if pose is None or z_blade is None:
            return None
        z = z_blade * depth_factor
        if pose.range_m is not None:
            tau_z = pose.range_m - z_blade
        elif pose.tau_m is not None:
            tau_z = pose.tau_m[2]
        else:
            tau_z = 0.0
        s = (z + tau_z) / z
        theta = 0.0
        if twist:
            T = pose.swing.T @ pose.rot_ref_from_i  # rotation about the optical axis
            theta = math.atan2(T[1, 0], T[0, 0])
        a = s * complex(math.cos(theta), math.sin(theta))
        K = self.intrinsics.K
        t_pp = np.zeros(2) if pose.tau_m is None else -K[[0, 1], [0, 1]] * pose.tau_m[:2] / z
        d = complex(*(self.ref.pivot - self.intrinsics.pp))
        shift = (a - 1.0) * d  # the same mapping about the pivot instead of the principal point
        return np.array([math.log(s), theta, t_pp[0] + shift.real, t_pp[1] + shift.imag])

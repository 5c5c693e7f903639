"""Drift compensation: blade-point tracks -> structural displacement in millimetres.

A hovering UAV moves the whole image: translation and range change of the
vehicle, roll/pitch/yaw of body and gimbal. Four ways of removing it are
offered (``DriftParams.mode``), each usable alone for comparison:

``fixed_point``
    The study's Eq. 1, d = (P_i - P_0) - (F_i - F_0), generalised to a
    per-frame similarity T_i (translation, in-plane rotation, scale) fitted
    robustly to the fixed points (``core.similarity``) and applied to the blade
    points: d_px = T_i(P_i) - P_0, i.e. the blade point mapped back into the
    first frame's geometry. With one fixed point T_i is a translation (Eq. 1).
    The scale of T_i is the adaptive scale factor ratio: S_i = L / ||F1_i - F2_i||
    (Eqs. 2-3) = S_0 / s_i, and d_mm = S_i (d_rel - d_uav) (Eq. 4) is computed as
    S_0 d_px in the first frame's geometry, which is the same number.
``highpass``
    d_mm = S_i * HP(P_i - P_0) with the causal 0.5 Hz elliptic high-pass of
    ``core.filters`` (the study's alternative to a fixed point).
``telemetry``
    The image drift predicted from the autopilot alone: the camera attitude
    R_cam = R_body R_gimbal R_mount M^T (M: body FLU -> optical) gives a
    de-rotation homography H_i = K R_rel_i^T K^-1 (R_rel_i = R_cam_i^T R_cam_0),
    the position change tau = R_cam_0^T (c_0 - c_i) over the range Z gives the
    remaining image translation -f tau_xy / Z and scale (Z + tau_z) / Z;
    mm/px S = Z / f from the rangefinder.
``fused`` (default)
    Telemetry de-rotation of the swing first (the part of R_rel that tilts the
    optical axis): it removes the perspective, keystone part of pan/tilt that a
    similarity cannot represent. The twist about the optical axis (roll, with
    a hard-mounted camera's jitter) is an in-plane rotation that the similarity
    represents exactly and the fixed points measure far better than an
    autopilot, so it is left in. Then the fixed-point similarity on the de-rotated
    points. Its scale and rotation (log s, theta about the fixed points'
    centroid) are each tracked by a constant-velocity Kalman filter whose
    white-acceleration q is learned on line from second differences of the
    measurements and whose r comes from the fixed-point noise and geometry
    (var theta = var log s = sigma^2 / sum |F - F_mean|^2): they are smoothed
    to their noise, which a lever arm of hundreds of pixels would amplify; the
    translation (tx, ty) is used as measured (Eq. 1), smoothing it only adds lag
    to a fast drift. The same filters run in ``fixed_point`` mode.
    Where the fixed points do not give a parameter (lost, or only one
    left: no scale and rotation; for scale and rotation once that lasts
    ``recovery_gap_s``, before which their filter's prediction carries them),
    the telemetry prediction carries it from where the filter was: pred_k + o_k, o_k = x_k - pred_k averaged over the last ~0.1 s
    with fixed points (the scale then follows the rangefinder, S = Z / f up to
    that offset). When the fixed points come back, the correction is blended in
    over ``recovery_s`` (an offset that decays exponentially), so the output has
    no step at loss or at recovery.

Parallax: the similarity is exact for points in the fixed points' plane. A
blade at depth Z_P in front of fixed points at Z_F = ``depth_ratio`` * Z_P
moves by f tau / Z_P, not f tau / Z_F, under UAV translation tau. In fused
mode, once the swing is de-rotated, the fixed points' similarity is made of
tau and the twist only, so it is carried to the blade's depth (translation
about the principal point and scale - 1 times ``depth_ratio``,
:meth:`DriftCompensator._blade_plane`): tau is taken from the fixed points,
not from the autopilot's position, whose centimetres of noise would enter
times (1 - 1/depth_ratio). S_0 = L / ||F1_0 - F2_0|| / depth_ratio. With
``depth_ratio`` = 1 (the study's assumption) nothing is added; 0 (the default)
measures it: the fixed points' depth from their known spacing, the blade's
from the rangefinder (:attr:`DriftCompensator.depth_ratio_measured`). The
de-rotation itself is exact at any depth.

Telemetry is taken at each frame stamp (+ ``telemetry_latency_s`` + the
estimated residual latency): the attitude from a local quadratic fit over
+- ``attitude_smoothing_s`` (:func:`local_quadratic`; white attitude noise was the
dominant error), positions and range from one over +- ``position_smoothing_s`` (their
noise is what a bridge through a fixed-point loss adds frame to frame: max error step
1.57 -> 0.94 mm in the bench's 5 s loss), relative to a reference pose: the first
frame's attitude estimated the same way, its position and range from a line through
the 0.1 s before it (one sample's noise would bias the whole record); the residual
latency is found by cross-correlating the frame-to-frame image motion of the
fixed points with the motion that the telemetry predicts for them, over a sliding
window (:meth:`DriftCompensator.estimate_latency`).

Look-ahead: a frame is compensated with the telemetry stamped up to its stamp +
``telemetry_lead_s`` (the horizon), never with later samples even if they are in
the buffer, so the result does not depend on when the samples arrived: offline,
in a lockstep replay and live (where the node holds a frame until telemetry past
its horizon has come) it is the same. Autopilot stamps are late (mavros ~10-40 ms;
the simulator 18 ms + jitter), so the sample *after* the query instant
stamp + latency is stamped up to one sample period (20 ms at 50 Hz) later still:
without look-ahead the query lies beyond the newest sample and a hard-mounted
camera's jitter is compensated with a stale attitude. If the total latency
exceeds the lead, the query lies beyond the horizon and the newest sample is held
(quality flag ``telemetry_beyond_lead``): raise the lead then.
"""
from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from bladevib_ros.core.filters import HighpassParams, StreamingHighpass
from bladevib_ros.core.settings import Setting, resolve
from bladevib_ros.core.similarity import Similarity, fit_similarity
from bladevib_ros.core.types import GIMBAL_FRAMES, DisplacementFrame, PointsConfig, TelemetrySample, TrackFrame
from bladevib_ros.errors import InputError

MODES = ("fixed_point", "highpass", "telemetry", "fused")
PLANE_NORMALS = ("hover", "reference")
RANGE_BEAMS = ("body", "camera")
REFERENCE_WINDOW_NS = 100_000_000  # position and range averaged into the reference pose
LATENCY_GRID_NS = 2_000_000  # the latency search's telemetry prediction is made on this grid ...
LATENCY_FIT_S = 0.1  # ... from local quadratic fits over +- this
LATENCY_AVERAGED = 5  # the applied latency is the median of this many confirmed estimates (one per latency_every_s)
ATTITUDE_HALF_WIDTHS_S = (0.05, 0.1, 0.15, 0.2, 0.3, 0.4)  # attitude_smoothing_auto chooses among these ...
SMOOTHING_HISTORY_S = 4.0  # ... once a field has this much of samples, from its newest SMOOTHING_WINDOW_S,
SMOOTHING_WINDOW_S = 30.0
SMOOTHING_EVERY_S = 4.0  # ... and again every this often
BEAM_MIN_COS = math.cos(math.radians(30.0))  # _beam_to_axis: a beam or axis further off the planes' normal is not carried
REFERENCE_BLEND_S = 1.0  # the reference attitude estimated again with the chosen smoothing is blended in over this

# body FLU -> camera optical (forward-looking camera): x_opt = -y_body, y_opt = -z_body, z_opt = x_body
FLU_TO_OPTICAL = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


class DriftError(InputError):
    """Invalid drift-compensation settings or inputs."""


@dataclass(frozen=True)
class DriftParams:
    mode: str = "fused"
    highpass: HighpassParams = HighpassParams()
    frame_rate_hz: float = 0.0  # for the high-pass design; 0: from the first frames' stamps
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)  # camera mount in body FLU (roll, pitch, yaw), before FLU->optical
    # fixed-point depth / blade depth; 1: same plane (the study's assumption); 0: measured, Z_F from the fixed
    # points' known spacing over the blade's range (DriftCompensator.depth_ratio)
    depth_ratio: float = 0.0
    # the direction depth_ratio is measured along (the planes' normal): "hover" the hover's mean view, "reference"
    # the first frame's optical axis (one sample of the wander). With edge points measured across their edges
    # (across_edges), hover measured better on every simulator session and the demo bag (docs/nodes/drift_compensator.md)
    plane_normal: str = "hover"
    blade_range_m: float = 0.0  # nominal blade depth when no rangefinder (0: unknown)
    # where the rangefinder's beam points: "body" the vehicle's forward axis (a MAVLink DISTANCE_SENSOR of
    # orientation NONE, mavlink_bridge's range_orientation 0), "camera" the optical axis (a gimbal payload's)
    range_beam: str = "body"
    fixed_noise_px: float = 0.05  # tracker noise of a fixed point (1 sigma)
    outlier_px: float = 1.0  # fixed point residual beyond which it is rejected (>= 3 fixed points)
    gate_sigma: float = 8.0  # Kalman innovation gate
    recovery_s: float = 1.0  # blend time constant after a lost measurement comes back
    recovery_gap_s: float = 0.2  # a gap at least this long counts as a loss
    telemetry_latency_s: float = 0.0  # telemetry stamps are late by this (known part)
    estimate_latency: bool = True
    max_latency_s: float = 0.25  # residual latency search range (+-)
    latency_window_s: float = 10.0  # the newest this much of fixed-point motion is correlated
    latency_min_window_s: float = 2.0  # the first estimate once this much has been seen
    latency_every_s: float = 1.0
    latency_min_corr: float = 0.9  # an estimate is applied only where the correlation peak is this high ...
    latency_agree_s: float = 0.01  # ... and within this of the estimate before it
    telemetry_timeout_s: float = 0.3  # largest telemetry gap / hold beyond the newest sample
    # telemetry used for a frame: stamped up to frame stamp + this. It must exceed the latency
    # (mavros 10-40 ms, the simulator 18 ms) + the longest sample period in use (50 ms for a
    # 20 Hz rangefinder, 20 ms for 50 Hz attitude) + stamp jitter, so that the samples on both
    # sides of the query instant are there; live, the node waits about this long for them
    # (added output latency).
    telemetry_lead_s: float = 0.1
    # attitude (body, gimbal) at the query instant from a local quadratic fit to the samples within
    # +- this (0: interpolated). The future side ends at the horizon: up to lead - latency of it.
    attitude_smoothing_s: float = 0.1
    # once SMOOTHING_HISTORY_S of attitude has come: per field, the half-width (ATTITUDE_HALF_WIDTHS_S) whose fit
    # predicts the samples best (DriftCompensator.attitude_smoothing_s_by_field); attitude_smoothing_s until then
    attitude_smoothing_auto: bool = True
    # position and range likewise (0: interpolated). They carry the drift through a fixed-point loss,
    # where their noise (and the alternation of interpolated and sampled instants at 20-30 Hz)
    # was frame-to-frame noise of the output; the UAV's translation is slow, so a wider fit costs little.
    position_smoothing_s: float = 0.25
    # scale and rotation of a frame from the filter's steps of up to this many later frames too (fixed-lag
    # Rauch-Tung-Striebel smoothing): the output comes this many frames late
    smoothing_lag_frames: int = 0

    def __post_init__(self):
        if self.mode not in MODES:
            raise DriftError(f"drift mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.plane_normal not in PLANE_NORMALS:
            raise DriftError(f"plane_normal must be one of {', '.join(PLANE_NORMALS)}, got {self.plane_normal!r}")
        if self.range_beam not in RANGE_BEAMS:
            raise DriftError(f"range_beam must be one of {', '.join(RANGE_BEAMS)}, got {self.range_beam!r}")
        if not self.depth_ratio >= 0:
            raise DriftError(f"depth_ratio must be positive (or 0: measured), got {self.depth_ratio}")
        if len(self.mount_rpy_deg) != 3:
            raise DriftError(f"mount_rpy_deg needs roll, pitch, yaw, got {list(self.mount_rpy_deg)}")
        if not self.telemetry_lead_s >= 0:
            raise DriftError(f"telemetry_lead_s must be 0 or more, got {self.telemetry_lead_s}")
        if not self.attitude_smoothing_s >= 0:
            raise DriftError(f"attitude_smoothing_s must be 0 or more, got {self.attitude_smoothing_s}")
        if not self.position_smoothing_s >= 0:
            raise DriftError(f"position_smoothing_s must be 0 or more, got {self.position_smoothing_s}")
        if not (isinstance(self.smoothing_lag_frames, int) and 0 <= self.smoothing_lag_frames <= 600):
            raise DriftError(f"smoothing_lag_frames must be a whole number in 0-600, got {self.smoothing_lag_frames!r}")


# ---------------------------------------------------------------- rotations (numpy, quaternions x, y, z, w)

_HP = HighpassParams()
_D = DriftParams()
SETTINGS = (
    Setting("mode", _D.mode, "drift removal: " + " | ".join(MODES)),
    Setting("highpass_order", _HP.order, "elliptic high-pass order", 1, 12),
    Setting("highpass_cutoff_hz", _HP.cutoff_hz, "high-pass cut-off (Hz)", 0.01, 50.0),
    Setting("highpass_stopband_db", _HP.stopband_db, "high-pass stop-band attenuation (dB)", 10.0, 200.0),
    Setting("highpass_ripple_db", _HP.ripple_db, "high-pass pass-band ripple (dB)", 0.001, 3.0),
    Setting("frame_rate_hz", _D.frame_rate_hz, "frame rate for the high-pass; 0 = from the stamps", 0.0, 10000.0),
    Setting("mount_rpy_deg", list(_D.mount_rpy_deg), "camera mount roll, pitch, yaw (deg) in body FLU before the FLU->optical axes"),
    Setting("depth_ratio", _D.depth_ratio, "fixed-point depth / blade depth (parallax); 1 = same plane; 0 = measured "
            "from reference_length_mm and the rangefinder (or blade_range_m)", 0.0, 100.0),
    Setting("plane_normal", _D.plane_normal, "direction depth_ratio is measured along: hover (mean view) | reference "
            "(first frame's optical axis)"),
    Setting("blade_range_m", _D.blade_range_m, "blade distance without a rangefinder; 0 = unknown", 0.0, 10000.0),
    Setting("range_beam", _D.range_beam, "rangefinder beam: body (the vehicle's forward axis, DISTANCE_SENSOR "
            "orientation NONE) | camera (along the optical axis, a gimbal payload's)"),
    Setting("fixed_noise_px", _D.fixed_noise_px, "fixed-point tracking noise (1 sigma px): sets the smoothing of scale and rotation", 1e-4, 10.0),
    Setting("recovery_s", _D.recovery_s, "blend time after lost fixed points come back (s)", 0.0, 60.0),
    Setting("telemetry_latency_s", _D.telemetry_latency_s, "known telemetry latency: its stamps are late by this (s)", -5.0, 5.0),
    Setting("estimate_latency", _D.estimate_latency, "estimate the residual latency by correlating with the fixed points"),
    Setting("telemetry_lead_s", _D.telemetry_lead_s, "a frame uses the telemetry stamped up to its stamp + this (s); "
            "> latency + one attitude sample period. The bag player in lockstep publishes telemetry this far ahead", 0.0, 0.3),
    Setting("attitude_smoothing_s", _D.attitude_smoothing_s, "half-width (s) of the local quadratic fit of the attitude "
            "at a frame's instant (white attitude noise); its future side ends at telemetry_lead_s - latency; 0 = off",
            0.0, 0.5),
    Setting("attitude_smoothing_auto", _D.attitude_smoothing_auto, "choose each attitude field's half-width by "
            "leave-one-out cross-validation once 4 s of it have come (a gimbal's smooth attitude takes more smoothing "
            "than a hard-mounted camera's jitter); attitude_smoothing_s until then and with false"),
    Setting("position_smoothing_s", _D.position_smoothing_s, "half-width (s) of the local quadratic fit of position and "
            "range at a frame's instant (they bridge a fixed-point loss); 0 = off", 0.0, 1.0),
    Setting("smoothing_lag_frames", _D.smoothing_lag_frames, "scale and rotation of a frame smoothed over this many "
            "later frames too (fixed-lag RTS smoother); the output comes that many frames late; 0 = causal", 0, 600),
)


def drift_params(values: Mapping) -> DriftParams:
    """DriftParams from ``drift_compensator``'s parameters (:data:`SETTINGS`)."""
    v = resolve(SETTINGS, values)
    return DriftParams(
        mode=v["mode"], highpass=HighpassParams(v["highpass_order"], v["highpass_cutoff_hz"], v["highpass_stopband_db"],
                                                v["highpass_ripple_db"]),
        frame_rate_hz=v["frame_rate_hz"], mount_rpy_deg=tuple(float(x) for x in v["mount_rpy_deg"]),
        depth_ratio=v["depth_ratio"], plane_normal=v["plane_normal"], blade_range_m=v["blade_range_m"],
        range_beam=v["range_beam"], fixed_noise_px=v["fixed_noise_px"],
        recovery_s=v["recovery_s"], telemetry_latency_s=v["telemetry_latency_s"], estimate_latency=v["estimate_latency"],
        telemetry_lead_s=v["telemetry_lead_s"], attitude_smoothing_s=v["attitude_smoothing_s"],
        attitude_smoothing_auto=v["attitude_smoothing_auto"], position_smoothing_s=v["position_smoothing_s"],
        smoothing_lag_frames=int(v["smoothing_lag_frames"]))


def _quat_matrix_tensor() -> np.ndarray:
    """T [3, 3, 4, 4] with R_ij = sum_ab T_ijab q_a q_b / |q|^2 for q = (x, y, z, w): the
    homogeneous form of the rotation matrix of a quaternion."""
    T = np.zeros((3, 3, 4, 4))
    x, y, z, w = range(4)
    for i, (a, b, c) in enumerate(((x, y, z), (y, z, x), (z, x, y))):  # diagonal: a^2 + w^2 - b^2 - c^2
        T[i, i, a, a] = T[i, i, w, w] = 1.0
        T[i, i, b, b] = T[i, i, c, c] = -1.0
    for i, j, (a, b), c in ((0, 1, (x, y), z), (1, 2, (y, z), x), (2, 0, (z, x), y)):  # 2 (ab -+ cw)
        T[i, j, a, b] = T[j, i, a, b] = 2.0
        T[i, j, c, w], T[j, i, c, w] = -2.0, 2.0
    return T


_QUAT_MATRIX = _quat_matrix_tensor()


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] of quaternions [..., 4] (x, y, z, w), normalised."""
    q = np.asarray(q, float)
    return np.einsum("ijab,...a,...b->...ij", _QUAT_MATRIX, q, q) / np.sum(q * q, axis=-1)[..., None, None]


# p q = L(p) q: the left-multiplication matrix of p = (x, y, z, w), as indices into p and signs
_QMUL_IDX = np.array([[3, 2, 1, 0], [2, 3, 0, 1], [1, 0, 3, 2], [0, 1, 2, 3]])
_QMUL_SIGN = np.array([[1.0, -1.0, 1.0, 1.0], [1.0, 1.0, -1.0, 1.0], [-1.0, 1.0, 1.0, 1.0], [-1.0, -1.0, -1.0, 1.0]])
_QCONJ = np.array([-1.0, -1.0, -1.0, 1.0])


def quat_left_matrix(p: np.ndarray, conjugate: bool = False) -> np.ndarray:
    """L(p) [..., 4, 4] with p q = L(p) q for quaternions (x, y, z, w) (``conjugate``: L(p*))."""
    return p[..., _QMUL_IDX] * (_QMUL_SIGN * _QCONJ[_QMUL_IDX] if conjugate else _QMUL_SIGN)


def quat_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton products p q [..., 4] of unit quaternions (x, y, z, w), broadcast (as scipy's
    ``Rotation.__mul__``, whose per-call overhead had dominated the drift stage)."""
    return np.einsum("...ij,...j->...i", quat_left_matrix(p), q)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors [..., 3] (angle <= pi) of unit quaternions [..., 4] (x, y, z, w):
    theta = 2 atan2(|v|, |w|), rotvec = sign(w) theta / sin(theta / 2) v (2 v at theta -> 0)."""
    v, w = q[..., :3], q[..., 3:]
    angle = 2.0 * np.arctan2(np.sqrt(np.sum(v * v, axis=-1, keepdims=True)), np.abs(w))
    scale = np.divide(angle, np.sin(0.5 * angle), out=np.full_like(angle, 2.0), where=angle > 1e-12)
    return np.copysign(scale, w) * v


def rotvec_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternions [..., 4] (x, y, z, w) of rotation vectors [..., 3] (exp map)."""
    angle = np.sqrt(np.sum(r * r, axis=-1, keepdims=True))
    scale = np.divide(np.sin(0.5 * angle), angle, out=np.full_like(angle, 0.5), where=angle > 1e-12)
    return np.concatenate([scale * r, np.cos(0.5 * angle)], axis=-1)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a rotation matrix below pi: theta / (2 sin theta) (R - R^T)^vee, theta from the trace."""
    axis = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = math.sqrt(float(axis @ axis))
    theta = math.atan2(s, 0.5 * (float(np.trace(R)) - 1.0))
    return axis * (theta / s) if s > 1e-12 else axis


def yaw_matrix(yaw_rad: np.ndarray) -> np.ndarray:
    """Rz(yaw) [n, 3, 3]."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    R = np.zeros((len(yaw_rad), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (REP-103 fixed-axis roll, pitch, yaw), radians."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def swing_from_axis(b: np.ndarray) -> np.ndarray:
    """Minimal rotation taking e_z to the unit vector b (Rodrigues)."""
    a = np.array([-b[1], b[0], 0.0])
    ax = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + ax + ax @ ax / (1.0 + float(b[2]))


def swing(R: np.ndarray) -> np.ndarray:
    """The part of rotation R that tilts the optical axis (swing-twist decomposition about z).

    R = R_swing R_twist with R_twist about z: the twist is an in-plane rotation of the
    image, which the fixed-point similarity represents exactly (and measures far more
    precisely than an autopilot), so only the swing needs the homography. Minimal rotation
    taking e_z to b = R e_z (Rodrigues): I + [a]x + [a]x^2 / (1 + c), a = e_z x b, c = e_z . b.
    """
    return swing_from_axis(R[:, 2])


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


def _quadratic_weights(t_ns: np.ndarray, q_ns: np.ndarray, half_width_ns: int,
                       future_ns: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The local quadratic's equivalent kernel at each query over the samples in [q - h, q + future]
    (future None: h): sample indices [n, m] (clipped), weights [n, m] (0 outside the window),
    ok [n] (at least 4 samples and one on each side of q), and each window's first index and end [n]."""
    future_ns = half_width_ns if future_ns is None else future_ns
    last = len(t_ns) - 1
    lo = np.searchsorted(t_ns, q_ns - half_width_ns, side="left")
    hi = np.searchsorted(t_ns, q_ns + future_ns, side="right")
    count = hi - lo
    width = int(max(count.max(initial=0), 1))
    idx = lo[:, None] + np.arange(width)
    mask = idx < hi[:, None]
    idx = np.minimum(idx, last)
    x = np.where(mask, (t_ns[idx] - q_ns[:, None]) / float(half_width_ns), 0.0)
    # samples on both sides: the oldest in the window at or before q, the newest at or after
    ok = (count >= 4) & (t_ns[np.minimum(lo, last)] <= q_ns) & (t_ns[np.maximum(hi - 1, 0)] >= q_ns)
    # c0 = sum_k w_k y_k with w = e_0^T G^-1 A^T (the equivalent kernel), G = A^T A = [S_(i+j)],
    # S_p = sum_k x_k^p: the first row of G^-1 by cofactors
    x2 = x * x
    s0, s1, s2, s3, s4 = count, x.sum(axis=1), x2.sum(axis=1), (x2 * x).sum(axis=1), (x2 * x2).sum(axis=1)
    g0, g1, g2 = s2 * s4 - s3 * s3, s2 * s3 - s1 * s4, s1 * s3 - s2 * s2
    det = s0 * g0 + s1 * g1 + s2 * g2
    w = mask * ((g0[:, None] + g1[:, None] * x + g2[:, None] * x2) / np.where(ok, det, 1.0)[:, None])
    return idx, w, ok, lo, hi


def local_quadratic(t_ns: np.ndarray, v: np.ndarray, q_ns: np.ndarray, half_width_ns: int,
                    rotation: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Local quadratic regression (uniform weights) of samples (t, v) at each query instant.

    v(t) ~ c0 + c1 x + c2 x^2, x = (t - q) / h, least squares over the samples with
    |t - q| <= h; the value is c0. Its equivalent kernel is K(x) = 3/8 (3 - 5 x^2) on
    [-1, 1] (second moment 0: a quadratic passes unbiased), so a rotation at frequency f
    keeps 1 - (2 pi f h)^4 / 280 of its amplitude (h = 0.1 s: 99.2 % at 2 Hz, where a local
    line keeps 76 %), while white noise is cut to sqrt(9 / (4 N)) of one sample's, N samples
    in the window (x0.45 at 50 Hz, x0.68 at 25 Hz; x0.50 at 50 Hz when the future side is
    cut to 0.082 s) (Savitzky & Golay 1964; Fan & Gijbels, *Local Polynomial
    Modelling and Its Applications*, 1996, ch. 3). ``rotation``: v are quaternions
    (x, y, z, w), fitted as rotation vectors log(R_ref^T R_k) relative to the sample
    nearest the query and mapped back, R_ref exp(c0).

    Returns (values [n, k], ok [n]); not ok (fewer than 4 samples, or none on one side of
    the query: no extrapolation) where the caller keeps its interpolation.
    """
    q_ns = np.asarray(q_ns, np.int64)
    idx, w, ok, _, hi = _quadratic_weights(t_ns, q_ns, half_width_ns)
    if not rotation:
        return np.einsum("nw,nwk->nk", w, v[idx]), ok
    # rotations: relative to the sample nearest q (the earlier of two as near)
    last = len(t_ns) - 1
    j = np.clip(np.searchsorted(t_ns, q_ns, side="right"), 1, last)
    after = (t_ns[j] - q_ns < q_ns - t_ns[j - 1]) & (j < hi)
    ref = v[np.where(after, j, j - 1)]  # [n, 4]
    y = quat_to_rotvec(np.einsum("nij,nwj->nwi", quat_left_matrix(ref, conjugate=True), v[idx]))  # log(R_ref^T R_k)
    return quat_multiply(ref, rotvec_to_quat(np.einsum("nw,nwk->nk", w, y))), ok


def loo_errors(t_ns: np.ndarray, q: np.ndarray, half_width_ns: int, future_ns: int, at: np.ndarray,
               axes: np.ndarray | None = None) -> np.ndarray:
    """Leave-one-out squared errors (rad^2, NaN where the fit is not ok) of the local quadratic fit of unit
    quaternions ``q`` at the samples ``at`` (indices), over [t_k - h, t_k + future]: each sample predicted
    from the others.

    For a linear smoother the fit without sample k at t_k is (yhat_k - L_kk y_k) / (1 - L_kk),
    L_kk the weight of sample k in its own fit, so its residual is (y_k - yhat_k) / (1 - L_kk)
    (Hastie, Tibshirani & Friedman, *The Elements of Statistical Learning*, 2009, eq. 7.52).
    Relative to sample k, y_k = log(R_k^T R_k) = 0 and the residual is -c0 / (1 - L_kk). For
    noise white with variance sigma^2 the expected error is sigma^2 + the fit's own mean squared
    error at t_k: minimised over h, it balances the fit's noise against its bias on the motion.
    ``axes`` [m, 3]: unit directions (in each sample's own frame) along which the rotation vector
    counts (None: all three).
    """
    tq = t_ns[at]
    idx, w, ok, lo, _ = _quadratic_weights(t_ns, tq, half_width_ns, future_ns)
    w_self = w[np.arange(len(at)), at - lo]
    y = quat_to_rotvec(np.einsum("nij,nwj->nwi", quat_left_matrix(q[at], conjugate=True), q[idx]))
    c0 = np.einsum("nw,nwk->nk", w, y)
    if axes is not None:
        c0 = c0 @ np.asarray(axes, float).T
    keep = ok & (w_self < 1.0)
    r = c0 / np.where(keep, 1.0 - w_self, 1.0)[:, None]
    return np.where(keep, np.sum(r * r, axis=1), np.nan)


def _significantly_better(errors: list[np.ndarray], options: list, default):
    """The option whose paired errors are lowest on average, if that is below the default's by more than
    two standard errors of the difference; else the default. A few seconds of samples scatter the
    leave-one-out means by about as much as neighbouring half-widths differ."""
    base = errors[options.index(default)]
    best, best_mean = default, 0.0
    for option, e in zip(options, errors):
        d = e - base
        d = d[np.isfinite(d)]
        if len(d) < 20:
            continue
        mean = float(np.mean(d))
        if mean + 2.0 * float(np.std(d)) / math.sqrt(len(d)) < 0.0 and mean < best_mean:
            best, best_mean = option, mean
    return best


def local_quadratic_one(t_ns: np.ndarray, v: np.ndarray, q_ns: int, half_width_ns: int,
                        rotation: bool = False) -> np.ndarray | None:
    """:func:`local_quadratic` at one instant (the same fit, scalar arithmetic where numpy's
    per-call overhead would dominate); None where that gives not ok."""
    lo = int(t_ns.searchsorted(q_ns - half_width_ns, side="left"))
    hi = int(t_ns.searchsorted(q_ns + half_width_ns, side="right"))
    if hi - lo < 4 or t_ns[lo] > q_ns or t_ns[hi - 1] < q_ns:
        return None
    x = (t_ns[lo:hi] - q_ns) / float(half_width_ns)
    s1 = s2 = s3 = s4 = 0.0
    for xk in x.tolist():
        x2 = xk * xk
        s1, s2, s3, s4 = s1 + xk, s2 + x2, s3 + x2 * xk, s4 + x2 * x2
    g0, g1, g2 = s2 * s4 - s3 * s3, s2 * s3 - s1 * s4, s1 * s3 - s2 * s2
    w = (g0 + (g1 + g2 * x) * x) / ((hi - lo) * g0 + s1 * g1 + s2 * g2)
    if not rotation:
        return w @ v[lo:hi]
    j = min(int(t_ns.searchsorted(q_ns, side="right")), len(t_ns) - 1)
    ref = v[j] if j < hi and t_ns[j] - q_ns < q_ns - t_ns[j - 1] else v[j - 1]
    c0 = w @ quat_to_rotvec(v[lo:hi] @ quat_left_matrix(ref, conjugate=True).T)
    return quat_multiply(ref, rotvec_to_quat(c0))


# ---------------------------------------------------------------- a constant measured many times

class GatedMean:
    """Mean of many noisy readings of one constant, readings far from their median left out.

    A reading enters the mean if |z - m| <= max(k * 1.4826 MAD, rel_floor * |m|), m the
    median of the readings so far and MAD their median absolute deviation (1.4826 MAD
    is the standard deviation of Gaussian noise). m and the mean are recomputed over
    the kept readings (the last ``keep``) at n = 1, 2, 4, ... and then every ``refresh``
    readings, so a wrong reading that came first is left out once the right ones
    outnumber it; in between a reading is judged against the last m. The median alone
    would do, but its noise is 1.25 times the mean's.
    """

    def __init__(self, k: float = 5.0, rel_floor: float = 0.01, keep: int = 36000, refresh: int = 256):
        self.k, self.rel_floor, self.keep, self.refresh = k, rel_floor, keep, refresh
        self._z = np.empty(keep)
        self.n = 0  # readings seen
        self.n_used = 0  # ... of which in the mean
        self._sum = 0.0
        self._median = self._gate = math.nan

    @property
    def mean(self) -> float | None:
        return self._sum / self.n_used if self.n_used else None

    def add(self, z: float) -> bool:
        """Adds one reading; returns whether it is in the mean (False: an outlier)."""
        self._z[self.n % self.keep] = z
        self.n += 1
        if self.n & (self.n - 1) == 0 or self.n % self.refresh == 0:
            self._recompute()
            return abs(z - self._median) <= self._gate
        if abs(z - self._median) > self._gate:
            return False
        self._sum += z
        self.n_used += 1
        return True

    def _recompute(self) -> None:
        z = self._z[:min(self.n, self.keep)]
        self._median = float(np.median(z))
        mad = float(np.median(np.abs(z - self._median)))
        self._gate = max(self.k * 1.4826 * mad, self.rel_floor * abs(self._median))
        used = z[np.abs(z - self._median) <= self._gate]
        self._sum, self.n_used = float(used.sum()), len(used)


# ---------------------------------------------------------------- per-parameter Kalman filter

class _CVKalman:
    """One similarity parameter: state (value, rate), white-acceleration model.

    The acceleration spectral density q is estimated from the second differences
    of the fixed-point measurements: E[d2^2] ~ (2/3) q dt^3 + 6 r.
    """

    def __init__(self, r_floor: float):
        self.x = None  # [value, rate]
        self.P = (0.0, 0.0, 0.0, 0.0)  # covariance P00, P01, P10, P11 (floats: 2x2 numpy costs more than its maths)
        self.q = None
        self._ms_d2 = None
        self._hist: list[float] = []  # the last three measurements
        self.r_floor = r_floor
        self.rejected = 0
        self.updates = 0  # the gate opens once q has been learned over ~1 s of frames
        self.modelled = False  # the last update was the model's (a Kalman update or a rejection)

    def predict(self, dt: float, hold_trend: bool) -> None:
        """x = F x, P = F P F^T + Q with F = [[1, dt], [0, 1]], Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]."""
        if self.x is None:
            return
        if hold_trend:
            self.x[1] = 0.0  # a trend is not extrapolated through a gap: telemetry carries it
        q = self.q if self.q is not None else 0.0
        p00, p01, p10, p11 = self.P
        f00, f01 = p00 + dt * p10, p01 + dt * p11  # first row of F P
        self.x = [self.x[0] + dt * self.x[1], self.x[1]]
        self.P = (f00 + f01 * dt + q * (dt ** 3 / 3), f01 + q * (dt ** 2 / 2),
                  p10 + p11 * dt + q * (dt ** 2 / 2), p11 + q * dt)

    def reset_history(self) -> None:
        self._hist.clear()

    def _learn_q(self, z: float, r: float, dt: float) -> None:
        self._hist.append(z)
        if len(self._hist) > 3:
            self._hist.pop(0)
        if len(self._hist) == 3 and dt > 0:
            d2 = self._hist[2] - 2 * self._hist[1] + self._hist[0]
            a = 0.02  # ~50-frame memory
            self._ms_d2 = d2 * d2 if self._ms_d2 is None else (1 - a) * self._ms_d2 + a * d2 * d2
            self.q = max(self._ms_d2 - 6 * r, 0.05 * r) / (2.0 / 3.0 * dt ** 3)

    def follow(self, value: float) -> None:
        """Take the value from elsewhere (telemetry bridging): no trend of its own."""
        self.x = [float(value), 0.0]

    def update(self, z: float, r: float, dt: float, gate: float, min_jump: float) -> tuple[float, bool]:
        """Measurement z (variance r): returns (value change made by the update, accepted).

        A measurement is rejected (at most 3 frames in a row) only if its innovation
        is both beyond ``gate`` sigma and larger than ``min_jump``: a fixed point that
        slipped, not a fast but real motion that the white-acceleration model
        under-predicts.
        """
        z, r = float(z), max(float(r), self.r_floor)
        self.modelled = False
        if self.x is None:
            self.x = [z, 0.0]
            self.P = (r, 0.0, 0.0, r)
            self._learn_q(z, r, dt)
            return 0.0, True
        self._learn_q(z, r, dt)
        p00, p01, p10, p11 = self.P
        if self.q is None or len(self._hist) < 3:
            # until q is known, follow the measurement
            change = z - self.x[0]
            self.x[0] = z
            self.P = (r, p01, p10, p11)
            return change, True
        s = p00 + r
        nu = z - self.x[0]
        self.updates += 1
        self.modelled = True
        if self.updates > 60 and nu * nu > gate * gate * s and abs(nu) > min_jump and self.rejected < 3:
            self.rejected += 1
            return 0.0, False
        self.rejected = 0
        k0, k1 = p00 / s, p10 / s
        self.x = [self.x[0] + k0 * nu, self.x[1] + k1 * nu]
        self.P = (p00 - k0 * p00, p01 - k0 * p01, p10 - k1 * p00, p11 - k1 * p01)
        return k0 * nu, True


def across_edges(d_px: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Blade displacements [n, 2] with each edge point's reduced to its across-edge part, (n.d) n.

    The tracker measures an edge point across its edge only. Along the edge its position is the
    fixed points' image similarity applied to the first frame (``core/tracker.py``), which has
    neither the parallax nor the keystone that this stage models. That error (2.2-2.5 % of the
    vertical drift on the demo bag, 1.6-2.6 px rms on the simulator's hard_mounted) would reach the
    measure axis through the edge's lean from it (2-6 deg there). A blade bends perpendicular to its
    axis, along which its edges run, so across the edge is the direction of its motion; what it
    does along the edge cannot be seen at an edge point. ``normal``: unit normals [n, 2] in the
    reference frame's image, NaN rows for points measured in 2-D (returned as they are).
    """
    edge = np.isfinite(normal).all(axis=1)
    if not edge.any():
        return d_px
    out = d_px.copy()
    n = normal[edge]
    out[edge] = np.einsum("ij,ij->i", n, d_px[edge])[:, None] * n
    return out


def _edge_normals(normal, n_points: int) -> np.ndarray | None:
    """``TrackFrame.edge_normal`` checked: [n_points, 2], each row a unit vector or NaN (None passes)."""
    if normal is None:
        return None
    a = np.asarray(normal, float)
    if a.shape != (n_points, 2):
        raise DriftError(f"track frame's edge normals have shape {a.shape}, expected ({n_points}, 2)")
    given = ~np.isnan(a).all(axis=1)
    if not np.all(np.abs(np.hypot(a[given, 0], a[given, 1]) - 1.0) < 1e-3):  # inf or a half-NaN row fails too
        raise DriftError("track frame has an edge normal that is not a unit vector (or NaN for a 2-D point)")
    return a


# ---------------------------------------------------------------- the compensator

@dataclass
class _Pose:
    rot_ref_from_i: np.ndarray | None  # R_rel^T: camera i -> reference camera orientation
    tau_m: np.ndarray | None  # camera displacement in reference camera axes (c_ref - c_i)
    range_m: float | None
    _swing: np.ndarray | None = field(default=None, repr=False)

    @property
    def swing(self) -> np.ndarray:
        """:func:`swing` of ``rot_ref_from_i`` (computed once: de-rotation and twist both use it)."""
        if self._swing is None:
            self._swing = swing(self.rot_ref_from_i)
        return self._swing


@dataclass
class _Reference:
    stamp_ns: int
    pts: np.ndarray  # [n, 2] reference positions of every point
    R_cam: np.ndarray | None = None
    query_ns: int | None = None  # the telemetry instant R_cam is of
    # R_cam^T R_cam' as rotation vectors, from and to, R_cam' estimated again with the chosen smoothing, and
    # the stamp from which the change is blended in
    refined: tuple[np.ndarray, np.ndarray, int] | None = None
    c_m: np.ndarray | None = None
    range_m: float | None = None


@dataclass
class _Step:
    """One frame of a scale or rotation filter (:class:`_CVKalman`): its state (value, rate) and
    covariance after the prediction, None where the state came from elsewhere (telemetry, a gap's
    dropped trend), the time step, and the state after the measurement."""

    prior: tuple[tuple[float, float], tuple[float, float, float, float]] | None
    dt: float
    post: tuple[tuple[float, float], tuple[float, float, float, float]]
    modelled: bool  # post is the model's (an update, a rejected measurement, a prediction alone)


def rts_smoothed(steps: list[_Step | None]) -> float:
    """The value of the first step's state given the later ones: Rauch-Tung-Striebel, backwards.

    For the constant-velocity model x_{m+1} = F x_m + w (F = [[1, dt], [0, 1]]) with the
    filter's posteriors (x_m, P_m) and predictions (x^-_{m+1}, P^-_{m+1}),

        x^s_m = x_m + C_m (x^s_{m+1} - x^-_{m+1}),   C_m = P_m F^T (P^-_{m+1})^-1,

    from x^s_n = x_n at the newest step the chain reaches without a break (a step without a
    prior or whose state is not the model's). H. E. Rauch, F. Tung, C. T. Striebel, AIAA J. 3 (8), 1965.
    """
    end = 0
    while (steps[0].modelled and end + 1 < len(steps) and (nxt := steps[end + 1]) is not None
           and nxt.prior is not None and nxt.modelled):
        end += 1
    xs = np.array(steps[end].post[0])
    for m in range(end - 1, -1, -1):
        (x_pred, (a, b, c, d)), dt = steps[m + 1].prior, steps[m + 1].dt
        p00, p01, p10, p11 = steps[m].post[1]
        pf = np.array([[p00 + p01 * dt, p01], [p10 + p11 * dt, p11]])  # P_m F^T
        inv = np.array([[d, -b], [-c, a]]) / (a * d - b * c)
        xs = np.array(steps[m].post[0]) + pf @ inv @ (xs - np.array(x_pred))
    return float(xs[0])


@dataclass
class _Unfinished:
    """A frame measured but not yet output (``smoothing_lag_frames``): what :meth:`DriftCompensator._finish`
    needs to turn its similarity into displacements."""

    stamp_ns: int
    x: np.ndarray | None  # the fixed points' plane similarity (log s, theta, tx, ty); None: d_px is final
    ratio: float | None  # carried to the blade's plane with this depth ratio (None: not carried)
    q_blade: np.ndarray | None  # the blade points, de-rotated
    d_px: np.ndarray | None
    scale: float
    steps: list  # scale's and rotation's _Step (or None), empty in the modes without those filters
    blade: np.ndarray  # the blade points as tracked
    blade_ok: np.ndarray
    normals: np.ndarray | None  # the blade points' edge normals
    mm_per_px_ref: float
    flags: dict


@dataclass
class _LatencyBuf:
    stamps: list = field(default_factory=list)
    fixed_t: list = field(default_factory=list)  # raw fixed-point similarity translation [2]
    appended: int = 0  # frames ever appended (the window drops the oldest)


class DriftCompensator:
    """Per-frame drift compensation (causal). See the module docstring for the maths.

    ``camera``: a ``core.camera.CameraModel`` (or anything with a 3x4 ``P``):
    the rectified camera matrix, since tracks are in rectified pixels.
    """

    def __init__(self, points: PointsConfig, camera, params: DriftParams = DriftParams()):
        self.points = points
        self.params = params
        P = np.asarray(camera.P, float).reshape(3, 4)
        self.K = P[:, :3].copy()
        self.K_inv = np.linalg.inv(self.K)
        self.f_px = float(0.5 * (self.K[0, 0] + self.K[1, 1]))
        self.pp = self.K[:2, 2].copy()
        self.mount = rpy_to_matrix(*np.radians(params.mount_rpy_deg)) @ FLU_TO_OPTICAL.T
        self.telemetry = TelemetryBuffer(params.telemetry_timeout_s)
        self.fixed_idx = np.array([i for i, p in enumerate(points.points) if p.is_fixed], int)
        self.blade_idx = np.array([i for i, p in enumerate(points.points) if not p.is_fixed], int)
        self.blade_ids = [points.points[i].id for i in self.blade_idx]
        self.latency_s = 0.0  # estimated residual latency
        self.latency_corr = float("nan")
        self._ref: _Reference | None = None
        self._pivot = None
        self._lever_px = 1.0
        self._last_ns = None
        self._last_pose: _Pose | None = None
        self._kf = None
        self._offset = np.zeros(4)
        self._tel_offset = np.full(4, np.nan)  # filter state - telemetry prediction, per parameter
        self._gap_s = np.zeros(4)
        self._hp: StreamingHighpass | None = None
        self._hp_pending: list = []
        self._hp_scale = 1.0
        self._lat = _LatencyBuf()
        self._last_latency_ns = None
        self._latency_previous = math.inf  # the last estimate, applied or not
        self._latency_confirmed: deque[float] = deque(maxlen=LATENCY_AVERAGED)
        self._latency_cache: dict[bool, tuple] = {}  # by translation: see _cached_fixed_motion
        self._latency_rows: dict[bool, tuple] = {}  # by translation: see estimate_latency
        self.lead_ns = int(round(params.telemetry_lead_s * 1e9))
        self.smooth_ns = int(round(params.attitude_smoothing_s * 1e9))
        self.attitude_smoothing_s_by_field: dict[str, float] = {}  # chosen (attitude_smoothing_auto)
        self._smoothing_auto = params.attitude_smoothing_auto and self.smooth_ns > 0
        self._smoothing_due_ns: int | None = None  # the next choice (None: once there is history enough)
        self.position_smooth_ns = int(round(params.position_smoothing_s * 1e9))
        self._horizon_ns: int | None = None  # newest telemetry stamp the current frame may use
        self.frames = 0
        self._range_outliers_seen = 0  # TelemetryBuffer.range_outliers at the last frame
        self._unfinished: deque[_Unfinished] = deque()  # measured, waiting for smoothing_lag_frames later ones

    @property
    def last_stamp_ns(self) -> int | None:
        """Stamp of the last frame processed (None before the first)."""
        return self._last_ns

    # -------------------------------------------------------------- telemetry

    def add_telemetry(self, sample: TelemetrySample) -> None:
        self.telemetry.add(sample)

    def camera_attitude(self, stamps_ns, upto_ns: int | None = None, half_width_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Camera (optical) attitude in ENU at each stamp, and which stamps have it
        (from the telemetry stamped up to ``upto_ns``, all if None).

        With a gimbal, R_cam = R_gimbal R_mount M^T where R_gimbal comes from the frame
        the gimbal reports in: ``map`` as is; ``base_stabilized`` (roll/pitch to the
        horizon, yaw to the heading) as Rz(psi_body) R_g, with the vehicle heading psi
        interpolated at the same stamp, so that neither the body's roll/pitch noise nor
        the age of its last sample enters a stabilised camera's attitude; ``base_link``
        as R_body R_g. Each attitude field from the local quadratic fit of
        :meth:`TelemetryBuffer.at` over +- ``half_width_ns`` (None: the field's chosen half-width,
        :attr:`attitude_smoothing_s_by_field`, else ``attitude_smoothing_s``).
        """
        def field(name):
            if half_width_ns is not None:
                half_ns = half_width_ns
            elif name in self.attitude_smoothing_s_by_field:
                half_ns = int(round(self.attitude_smoothing_s_by_field[name] * 1e9))
            else:
                half_ns = self.smooth_ns
            return self._rotations(name, stamps_ns, upto_ns, half_ns)

        source = self._attitude_source(upto_ns)
        gimbal = self.telemetry.GIMBAL_FIELDS
        if source == "map":
            R, ok = field(gimbal["map"])
            return R @ self.mount, ok
        R, ok = field("orientation")
        if source == "base_stabilized":
            g, gok = field(gimbal["base_stabilized"])
            R, ok = yaw_matrix(np.arctan2(R[:, 1, 0], R[:, 0, 0])) @ g, ok & gok
        elif source == "base_link":
            g, gok = field(gimbal["base_link"])
            R, ok = R @ g, ok & gok
        return R @ self.mount, ok

    def _rotations(self, name: str, stamps_ns, upto_ns: int | None, half_width_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """An attitude field's rotation matrices at the stamps (identity where it has none) and which have one."""
        q, ok = self.telemetry.at(name, stamps_ns, upto_ns, half_width_ns)
        return quat_to_matrix(np.where(ok[:, None], q, [0, 0, 0, 1.0])), ok

    def _attitude_source(self, upto_ns: int | None) -> str | None:
        """The gimbal frame that the camera attitude comes from (None: the body's, no gimbal)."""
        for frame in ("map", "base_stabilized", "base_link"):
            if self.telemetry.has(self.telemetry.GIMBAL_FIELDS[frame], upto_ns):
                return frame
        return None

    def _attitude_fields(self, upto_ns: int | None) -> dict[str, np.ndarray]:
        """The attitude fields :meth:`camera_attitude` combines, each with the axes [m, 3] of its rotations
        that reach the de-rotation: those that swing the optical axis (its twist about it is left to the fixed
        points), and with a stabilised gimbal only the body's heading."""
        o = self.mount[:, 2]  # the optical axis in the body's (gimbal's) axes
        a = np.cross(o, [1.0, 0.0, 0.0] if abs(o[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        swing_axes = np.array([a, np.cross(o, a)])
        source = self._attitude_source(upto_ns)
        gimbal = {} if source is None else {self.telemetry.GIMBAL_FIELDS[source]: swing_axes}
        if source == "map":
            return gimbal
        return {"orientation": np.array([[0.0, 0.0, 1.0]]) if source == "base_stabilized" else swing_axes, **gimbal}

    def _choose_attitude_smoothing(self, stamp_ns: int) -> None:
        """Each attitude field's half-width among :data:`ATTITUDE_HALF_WIDTHS_S`: the one whose fit predicts
        the field's own samples best, leave-one-out (:func:`loo_errors`), over its newest
        :data:`SMOOTHING_WINDOW_S` up to the horizon, with the future side the frames get (lead - latency),
        if it does so significantly better than ``attitude_smoothing_s`` (:func:`_significantly_better`).

        White attitude noise calls for a wide fit, the camera's own motion for a narrow one: a gimbal
        holds the camera's attitude smooth, a hard-mounted camera jitters at 0.5-2 Hz with the body.
        Chosen once every field has :data:`SMOOTHING_HISTORY_S` of samples and again every
        :data:`SMOOTHING_EVERY_S` (the evidence grows with the record; a choice changes the frames' noise,
        not their mean). Whenever it changes, the reference attitude is estimated again with it (its
        samples on both sides of it are there by then; its error is a constant of the whole record) and
        the change is blended in over :data:`REFERENCE_BLEND_S`.
        """
        upto = self._horizon_ns
        future_ns = max(self.lead_ns - int(round((self.params.telemetry_latency_s + self.latency_s) * 1e9)), 0)
        default = self.params.attitude_smoothing_s
        widths_s = sorted({*ATTITUDE_HALF_WIDTHS_S, default})
        widths_ns = [int(round(h * 1e9)) for h in widths_s]
        chosen = {}
        for name, axes in self._attitude_fields(upto).items():
            t, q = self.telemetry.samples(name, upto)
            if len(t) < 20 or t[-1] - t[0] < SMOOTHING_HISTORY_S * 1e9:
                return
            at = np.nonzero((t >= max(t[0] + widths_ns[-1], t[-1] - int(SMOOTHING_WINDOW_S * 1e9)))
                            & (t <= t[-1] - future_ns))[0]
            chosen[name] = _significantly_better(
                [loo_errors(t, q, h, min(h, future_ns), at, axes) for h in widths_ns], widths_s, default)
        self._smoothing_due_ns = stamp_ns + int(SMOOTHING_EVERY_S * 1e9)
        ref = self._ref
        if chosen == self.attitude_smoothing_s_by_field and (ref.refined is not None or ref.R_cam is None):
            return
        self.attitude_smoothing_s_by_field = chosen
        if ref.R_cam is not None:
            R, ok = self.camera_attitude([ref.query_ns], upto)
            if ok[0]:
                ref.refined = (matrix_to_rotvec(ref.R_cam.T @ self._reference_attitude(stamp_ns)),
                               matrix_to_rotvec(ref.R_cam.T @ R[0]), stamp_ns)

    def _reference_attitude(self, stamp_ns: int) -> np.ndarray:
        """R_cam of the reference, its latest estimate blended in linearly over :data:`REFERENCE_BLEND_S`."""
        ref = self._ref
        if ref.refined is None:
            return ref.R_cam
        r_from, r_to, since_ns = ref.refined
        a = min(max((stamp_ns - since_ns) / (REFERENCE_BLEND_S * 1e9), 0.0), 1.0)
        return ref.R_cam @ quat_to_matrix(rotvec_to_quat(r_from + a * (r_to - r_from)))

    def _query_ns(self, stamp_ns) -> np.ndarray:
        """Telemetry instant of a frame stamp: + known and estimated latency. Beyond the
        horizon (stamp + ``telemetry_lead_s``) the newest sample before it is held."""
        lat = self.params.telemetry_latency_s + self.latency_s
        return np.asarray(stamp_ns, np.int64) + int(round(lat * 1e9))

    def _at(self, name: str, stamps_ns) -> tuple[np.ndarray, np.ndarray]:
        """A telemetry field as this frame may see it: samples up to its horizon."""
        return self.telemetry.at(name, stamps_ns, self._horizon_ns)

    def _pose(self, stamp_ns: int) -> _Pose | None:
        tq = self._query_ns([stamp_ns])
        R, ok = self.camera_attitude(tq, self._horizon_ns)
        if not ok[0]:
            return None
        R = R[0]
        c, cok = self.telemetry.at("position_m", tq, self._horizon_ns, self.position_smooth_ns)
        rng, rok = self.telemetry.at("range_m", tq, self._horizon_ns, self.position_smooth_ns)
        ref = self._ref
        if ref.R_cam is None:  # telemetry reference: the first frame that has it, estimated as every frame is
            ref.R_cam, ref.query_ns = R, int(tq[0])
        R_ref = self._reference_attitude(stamp_ns)
        if ref.c_m is None and cok[0]:
            ref.c_m = self._reference_value("position_m", int(tq[0]), c[0])
        range_m = None
        if rok[0]:
            on_axis = self._beam_to_axis(tq, R[None], R_ref @ self._plane_normal_ref(), self._horizon_ns, self.smooth_ns)[0]
            range_m = on_axis * float(rng[0, 0])
            if ref.range_m is None:
                ref.range_m = on_axis * float(self._reference_value("range_m", int(tq[0]), rng[0])[0])
        tau = R_ref.T @ (ref.c_m - c[0]) if (cok[0] and ref.c_m is not None) else None
        return _Pose(R_ref.T @ R, tau, range_m)

    def _beam_to_axis(self, stamps_ns, R_cam: np.ndarray, n: np.ndarray, upto_ns: int | None,
                      half_width_ns: int) -> np.ndarray:
        """Factors [n] that carry rangefinder readings from its beam to the camera's optical axis.

        A ray of direction u from the camera meets a plane of unit normal n at distance D after
        D / (u . n), so a reading rho along the beam b is the depth rho (b . n) / (a . n) along the
        optical axis a (``R_cam`` [n, 3, 3], camera optical -> ENU; n in ENU), the depth the planes
        are modelled by. With ``range_beam`` body, b is the
        vehicle's forward axis: it leans from a by the hover's pitch and roll, which a gimbal keeps
        off the camera, and by a hard mount's angles. At 1.5 deg the reading is 0.034 % long, and
        the measured depth ratio (:attr:`depth_ratio_measured`) carries that to the displacement
        as a gain and times the fixed points' drift (up to 160 px at 2.5 m). Without the body's
        attitude, or with the beam or the axis more than 30 deg off the normal (it would not meet the
        blade where the plane model has it: a wrong ``mount_rpy_deg``), a reading is taken as it is.
        The beam's offset from the camera (centimetres) is not modelled.
        """
        ones = np.ones(len(R_cam))
        if self.params.range_beam == "camera":
            return ones
        R_body, ok = self._rotations("orientation", stamps_ns, upto_ns, half_width_ns)
        forward = R_body[:, :, 0]  # body FLU x in ENU
        b_n, a_n = forward @ n, R_cam[:, :, 2] @ n
        return np.where(ok & (np.minimum(b_n, a_n) > BEAM_MIN_COS), b_n / np.where(a_n > 0, a_n, 1.0), ones)

    def _plane_normal_ref(self) -> np.ndarray:
        """The planes' unit normal in the reference camera's axes (``plane_normal``): the hover's mean
        optical axis so far (:meth:`_depth_ratio`), else the reference's own."""
        g = self._hover
        if self.params.plane_normal == "hover" and g["n_axis"]:
            return g["axis"] / math.sqrt(float(g["axis"] @ g["axis"]))
        return np.array([0.0, 0.0, 1.0])

    def _reference_grid(self, t_ns: int) -> np.ndarray:
        return t_ns + np.arange(-REFERENCE_WINDOW_NS, 1, 10_000_000, dtype=np.int64)

    @staticmethod
    def _line_at_end(t_ns: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Least-squares line through v [n, k] over t, evaluated at the last t."""
        if len(t_ns) < 3:
            return v[-1]
        x = (t_ns - t_ns[-1]) / 1e9
        A = np.column_stack([np.ones_like(x), x])
        return np.linalg.lstsq(A, v, rcond=None)[0][0]

    def _reference_value(self, name: str, t_ns: int, raw: np.ndarray) -> np.ndarray:
        """A position or range at the reference instant from a line through the last 0.1 s.

        Every later frame is measured against the reference, so its noise would be
        a constant error for the whole record (a 2 cm position sample: a constant
        parallax offset); the past 0.1 s of samples average it down. The attitude is
        not treated so (:meth:`_pose`): its per-frame estimate, a local quadratic over
        +- ``attitude_smoothing_s``, is already averaged, and a line through the past
        0.1 s is bent by a hard-mounted camera's jitter (a constant tilt error, a
        keystone that the fixed points' similarity carries to the blade as a rotation).
        """
        grid = self._reference_grid(t_ns)
        v, ok = self._at(name, grid)
        return self._line_at_end(grid[ok], v[ok]) if ok.sum() >= 3 else raw

    def _derotate(self, pts: np.ndarray, R: np.ndarray | None) -> np.ndarray:
        if R is None:
            return pts
        H = self.K @ R @ self.K_inv
        h = np.column_stack([pts, np.ones(len(pts))]) @ H.T
        return h[:, :2] / h[:, 2:3]

    def _blade_depth_ref(self) -> float | None:
        if self._ref.range_m is not None:
            return self._ref.range_m
        return self.params.blade_range_m or None

    def _translation_similarity(self, pose: _Pose | None, depth_factor: float, twist: bool = False) -> np.ndarray | None:
        """(log s, theta, tx, ty) about the pivot predicted by telemetry for a plane at
        depth_factor * blade depth, after de-rotation (``twist``: only the swing was removed,
        so theta is the camera's twist about the optical axis)."""
        z_blade = self._blade_depth_ref()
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
        t_pp = np.zeros(2) if pose.tau_m is None else -self.K[[0, 1], [0, 1]] * pose.tau_m[:2] / z
        d = complex(*(self._pivot - self.pp))
        shift = (a - 1.0) * d  # the same mapping about the pivot instead of the principal point
        return np.array([math.log(s), theta, t_pp[0] + shift.real, t_pp[1] + shift.imag])

    # -------------------------------------------------------------- latency

    def _maybe_estimate_latency(self, stamp_ns: int) -> None:
        p = self.params
        if not p.estimate_latency or len(self._lat.stamps) < 20:
            return
        if self._last_latency_ns is not None and stamp_ns - self._last_latency_ns < p.latency_every_s * 1e9:
            return
        if (self._lat.stamps[-1] - self._lat.stamps[0]) < p.latency_min_window_s * 1e9:
            return
        self._last_latency_ns = stamp_ns
        lat, corr = self.estimate_latency(attitude_only=True)
        if not corr >= p.latency_min_corr:  # the attitude does not explain the fixed points' motion: add the translation
            lat, corr = self.estimate_latency()
        self.latency_corr = corr
        previous, self._latency_previous = self._latency_previous, lat
        # a wrong latency is worse than none: only a clear peak, confirmed by the estimate before;
        # applied as the median of the last confirmed ones (one search scatters by +-2.5 ms on hard_mounted,
        # and can lock on a peak one frame period off)
        if corr >= p.latency_min_corr and abs(lat - previous) <= p.latency_agree_s:
            self._latency_confirmed.append(lat)
            self.latency_s = float(np.median(self._latency_confirmed))

    def estimate_latency(self, attitude_only: bool = False) -> tuple[float, float]:
        """Residual telemetry latency (s) and the peak correlation.

        Correlates the image velocity of the fixed points (raw similarity
        translation, px) with the velocity that telemetry attitude and position
        (not with ``attitude_only``) predict for their centroid, over lags of
        +- ``max_latency_s`` in 2 ms steps. Both are smoothed over 0.1 s (moving
        average) and differenced over 0.1 s (the hover's slow wander would flatten
        the peak); parabolic refinement of the peak.

        :meth:`update` uses the attitude alone where it explains the motion
        (correlation >= ``latency_min_corr``: a hard-mounted camera), since
        position and range add their noise (the simulator's: 2 cm, 3 cm) to the
        prediction: hard_mounted, 18 ms true, 15-17 ms with them, 16-21 ms (mean
        18.4) without. Otherwise (a gimbal: the image moves with the UAV's
        translation) with position and range.

        The prediction is made once, on a 2 ms grid, from local quadratic fits
        (:func:`local_quadratic`, +- :data:`LATENCY_FIT_S`) of every telemetry field,
        and each lag interpolates that grid. Linearly interpolated 20-50 Hz samples
        instead have a noise power that depends on the lag's phase against the
        samples (between two samples it is averaged, at one it is not), which moves
        the correlation peak: with the simulator's 3 cm, 20 Hz range and 2 cm
        position noise, 12 ms for a true 18 ms on hard_mounted. A local fit over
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
        pred, ok = self._cached_fixed_motion(grid, translation)
        final_ns = self._latency_cache[translation][4]
        step = LATENCY_GRID_NS / 1e9  # the prediction is smooth at this scale
        lag_steps = np.arange(-(max_ns // LATENCY_GRID_NS), max_ns // LATENCY_GRID_NS + 1)
        lags = lag_steps * step
        # Every lag is a whole number of grid steps, so each frame's interpolation weight is the same at
        # every lag: all lags at once, [lag, frame] grid indices (within the grid by its construction).
        # A row's products with the measured velocity (per lag) stay the same in later searches once the
        # prediction it uses is final (see _cached_fixed_motion): those are kept, by the row's first frame.
        key = (self._latency_cache[translation][0], width, base_ns, max_ns)
        first_frame = self._lat.appended - len(stamps)  # count of frames before this window's first
        rows = len(meas)
        kept = self._latency_rows.get(translation)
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
        self._latency_rows[translation] = (key, first_frame, *(part[:final] for part in parts))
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

    def _cached_fixed_motion(self, grid_ns: np.ndarray, translation: bool) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_predicted_fixed_motion` on the latency grid, reusing the values that cannot change.

        The grid is made of multiples of :data:`LATENCY_GRID_NS`, so successive
        searches share most of it. A value at t depends on the samples within
        +- :data:`LATENCY_FIT_S` of t that are stamped up to the horizon; once
        t + LATENCY_FIT_S is at or before the newest sample of every field in use
        (and the horizon), later telemetry, which arrives in stamp order, falls
        outside its window. Computing only the rest cut the search's cost ~10x
        (it had been 2/3 of the drift stage's time).
        """
        ref = self._ref
        key = (translation, ref.stamp_ns, ref.c_m is not None, ref.range_m is not None)
        pred = np.zeros((len(grid_ns), 2))
        ok = np.zeros(len(grid_ns), bool)
        todo = np.ones(len(grid_ns), bool)
        cached = self._latency_cache.get(translation)
        if cached is not None and cached[0] == key:
            _, start_ns, c_pred, c_ok, final_ns = cached
            k = (grid_ns - start_ns) // LATENCY_GRID_NS
            hit = (k >= 0) & (k < len(c_pred)) & (grid_ns <= final_ns)
            pred[hit], ok[hit] = c_pred[k[hit]], c_ok[k[hit]]
            todo = ~hit
        if todo.any():
            pred[todo], ok[todo] = self._predicted_fixed_motion(grid_ns[todo], translation)
        fields = [f for f in self.telemetry.FIELDS if self.telemetry.has(f, self._horizon_ns)
                  and (translation or f.endswith("orientation"))]
        newest = [min(self.telemetry.newest_ns(f), self._horizon_ns) for f in fields]  # update() set the horizon
        final_ns = (min(newest) if newest else int(grid_ns[0])) - int(LATENCY_FIT_S * 1e9)
        self._latency_cache[translation] = (key, int(grid_ns[0]), pred, ok, final_ns)
        return pred, ok

    def _predicted_fixed_motion(self, grid_ns: np.ndarray, translation: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The raw similarity translation [n, 2] (px) that telemetry predicts at ``grid_ns``
        (stamps of the telemetry clock), and where it can: minus the motion of the image of
        the reference pivot, through the attitude and (``translation``, with range and
        position) the translation over the fixed points' depth (-f tau / Z_F, scale about
        the pivot)."""
        fit_ns = int(LATENCY_FIT_S * 1e9)
        R, ok = self.camera_attitude(grid_ns, self._horizon_ns, half_width_ns=fit_ns)
        Rrel = np.einsum("ji,njk->nik", self._ref.R_cam, R)  # R_ref^T R_i: camera i -> ref
        H = self.K @ np.transpose(Rrel, (0, 2, 1)) @ self.K_inv  # ref -> camera i
        h = H @ np.append(self._pivot, 1.0)
        pred = -(h[:, :2] / h[:, 2:3])
        z_blade = self._blade_depth_ref()
        if translation and z_blade is not None and self._ref.c_m is not None and self.telemetry.has("position_m", self._horizon_ns):
            c, cok = self.telemetry.at("position_m", grid_ns, self._horizon_ns, fit_ns)
            ok &= cok
            tau = (self._ref.c_m - np.where(cok[:, None], c, self._ref.c_m)) @ self._ref.R_cam
            # measured, the fixed points' own depth: constant, as the cached predictions need (_cached_fixed_motion)
            z_f = self._z_fixed_m if self.params.depth_ratio == 0.0 and self._z_fixed_m else z_blade * self.depth_ratio
            tau_z = tau[:, 2]
            if self._ref.range_m is not None:
                rng, rok = self.telemetry.at("range_m", grid_ns, self._horizon_ns, fit_ns)
                # the reference's optical axis for the normal: the cached predictions must not change with the
                # hover's mean (_cached_fixed_motion); the latency is found from changes, which it does not move
                rng_m = rng[:, 0] * self._beam_to_axis(grid_ns, R, self._ref.R_cam[:, 2], self._horizon_ns, fit_ns)
                tau_z = np.where(rok, rng_m - z_blade, tau_z)
            s = (z_f + tau_z) / z_f
            pred = pred - self.f_px * tau[:, :2] / z_f + (s - 1.0)[:, None] * (self._pivot - self.pp)
        return pred, ok

    # -------------------------------------------------------------- scale

    def _reference_mm_per_px(self) -> tuple[float, str]:
        pts = self.points
        if pts.mm_per_px is not None:
            return pts.mm_per_px, "points_mm_per_px"
        fixed_ok = pts.reference_length_mm is not None and len(self.fixed_idx) >= 2
        z = self._blade_depth_ref()
        range_ok = z is not None
        order = ("range", "fixed") if self.params.mode == "telemetry" else ("fixed", "range")
        for source in order:
            if source == "fixed" and fixed_ok:
                f1, f2 = self._ref.pts[self.fixed_idx[:2]]
                # Eq. 2: S = L / ||F1 - F2|| at the fixed points' depth, scaled to the blade's
                return pts.reference_length_mm / float(np.hypot(*(f1 - f2))) / self.depth_ratio, "fixed"
            if source == "range" and range_ok:
                return 1000.0 * z / self.f_px, "range"  # Z / f
        return float("nan"), "none"

    # -------------------------------------------------------------- per frame

    def _init_reference(self, tracks: TrackFrame) -> None:
        spec = np.array([[p.x, p.y] for p in self.points.points])
        pts = np.column_stack([tracks.x, tracks.y])
        ref_pts = np.where((tracks.valid & np.isfinite(pts).all(axis=1))[:, None], pts, spec)
        self._ref = _Reference(int(tracks.stamp_ns), ref_pts)
        anchor = self.fixed_idx if len(self.fixed_idx) else self.blade_idx
        self._pivot = ref_pts[anchor].mean(axis=0)
        self._lever_px = max(float(np.max(np.hypot(*(ref_pts - self._pivot).T))), 1.0)  # px per unit of log s / theta
        floor = (1e-4 * self.params.fixed_noise_px) ** 2
        self._kf = [_CVKalman(floor), _CVKalman(floor), _CVKalman(floor), _CVKalman(floor)]
        self._hover = {"axis": np.zeros(3), "n_axis": 0}  # see _depth_ratio
        self._z_fixed_m = None  # measured depth_ratio: the fixed points' depth in the reference frame ...
        if self.points.reference_length_mm is not None and len(self.fixed_idx) >= 2 and tracks.valid[self.fixed_idx[:2]].all():
            spacing_px = float(np.hypot(*(ref_pts[self.fixed_idx[0]] - ref_pts[self.fixed_idx[1]])))
            self._z_fixed_m = self.f_px * self.points.reference_length_mm / 1000.0 / spacing_px
        self._z_blade = GatedMean()  # ... and the mean of the blade's

    def _fixed_measurement(self, q: np.ndarray, ok: np.ndarray, pred: np.ndarray):
        """Similarity parameters measured from the fixed points (None where not measurable)."""
        idx = self.fixed_idx[ok[self.fixed_idx]]
        z = np.full(4, np.nan)
        r = np.full(4, np.inf)
        flags = {"fixed_point_outlier": False}
        if len(idx) == 0:
            return z, r, flags
        src, dst = q[idx], self._ref.pts[idx]
        sigma2 = self.params.fixed_noise_px ** 2
        if len(idx) >= 2:
            fit = fit_similarity(src, dst, pivot=self._pivot, outlier_px=self.params.outlier_px)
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
            d = complex(*(src[0] - self._pivot))
            t = complex(*(dst[0] - self._pivot)) - a * d
            z[2:] = (t.real, t.imag)
        return z, r, flags

    def _kalman_mapping(self, q: np.ndarray, ok: np.ndarray, pose: _Pose | None, dt: float, flags: dict,
                        steps: list) -> tuple[np.ndarray | None, float | None]:
        """Similarity parameters of the fixed points' plane for this frame, bridged by telemetry, and the
        depth ratio to carry them to the blade's with (:meth:`_blade_plane`; None: not carried).

        Per parameter k: the Kalman filter of the fixed-point measurement z_k
        (variance r_k) when the fixed points give it; otherwise (fused mode) the
        telemetry prediction aligned to the filter, pred_k + o_k with
        o_k = x_k - pred_k held from the last measured frame, so the drift continues
        from where the fixed points left it. Scale's and rotation's filter steps are
        appended to ``steps`` (:class:`_Step`, for :func:`rts_smoothed`).
        """
        use_tel = self.params.mode == "fused"
        pred_f = self._translation_similarity(pose, self.depth_ratio, twist=True) if use_tel else None
        previous = np.array([kf.x[0] if kf.x is not None else 0.0 for kf in self._kf]) + self._offset
        z, r, fflags = self._fixed_measurement(q, ok, previous)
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
                jump = self.params.outlier_px / self._lever_px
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
            return None, None
        # never measured (one fixed point: scale and rotation) is identity, not lost
        lost = (self._gap_s >= gap) & np.array([kf.x is not None for kf in self._kf])
        if lost.any() and pred_f is None:
            flags["no_drift_source"] = True
            return None, None
        flags["bridging"] = bool(lost.any())
        x = np.array([kf.x[0] if kf.x is not None else 0.0 for kf in self._kf]) + self._offset
        if self.params.depth_ratio == 0.0:
            if not self._measure_depth_ratio(pose, x[0] if measured[0] else None):
                flags["range_outlier"] = True
            flags["depth_ratio_unknown"] = self.depth_ratio_measured is None
        if use_tel and pose is not None and self.depth_ratio != 1.0:
            flags["parallax_corrected"] = True
            return x, self._depth_ratio(pose)
        return x, None

    @property
    def depth_ratio_measured(self) -> float | None:
        """Z_F / Z_P of the reference frame as measured so far (``depth_ratio`` 0; None: not measurable).

        Eq. 2 read the other way gives the fixed points' depth, Z_F = f L / ||F1_0 - F2_0||
        (their segment square to the view, as Eq. 2 assumes); the blade's is its range. The
        rangefinder's 3 cm of noise is 0.3 % of 10 m, and a 0.4 % error of the ratio costs
        0.5 mm on complex_background (docs/nodes/drift_compensator.md), so Z_P is the mean
        over the frames of range_i - Z_F (s_i - 1), each range moved back to the reference
        by the fixed points' scale s_i = Z_i / Z_0 (the range change, which they measure to
        a millimetre). Readings far from the median are left out (:class:`GatedMean`): one
        0 from a rangefinder in 600 frames would move the ratio by 0.17 %. Without a
        rangefinder, ``blade_range_m``.
        """
        if self._z_fixed_m is None:
            return None
        if self._z_blade.n_used:
            return self._z_fixed_m / self._z_blade.mean
        return self._z_fixed_m / self.params.blade_range_m if self.params.blade_range_m > 0 else None

    @property
    def depth_ratio(self) -> float:
        """The depth ratio in use: the parameter, else :attr:`depth_ratio_measured` (1 until it is known)."""
        if self.params.depth_ratio > 0:
            return self.params.depth_ratio
        measured = self.depth_ratio_measured
        return 1.0 if measured is None else measured

    def _measure_depth_ratio(self, pose: _Pose | None, log_s: float | None) -> bool:
        """Adds this frame's blade depth of the reference frame to :attr:`depth_ratio_measured`'s mean;
        False if it is an outlier (a beam that hit the tower or the ground, a rangefinder's 0)."""
        if self._z_fixed_m is None or pose is None or pose.range_m is None or log_s is None:
            return True
        return self._z_blade.add(pose.range_m - self._z_fixed_m * (math.exp(log_s) - 1.0))

    def _blade_plane(self, x: np.ndarray, r: float) -> np.ndarray:
        """The fixed points' similarity (log s, theta, tx, ty) carried to the blade's depth
        (r = Z_F / Z_P: :meth:`_depth_ratio`).

        Once the swing is de-rotated, what moves the fixed-point plane (depth Z_F) is the
        camera translation tau and the twist theta. About the principal point the
        translation is t_pp = -f tau_xy / Z and the scale s = (Z + tau_z) / Z, so for the
        blade at Z_P = Z_F / r, t_pp,P = r t_pp,F and s_P - 1 = r (s_F - 1), with the
        same theta. tau comes from the fixed points themselves, tracked to a few
        hundredths of a pixel, and not from the autopilot's position (centimetres of
        noise, the parallax being r - 1 of it): only the de-rotation residual of the
        swing, not from tau, is scaled by r with it.
        """
        d = complex(*(self._pivot - self.pp))
        twist = complex(math.cos(x[1]), math.sin(x[1]))
        s_f = math.exp(x[0])
        s_p = 1.0 + r * (s_f - 1.0)
        t_pp = complex(x[2], x[3]) - (s_f * twist - 1.0) * d
        t_p = r * t_pp + (s_p * twist - 1.0) * d
        return np.array([math.log(s_p), x[1], t_p.real, t_p.imag])

    def _depth_ratio(self, pose: _Pose) -> float:
        """Z_F / Z_P: depth of the fixed points over that of the blade, in the reference camera.

        ``depth_ratio`` r = d_F / d_P is the ratio of the distances of the tower and blade
        planes along the direction from which the UAV faces them (``plane_normal``). The
        reference (first) frame is one sample of the hover's yaw/pitch wander, not that
        direction: a point on the ray m = K^-1 (u, v, 1) of the reference camera lies at
        depth Z = d / (n . m) on a plane of unit normal n (reference camera axes), so

            Z_F / Z_P = r (n . m_P) / (n . m_F),

        m_P, m_F the rays of the blade points' and the fixed points' centroids, n the hover's
        mean optical axis (the running mean of R_ref^T R_i e_z: the relative attitude is
        good to hundredths of a degree, the absolute heading is not). With n = e_z (the
        reference camera facing the planes), a tower 3 m beside the blade and a reference
        camera yawed 0.48 deg off the mean view (complex_background) put the ratio 0.35 %
        off: times ~30 px rms of sideways drift, a 0.1 px error that follows the drift.
        One ratio for all blade points: across the image height the similarity's rotation
        already carries the fixed plane's depth gradient. The mean is causal (the first
        frames use n ~ e_z, while the drift from the reference is still small) and
        converges over the wander's seconds. The reference camera's offset along n from the
        mean position would change r by (r - 1) delta / Z_P (0.04 % there), but the running
        mean of a slow range drift scatters by more than that: it is left out.
        """
        g = self._hover
        measured = self.params.depth_ratio == 0.0
        if self.params.plane_normal == "reference" and not measured:
            return self.params.depth_ratio
        if pose.rot_ref_from_i is not None:
            g["axis"] += pose.rot_ref_from_i[:, 2]  # camera i's optical axis in reference axes
            g["n_axis"] += 1
        n = self._plane_normal_ref()
        ray_p = self.K_inv @ np.append(self._ref.pts[self.blade_idx].mean(axis=0), 1.0)
        if measured:
            # Z_F is measured on the fixed points' own rays, the range along the optical axis (e_z): the blade
            # points' depth is the range's times n_z / (n . m_P)
            return self.depth_ratio * float(n @ ray_p) / float(n[2])
        ray_f = self.K_inv @ np.append(self._pivot, 1.0)
        return self.params.depth_ratio * float(n @ ray_p) / float(n @ ray_f)

    def _learn_telemetry(self, k: int, offset: float) -> None:
        """Offset o_k = filter - telemetry prediction, averaged over ~0.1 s (6 frames at 60 fps)
        so that a bridge does not start from one noisy telemetry sample."""
        a = 0.15
        self._tel_offset[k] = offset if not np.isfinite(self._tel_offset[k]) else self._tel_offset[k] + a * (offset - self._tel_offset[k])

    def horizon_ns(self, stamp_ns: int) -> int:
        """Newest telemetry stamp that the frame stamped ``stamp_ns`` uses (stamp + ``telemetry_lead_s``)."""
        return int(stamp_ns) + self.lead_ns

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
        normals = _edge_normals(tracks.edge_normal, n)
        if self._ref is None:
            self._init_reference(tracks)
        stamp = int(tracks.stamp_ns)
        dt = 0.0 if self._last_ns is None else (stamp - self._last_ns) / 1e9
        if dt < 0:
            raise DriftError(f"track stamps go backwards ({self._last_ns} -> {stamp})")
        self._last_ns = stamp
        self._horizon_ns = self.horizon_ns(stamp)
        self.frames += 1
        pts = np.column_stack([tracks.x, tracks.y]).astype(float)
        ok = np.asarray(tracks.valid, bool) & np.isfinite(pts).all(axis=1)
        nfix = int(ok[self.fixed_idx].sum())
        flags = {"fixed_points_ok": nfix >= 2, "fixed_points_lost": len(self.fixed_idx) > 0 and nfix == 0,
                 "fixed_points_partial": 0 < nfix < len(self.fixed_idx)}
        pose = None
        if p.mode in ("telemetry", "fused"):
            if self._smoothing_auto and (self._smoothing_due_ns is None or stamp >= self._smoothing_due_ns):
                self._choose_attitude_smoothing(stamp)
            pose = self._pose(stamp)
            flags["telemetry_ok"] = pose is not None
            flags["range_outlier"] = self.telemetry.range_outliers > self._range_outliers_seen
            self._range_outliers_seen = self.telemetry.range_outliers
            flags["telemetry_beyond_lead"] = int(self._query_ns(stamp)) > self._horizon_ns
            if pose is None and self._last_pose is not None and p.mode == "fused":
                pose = self._last_pose  # hold the last attitude rather than jump by it
                flags["telemetry_stale"] = True
            elif pose is not None:
                self._last_pose = pose
        blade = pts[self.blade_idx]
        blade_ok = ok[self.blade_idx]
        x, ratio, q, d_px, s, steps = None, None, None, None, float("nan"), []
        if p.mode == "highpass":
            d_px, s = self._highpass(pts, ok, dt, stamp, flags)
        else:
            if p.mode == "telemetry":
                x = self._translation_similarity(pose, 1.0) if pose is not None else None
                if pose is not None and x is None:
                    x = np.zeros(4)  # attitude only: no range for the translation part
                    flags["telemetry_no_range"] = True
                q = self._derotate(pts, pose.rot_ref_from_i if pose is not None else None)
            else:
                # fused: only the swing; the twist (roll about the optical axis) is left to the fixed points
                R = pose.swing if (p.mode == "fused" and pose is not None) else None
                q = self._derotate(pts, R)
                x, ratio = self._kalman_mapping(q, ok, pose, dt, flags, steps)
                if nfix > 0 and pose is not None:
                    self._lat.stamps.append(stamp)
                    raw = fit_similarity(pts[self.fixed_idx[ok[self.fixed_idx]]], self._ref.pts[self.fixed_idx[ok[self.fixed_idx]]],
                                         pivot=self._pivot, outlier_px=p.outlier_px).transform
                    self._lat.fixed_t.append((raw.tx_px, raw.ty_px))
                    self._lat.appended += 1
                    while self._lat.stamps[-1] - self._lat.stamps[0] > p.latency_window_s * 1e9:
                        self._lat.stamps.pop(0)
                        self._lat.fixed_t.pop(0)
                    self._maybe_estimate_latency(stamp)
            if x is None:
                d_px = np.full((len(self.blade_idx), 2), np.nan)
        # after the mapping: a measured depth_ratio (Eq. 2's S_0 = L / ||F1_0 - F2_0|| / ratio) has this frame's range
        mm_per_px_ref, scale_src = self._reference_mm_per_px()
        flags["scale_from_range"] = scale_src == "range"
        flags["no_scale"] = not np.isfinite(mm_per_px_ref)
        frame = _Unfinished(stamp, x, ratio, None if q is None else q[self.blade_idx], d_px, s, steps, blade, blade_ok,
                            None if normals is None else normals[self.blade_idx], mm_per_px_ref, flags)
        if p.smoothing_lag_frames == 0:
            return self._finish(frame, x)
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
        oldest = frames[0]
        if oldest.x is None:
            return self._finish(oldest, None)
        x = oldest.x.copy()
        for k, step in enumerate(oldest.steps):
            if step is not None:  # the smoother's change to the filter's value (x holds the recovery blend too)
                x[k] += rts_smoothed([f.steps[k] if f.steps else None for f in frames]) - step.post[0][0]
        return self._finish(oldest, x)

    def _finish(self, frame: _Unfinished, x: np.ndarray | None) -> DisplacementFrame:
        """The displacement of a frame from its fixed-plane similarity ``x`` (None: ``frame.d_px`` as it is)."""
        d_px, s = frame.d_px, frame.scale
        if x is not None:
            if frame.ratio is not None:
                x = self._blade_plane(x, frame.ratio)
            sim = Similarity(math.exp(x[0]), x[1], x[2], x[3], tuple(self._pivot))
            d_px = sim.apply(frame.q_blade) - self._ref.pts[self.blade_idx]
            s = sim.scale
        if frame.normals is not None:
            d_px = across_edges(d_px, frame.normals)
        mm_per_px_ref = frame.mm_per_px_ref
        valid = frame.blade_ok & np.isfinite(d_px).all(axis=1) & np.isfinite(mm_per_px_ref)
        d_px = np.where(valid[:, None], d_px, np.nan)
        d_mm = mm_per_px_ref * d_px
        raw = frame.blade - self._ref.pts[self.blade_idx]
        drift = (raw[valid] - d_px[valid]).mean(axis=0) if valid.any() else np.full(2, np.nan)  # valid: finite
        return DisplacementFrame(frame.stamp_ns, list(self.blade_ids), d_mm[:, 0], d_mm[:, 1], valid,
                                 mm_per_px=float(mm_per_px_ref * s) if np.isfinite(s) else float("nan"),
                                 drift_x_px=float(drift[0]), drift_y_px=float(drift[1]), quality=frame.flags)

    def _highpass(self, pts, ok, dt, stamp, flags):
        """Eq. 4 with d_uav removed by the causal high-pass instead of a fixed point."""
        blade_raw = np.where(ok[self.blade_idx, None], pts[self.blade_idx] - self._ref.pts[self.blade_idx], np.nan)
        # adaptive scale (Eq. 3) from F1, F2 when both are seen, else the last one
        if len(self.fixed_idx) >= 2 and ok[self.fixed_idx[:2]].all():
            d_i = np.hypot(*(pts[self.fixed_idx[0]] - pts[self.fixed_idx[1]]))
            d_0 = np.hypot(*(self._ref.pts[self.fixed_idx[0]] - self._ref.pts[self.fixed_idx[1]]))
            self._hp_scale = float(d_0 / d_i)
        s = self._hp_scale
        if self._hp is None:
            fs = self.params.frame_rate_hz
            self._hp_pending.append((stamp, blade_raw))
            if fs <= 0:
                if len(self._hp_pending) < 10:
                    flags["highpass_settling"] = True
                    return np.full_like(blade_raw, np.nan), s
                fs = 1e9 / float(np.median(np.diff([t for t, _ in self._hp_pending])))
            self._hp = StreamingHighpass(fs, blade_raw.size, self.params.highpass)
            for _, v in self._hp_pending[:-1]:
                self._hp.step(v.ravel())
            self._hp_pending = []
        out = self._hp.step(blade_raw.ravel()).reshape(blade_raw.shape)
        return s * out, s

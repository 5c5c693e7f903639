"""The camera mount's tilt measured over a record: the optical axis in body axes from the fixed points' twist.

A hard-mounted camera rotates with the body, R_cam,i = R_body,i M (M: ``mount_rpy_deg`` after
FLU -> optical). For the small rotation ω_i = log(R_body,0^T R_body,i) (body axes), the camera
turns about its optical axis o = M e_z (in body axes) by o·ω_i: the twist, which the fixed
points' similarity measures to ~1e-5 rad once the swing is de-rotated (:class:`~.modes.FusedMode`).
Regressing that angle θ_i on ω_i, θ_i = a·ω_i + c, gives a = o for a rigid mount (|a| = 1): the
mount's pitch and yaw (its roll, about o itself, does not enter and stays as configured). A tilt
left out of M mixes the body's roll into the de-rotated pan, which is the keystone that the
similarity cannot hold: 6 % of a hard mount's roll jitter at 3.5 deg of tilt.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bladevib_ros.core.drift.rotations import FLU_TO_OPTICAL, matrix_to_rotvec, rpy_to_matrix

MOUNT_TOLERANCE_DEG = 1.0  # a configured mount is kept within this of the record's (the live graph uses it)
MIN_SAMPLES = 120  # frames with a measured twist and an attitude (2 s at 60 fps)
GAIN_RANGE = (0.9, 1.1)  # |a|: the fixed points turn with the body (a rigid mount, fixed points on the structure)
MIN_CORRELATION = 0.95  # of the measured twist with a·ω
MAX_AXIS_SE = math.sin(math.radians(0.3))  # standard error of a's components across o


@dataclass(frozen=True)
class MountEstimate:
    """The record's optical axis in body axes, and the mount (roll, pitch, yaw deg) with it."""

    axis: np.ndarray  # unit (3,), body FLU
    gain: float  # |a|
    correlation: float
    axis_se: float  # the larger standard error of a's components across the axis
    rpy_deg: tuple[float, float, float]  # the configured roll, the axis's pitch and yaw
    configured_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def off_by_deg(self) -> float:
        """Angle between this axis and the configured mount's optical axis."""
        return math.degrees(math.acos(min(1.0, float(self.axis @ optical_axis(self.configured_rpy_deg)))))


def optical_axis(mount_rpy_deg) -> np.ndarray:
    """The optical axis in body FLU of a mount (``DriftParams.mount_rpy_deg``)."""
    return (rpy_to_matrix(*np.radians(mount_rpy_deg)) @ FLU_TO_OPTICAL.T)[:, 2]


def estimate_mount(angle_rad: np.ndarray, R_body: np.ndarray, configured_rpy_deg) -> MountEstimate | None:
    """The mount from each frame's de-rotated fixed-point angle ``angle_rad`` [n] (NaN: none) and the body's
    (or gimbal's) attitude ``R_body`` [n, 3, 3] (NaN: none) at the frames' telemetry instants; None where the
    record does not determine it (too few frames, a gain or fit that is not a rigid mount's, too little
    rotation across the axis)."""
    ok = np.isfinite(angle_rad) & np.isfinite(R_body).all(axis=(1, 2))
    if ok.sum() < MIN_SAMPLES:
        return None
    first = R_body[np.flatnonzero(ok)[0]]
    omega = np.array([matrix_to_rotvec(first.T @ R) for R in R_body[ok]])
    X = np.column_stack([omega, np.ones(len(omega))])
    coef, *_ = np.linalg.lstsq(X, angle_rad[ok], rcond=None)
    resid = angle_rad[ok] - X @ coef
    a = coef[:3]
    gain = float(np.linalg.norm(a))
    if not GAIN_RANGE[0] <= gain <= GAIN_RANGE[1]:
        return None
    fitted = X @ coef
    correlation = float(np.corrcoef(angle_rad[ok], fitted)[0, 1])
    dof = max(len(resid) - 4, 1)
    cov = float(resid @ resid) / dof * np.linalg.pinv(X.T @ X)[:3, :3]
    axis = a / gain
    across = np.linalg.svd(np.eye(3) - np.outer(axis, axis))[0][:, :2]  # two unit vectors across the axis
    axis_se = float(np.sqrt(np.max(np.einsum("ik,ij,jk->k", across, cov, across)))) / gain
    if correlation < MIN_CORRELATION or axis_se > MAX_AXIS_SE:
        return None
    if axis @ optical_axis(configured_rpy_deg) < 0:  # the angle's sign convention: o is near the configured axis
        axis = -axis
    pitch = -math.degrees(math.asin(float(np.clip(axis[2], -1.0, 1.0))))  # o = Rz(yaw) Ry(pitch) e_x
    yaw = math.degrees(math.atan2(float(axis[1]), float(axis[0])))
    return MountEstimate(axis, gain, correlation, axis_se, (float(configured_rpy_deg[0]), pitch, yaw),
                         tuple(float(v) for v in configured_rpy_deg))

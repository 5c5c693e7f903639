"""Rotations in numpy: quaternions (x, y, z, w), rotation vectors, matrices, swing-twist about z."""
from __future__ import annotations

import math

import numpy as np

# body FLU -> camera optical (forward-looking camera): x_opt = -y_body, y_opt = -z_body, z_opt = x_body
FLU_TO_OPTICAL = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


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

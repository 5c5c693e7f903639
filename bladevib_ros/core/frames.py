"""NED/FRD (MAVLink) to ENU/FLU (ROS, REP-103/105) exactly as mavros' ``ftf`` does.

As ``mavros/src/lib/ftf_frame_conversions.cpp``: a position or world vector
``(x, y, z)_ENU = (y, x, -z)_NED``; a body vector ``(x, y, z)_FLU = (x, -y, -z)_FRD``; an
orientation ``q_enu_flu = q_ned_enu * q_ned_frd * q_frd_flu`` with
``q_ned_enu = rpy(pi, 0, pi/2)`` and ``q_frd_flu = rpy(pi, 0, 0)``, where
``rpy(r, p, y) = Rz(y) Ry(p) Rx(r)``. Quaternions are ROS-ordered ``(x, y, z, w)``;
MAVLink's ``(w, x, y, z)`` is reordered by :func:`from_mavlink_q`. Angles in radians.
"""
from __future__ import annotations

import math

import numpy as np

Quat = tuple[float, float, float, float]  # (x, y, z, w)


def quat_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a * b`` (rotation b first, then a)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def quat_conj(q: Quat) -> Quat:
    return (-q[0], -q[1], -q[2], q[3])


def quat_normalize(q: Quat) -> Quat:
    n = math.sqrt(sum(c * c for c in q))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def quat_rotate(q: Quat, v) -> np.ndarray:
    """Rotate the 3-vector ``v`` by the unit quaternion ``q`` (``q v q*``)."""
    x, y, z, _ = quat_mul(quat_mul(q, (float(v[0]), float(v[1]), float(v[2]), 0.0)), quat_conj(q))
    return np.array([x, y, z])


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> Quat:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` as mavros ``ftf::quaternion_from_rpy`` (aerospace ZYX Euler)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy)


def rpy_from_quaternion(q: Quat) -> tuple[float, float, float]:
    """Inverse of :func:`quaternion_from_rpy` (ZYX Euler angles, pitch in [-pi/2, pi/2])."""
    x, y, z, w = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


NED_ENU_Q: Quat = quaternion_from_rpy(math.pi, 0.0, math.pi / 2)
AIRCRAFT_BASELINK_Q: Quat = quaternion_from_rpy(math.pi, 0.0, 0.0)


def from_mavlink_q(q_wxyz) -> Quat:
    """MAVLink ``q[4] = (w, x, y, z)`` to ROS ``(x, y, z, w)``."""
    return (float(q_wxyz[1]), float(q_wxyz[2]), float(q_wxyz[3]), float(q_wxyz[0]))


def position_ned_to_enu(x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
    """Local NED position (or any world vector) to ENU: ``(y, x, -z)``."""
    return (float(y_m), float(x_m), -float(z_m))


def vector_frd_to_flu(x: float, y: float, z: float) -> tuple[float, float, float]:
    """Body FRD vector (rates, accelerations) to FLU: ``(x, -y, -z)``."""
    return (float(x), -float(y), -float(z))


def orientation_ned_frd_to_enu_flu(q_ned_frd: Quat) -> Quat:
    """Body attitude: ``q_enu_flu = NED_ENU_Q * q_ned_frd * AIRCRAFT_BASELINK_Q`` (mavros imu plugin)."""
    return quat_mul(quat_mul(NED_ENU_Q, q_ned_frd), AIRCRAFT_BASELINK_Q)


def relative_frd_to_flu(q_frd_frd: Quat) -> Quat:
    """A rotation between two FRD bodies (gimbal relative to vehicle) expressed between FLU bodies.

    ``q_flu_flu = q_flu_frd * q * q_frd_flu``; ``q_flu_frd`` is the conjugate of
    ``AIRCRAFT_BASELINK_Q`` (a half-turn about x, so both are the same rotation).
    """
    return quat_mul(quat_mul(quat_conj(AIRCRAFT_BASELINK_Q), q_frd_frd), AIRCRAFT_BASELINK_Q)


def attitude_euler_to_enu_flu(roll: float, pitch: float, yaw: float) -> Quat:
    """MAVLink ATTITUDE (NED/FRD Euler angles) to the ROS body orientation in ENU."""
    return orientation_ned_frd_to_enu_flu(quaternion_from_rpy(roll, pitch, yaw))

"""The hovering UAV and its camera mount: body state and camera pose over time.

Frames: NED local (autopilot), body FRD, camera optical (x right, y down, z forward), and
the render world W = the nominal camera optical frame at the nominal hover point. Body
attitude is the aerospace ZYX Euler sequence (yaw, pitch, roll) [1]_, angles in radians,
positions in m. A gimballed camera holds roll and pitch to the horizon and follows yaw; a
hard-mounted one takes the whole body attitude (:class:`Platform`).

.. [1] B. L. Stevens, F. L. Lewis, *Aircraft Control and Simulation*, 2nd ed., Wiley 2003, sec. 1.3.
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import make_interp_spline
from scipy.signal import lfilter

from bladevib_ros.sim.drift import HoverDrift

R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def euler_to_matrix(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """[..., 3, 3] rotation NED <- body for ZYX Euler angles in radians."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    r = np.empty(np.shape(roll) + (3, 3))
    r[..., 0, 0], r[..., 0, 1], r[..., 0, 2] = cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy
    r[..., 1, 0], r[..., 1, 1], r[..., 1, 2] = cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy
    r[..., 2, 0], r[..., 2, 1], r[..., 2, 2] = -sp, sr * cp, cr * cp
    return r


def euler_to_quaternion(roll, pitch, yaw) -> np.ndarray:
    """[..., 4] quaternion (w, x, y, z) of ZYX Euler angles (MAVLink order)."""
    cr, sr = np.cos(np.divide(roll, 2)), np.sin(np.divide(roll, 2))
    cp, sp = np.cos(np.divide(pitch, 2)), np.sin(np.divide(pitch, 2))
    cy, sy = np.cos(np.divide(yaw, 2)), np.sin(np.divide(yaw, 2))
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=-1)


class Platform:
    """UAV body state and camera pose of a scene at any session time.

    With heading ``psi0`` the world axes in NED are ``x_W = (-sin psi0, cos psi0, 0)``,
    ``y_W = (0, 0, 1)``, ``z_W = (cos psi0, sin psi0, 0)``. The camera looks along body x when
    the mount is at zero: ``R_body_optical`` has columns (0,1,0), (0,0,1), (1,0,0).

    A gimballed camera holds roll and pitch to the horizon up to a residual fraction of the
    body motion and follows the body yaw through a first-order low-pass (follow mode); a
    hard-mounted camera takes the whole body attitude, including the 0.5-2 Hz jitter. An
    inspection UAV holds its distance to the blade with its rangefinder, so the horizontal
    wander along the heading is scaled by ``drift.forward_gain`` (< 1) relative to the free
    hover of the log.
    """

    def __init__(self, scene: dict, rng: np.random.Generator):
        cam, mount, drift = scene["camera"], scene["mount"], scene["drift"]
        self.psi0 = np.radians(cam["heading_deg"])
        self.p0_ned = np.array([12.0, -7.5, -float(cam["altitude_m"])])
        s, c = np.sin(self.psi0), np.cos(self.psi0)
        self.r_ned_w = np.array([[-s, 0.0, c], [c, 0.0, s], [0.0, 1.0, 0.0]])
        self.drift = HoverDrift(drift["spectra"], scene["duration_s"], rng,
                                drift["position_gain"], drift["attitude_gain"])
        self.forward_gain = float(drift["forward_gain"])
        self.gimballed = mount["kind"] == "gimballed"
        self.residual = float(mount["stabilisation_residual"])
        self.mount_pitch = np.radians(mount["pitch_deg"])
        # follow-mode yaw: first-order low-pass of the body yaw on the drift grid
        grid_t = self.drift.t0_s + np.arange(int((scene["duration_s"] + 2.0) * HoverDrift.GRID_HZ) + 1) / HoverDrift.GRID_HZ
        a = np.exp(-1.0 / (HoverDrift.GRID_HZ * float(mount["yaw_follow_s"])))
        yaw = self.drift(grid_t)["yaw_deg"]
        self._yaw_follow = make_interp_spline(grid_t, lfilter([1 - a], [1, -a], yaw, zi=[a * yaw[0]])[0], k=3)

    def _hold(self, ned: np.ndarray) -> np.ndarray:
        """Scale the horizontal wander along the heading by ``forward_gain`` (distance hold)."""
        fwd = np.array([np.cos(self.psi0), np.sin(self.psi0), 0.0])
        return ned + (self.forward_gain - 1) * (ned @ fwd)[..., None] * fwd

    def body(self, t_s: np.ndarray, rates: bool = True) -> dict[str, np.ndarray]:
        """Position NED (m), Euler angles (rad) and, with ``rates``, their derivatives."""
        d = self.drift(t_s, rates)
        out = {"pos_ned": self.p0_ned + self._hold(np.stack([d["north_m"], d["east_m"], d["down_m"]], -1)),
               "euler": np.radians(np.stack([d["roll_deg"], d["pitch_deg"], d["yaw_deg"]], -1))}
        if rates:
            out["vel_ned"] = self._hold(np.stack([d["north_m_rate"], d["east_m_rate"], d["down_m_rate"]], -1))
            out["euler_rate"] = np.radians(np.stack([d["roll_deg_rate"], d["pitch_deg_rate"], d["yaw_deg_rate"]], -1))
        out["euler"][:, 2] += self.psi0
        return out

    def camera_euler(self, t_s: np.ndarray, body: dict | None = None) -> np.ndarray:
        """[n, 3] camera Euler angles (roll, pitch, yaw) in NED, radians."""
        body = self.body(t_s) if body is None else body
        if not self.gimballed:
            return body["euler"] + np.array([0.0, self.mount_pitch, 0.0])
        e = body["euler"]
        return np.stack([self.residual * e[:, 0], self.mount_pitch + self.residual * e[:, 1],
                         self.psi0 + np.radians(self._yaw_follow(t_s))], -1)

    def camera_pose(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera centre in W [n, 3] and rotation W <- optical [n, 3, 3]."""
        t_s = np.atleast_1d(np.asarray(t_s, float))
        body = self.body(t_s, rates=False)
        e = self.camera_euler(t_s, body)
        r_ned_cam = euler_to_matrix(e[:, 0], e[:, 1], e[:, 2]) @ R_BODY_OPTICAL
        r_w_cam = self.r_ned_w.T @ r_ned_cam
        centre_w = (body["pos_ned"] - self.p0_ned) @ self.r_ned_w
        return centre_w, r_w_cam

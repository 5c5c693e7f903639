"""The camera's optical attitude in ENU from the body's and the gimbal's telemetry."""
from __future__ import annotations

import numpy as np

from bladevib_ros.core.drift.rotations import FLU_TO_OPTICAL, quat_to_matrix, rpy_to_matrix, yaw_matrix
from bladevib_ros.core.drift.telemetry_buffer import TelemetryBuffer


def rotations(telemetry: TelemetryBuffer, name: str, stamps_ns, upto_ns: int | None,
              half_width_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """An attitude field's rotation matrices at the stamps (identity where it has none) and which have one."""
    q, ok = telemetry.at(name, stamps_ns, upto_ns, half_width_ns)
    return quat_to_matrix(np.where(ok[:, None], q, [0, 0, 0, 1.0])), ok


class CameraAttitude:
    """R_cam (camera optical -> ENU) at any stamps, each attitude field smoothed by its own half-width.

    ``mount_rpy_deg``: the camera mount in body FLU (roll, pitch, yaw), before FLU -> optical;
    ``smooth_ns``: the half-width of a field without a chosen one (:attr:`smoothing_s_by_field`).
    """

    def __init__(self, telemetry: TelemetryBuffer, mount_rpy_deg, smooth_ns: int):
        self.telemetry = telemetry
        self.mount = rpy_to_matrix(*np.radians(mount_rpy_deg)) @ FLU_TO_OPTICAL.T
        self.smooth_ns = smooth_ns
        self.smoothing_s_by_field: dict[str, float] = {}  # chosen (attitude_smoothing_auto)

    def at(self, stamps_ns, upto_ns: int | None = None, half_width_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Camera (optical) attitude in ENU at each stamp, and which stamps have it
        (from the telemetry stamped up to ``upto_ns``, all if None).

        With a gimbal, R_cam = R_gimbal R_mount M^T where R_gimbal comes from the frame
        the gimbal reports in: ``map`` as is; ``base_stabilized`` (roll/pitch to the
        horizon, yaw to the heading) as Rz(psi_body) R_g, with the vehicle heading psi
        interpolated at the same stamp, so that neither the body's roll/pitch noise nor
        the age of its last sample enters a stabilised camera's attitude; ``base_link``
        as R_body R_g. Each attitude field from the local quadratic fit of
        :meth:`TelemetryBuffer.at` over +- ``half_width_ns`` (None: the field's chosen half-width,
        :attr:`smoothing_s_by_field`, else ``smooth_ns``).
        """
        def field(name):
            if half_width_ns is not None:
                half_ns = half_width_ns
            elif name in self.smoothing_s_by_field:
                half_ns = int(round(self.smoothing_s_by_field[name] * 1e9))
            else:
                half_ns = self.smooth_ns
            return rotations(self.telemetry, name, stamps_ns, upto_ns, half_ns)

        source = self.source(upto_ns)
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

    def source(self, upto_ns: int | None) -> str | None:
        """The gimbal frame that the camera attitude comes from (None: the body's, no gimbal)."""
        for frame in ("map", "base_stabilized", "base_link"):
            if self.telemetry.has(self.telemetry.GIMBAL_FIELDS[frame], upto_ns):
                return frame
        return None

    def fields(self, upto_ns: int | None) -> dict[str, np.ndarray]:
        """The attitude fields :meth:`at` combines, each with the axes [m, 3] of its rotations that reach
        the de-rotation: those that swing the optical axis (its twist about it is left to the fixed
        points), and with a stabilised gimbal only the body's heading."""
        o = self.mount[:, 2]  # the optical axis in the body's (gimbal's) axes
        a = np.cross(o, [1.0, 0.0, 0.0] if abs(o[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        swing_axes = np.array([a, np.cross(o, a)])
        source = self.source(upto_ns)
        gimbal = {} if source is None else {self.telemetry.GIMBAL_FIELDS[source]: swing_axes}
        if source == "map":
            return gimbal
        return {"orientation": np.array([[0.0, 0.0, 1.0]]) if source == "base_stabilized" else swing_axes, **gimbal}

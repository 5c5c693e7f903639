"""Range/beam factor: a rangefinder reading carried from its beam to the camera's optical axis."""
from __future__ import annotations

import math

import numpy as np

from bladevib_ros.core.drift.camera_attitude import rotations
from bladevib_ros.core.drift.telemetry_buffer import TelemetryBuffer

BEAM_MIN_COS = math.cos(math.radians(30.0))  # a beam or axis further off the planes' normal is not carried


class BodyBeam:
    """The beam along the vehicle's forward axis (a MAVLink DISTANCE_SENSOR of orientation NONE).

    A ray of direction u from the camera meets a plane of unit normal n at distance D after
    D / (u . n), so a reading rho along the beam b is the depth rho (b . n) / (a . n) along the
    optical axis a, the depth the planes are modelled by. Here b is the vehicle's forward axis:
    it leans from a by the hover's pitch and roll, which a gimbal keeps off the camera, and by a
    hard mount's angles; at 1.5 deg the reading is 0.034 % long, which the measured depth ratio
    carries to the displacement as a gain and times the fixed points' drift. Without the body's
    attitude, or with the beam or the axis more than 30 deg off the normal (it would not meet the
    blade where the plane model has it: a wrong ``mount_rpy_deg``), a reading is taken as it is.
    The beam's offset from the camera (centimetres) is not modelled.
    """

    def factors(self, telemetry: TelemetryBuffer, stamps_ns, R_cam: np.ndarray, n: np.ndarray,
                upto_ns: int | None, half_width_ns: int) -> np.ndarray:
        """Factors [n] for the readings at ``stamps_ns`` (``R_cam`` [n, 3, 3] camera optical -> ENU, n in ENU)."""
        ones = np.ones(len(R_cam))
        R_body, ok = rotations(telemetry, "orientation", stamps_ns, upto_ns, half_width_ns)
        forward = R_body[:, :, 0]  # body FLU x in ENU
        b_n, a_n = forward @ n, R_cam[:, :, 2] @ n
        return np.where(ok & (np.minimum(b_n, a_n) > BEAM_MIN_COS), b_n / np.where(a_n > 0, a_n, 1.0), ones)


class CameraBeam:
    """The beam along the optical axis (a gimbal payload's rangefinder): readings are depths as they are."""

    def factors(self, telemetry: TelemetryBuffer, stamps_ns, R_cam: np.ndarray, n: np.ndarray,
                upto_ns: int | None, half_width_ns: int) -> np.ndarray:
        return np.ones(len(R_cam))


RANGE_BEAM = {"body": BodyBeam, "camera": CameraBeam}  # by DriftParams.range_beam

"""Drift compensation: blade-point tracks -> structural displacement in millimetres.

A hovering UAV moves the whole image; :class:`DriftCompensator` removes that motion in one of four
modes (:mod:`~.modes`: fixed points, high-pass, telemetry, both fused), one module per estimator.
The maths and its sources are in each module and in docs/nodes/drift_compensator.md.
"""
from bladevib_ros.core.drift.compensator import DriftCompensator
from bladevib_ros.core.drift.depth_ratio import GatedMean
from bladevib_ros.core.drift.edges import across_edges
from bladevib_ros.core.drift.local_fit import local_quadratic, local_quadratic_one, loo_errors
from bladevib_ros.core.drift.params import MODES, PLANE_NORMALS, RANGE_BEAMS, SETTINGS, DriftError, DriftParams, drift_params
from bladevib_ros.core.drift.rotations import (
    FLU_TO_OPTICAL, matrix_to_rotvec, quat_left_matrix, quat_multiply, quat_to_matrix, quat_to_rotvec, rotvec_to_quat,
    rpy_to_matrix, swing, swing_from_axis, yaw_matrix,
)
from bladevib_ros.core.drift.rts import _Step, rts_smoothed
from bladevib_ros.core.drift.telemetry_buffer import TelemetryBuffer

__all__ = [
    "DriftCompensator", "DriftError", "DriftParams", "FLU_TO_OPTICAL", "GatedMean", "MODES", "PLANE_NORMALS",
    "RANGE_BEAMS", "SETTINGS", "TelemetryBuffer", "_Step", "across_edges", "drift_params", "local_quadratic",
    "local_quadratic_one", "loo_errors", "matrix_to_rotvec", "quat_left_matrix", "quat_multiply", "quat_to_matrix",
    "quat_to_rotvec", "rotvec_to_quat", "rpy_to_matrix", "rts_smoothed", "swing", "swing_from_axis", "yaw_matrix",
]

"""NED/FRD -> ENU/FLU conversions against hand-computed cases (mavros ftf conventions)."""
import math

import numpy as np
import pytest

from bladevib_ros.core import frames
from bladevib_ros.io.mavlink_dialect import mavlink
from bladevib_ros.core.telemetry import TelemetryConverter

D = math.radians


def enu_of(roll, pitch, yaw, v_flu):
    """Where the body-FLU vector v points in ENU for a MAVLink attitude (NED/FRD Euler)."""
    return frames.quat_rotate(frames.attitude_euler_to_enu_flu(roll, pitch, yaw), v_flu)


def test_position_ned_to_enu():
    assert frames.position_ned_to_enu(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)
    assert frames.vector_frd_to_flu(1.0, 2.0, 3.0) == (1.0, -2.0, -3.0)


@pytest.mark.parametrize("roll,pitch,yaw,v_flu,expected_enu", [
    # level, nose north: forward = north, left = west, up = up
    (0, 0, 0, (1, 0, 0), (0, 1, 0)),
    (0, 0, 0, (0, 1, 0), (-1, 0, 0)),
    (0, 0, 0, (0, 0, 1), (0, 0, 1)),
    # nose east (yaw 90 deg clockwise from north): forward = east, left = north
    (0, 0, D(90), (1, 0, 0), (1, 0, 0)),
    (0, 0, D(90), (0, 1, 0), (0, 1, 0)),
    # roll 30 deg right wing down: the left wing rises, pointing west and up
    (D(30), 0, 0, (0, 1, 0), (-math.cos(D(30)), 0, math.sin(D(30)))),
    # pitch 20 deg nose up, heading north: forward rises to the north
    (0, D(20), 0, (1, 0, 0), (0, math.cos(D(20)), math.sin(D(20)))),
    # heading south-west (225 deg), level: forward = (-1, -1)/sqrt2
    (0, 0, D(225), (1, 0, 0), (-math.sqrt(0.5), -math.sqrt(0.5), 0)),
])
def test_attitude_hand_cases(roll, pitch, yaw, v_flu, expected_enu):
    np.testing.assert_allclose(enu_of(roll, pitch, yaw, v_flu), expected_enu, atol=1e-12)


def test_euler_relation_is_mavros():
    """q_enu_flu = NED_ENU * Rz(y)Ry(p)Rx(r) * BASELINK = Rz(pi/2 - y) Ry(-p) Rx(r)."""
    r, p, y = 0.1, 0.2, 0.3
    rr, pp, yy = frames.rpy_from_quaternion(frames.attitude_euler_to_enu_flu(r, p, y))
    np.testing.assert_allclose((rr, pp, yy), (r, -p, math.pi / 2 - y), atol=1e-12)


def test_attitude_quaternion_matches_euler():
    conv = TelemetryConverter()
    x, y, z, w = frames.quaternion_from_rpy(0.1, -0.2, 2.0)
    qm = mavlink.MAVLink_attitude_quaternion_message(5, w, x, y, z, 0, 0, 0, [0, 0, 0, 0])
    em = mavlink.MAVLink_attitude_message(5, 0.1, -0.2, 2.0, 0, 0, 0)
    q1, q2 = conv.convert(qm, 1).orientation, conv.convert(em, 1).orientation
    assert abs(abs(np.dot(q1, q2)) - 1) < 1e-12


def test_local_position_and_range():
    conv = TelemetryConverter(range_orientation=0)
    s = conv.convert(mavlink.MAVLink_local_position_ned_message(7, 10.0, -5.0, -30.0, 0, 0, 0), 99)
    assert s.stamp_ns == 99 and s.position_m == (-5.0, 10.0, 30.0) and s.orientation is None
    rng = conv.convert(mavlink.MAVLink_distance_sensor_message(7, 20, 4000, 1234, 0, 0, 0, 0), 5)
    assert rng.range_m == pytest.approx(12.34)
    assert conv.convert(mavlink.MAVLink_distance_sensor_message(7, 20, 4000, 1234, 0, 0, 25, 0), 5) is None
    assert conv.stats.other_sensor == 1
    assert conv.convert(mavlink.MAVLink_distance_sensor_message(7, 20, 4000, 4001, 0, 0, 0, 0), 5) is None
    assert conv.stats.out_of_range == 1


def test_gimbal_attitude_in_the_frame_it_is_reported_in():
    """Gimbal pitched 0.3 rad down and yawed 0.2 rad right of the nose: horizon/heading frame or ENU."""
    conv = TelemetryConverter()
    x, y, z, w = frames.quaternion_from_rpy(0.0, -0.3, 0.2)
    m = mavlink.MAVLink_gimbal_device_attitude_status_message(
        0, 0, 5, mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME, [w, x, y, z], 0, 0, 0, 0, 0, 0, 0)
    s = conv.convert(m, 1)
    assert s.gimbal_frame == "base_stabilized"
    # camera forward in the level heading frame (FLU): down by 0.3 (z < 0), to the right by 0.2 (y < 0)
    expected = (math.cos(0.3) * math.cos(0.2), -math.cos(0.3) * math.sin(0.2), -math.sin(0.3))
    np.testing.assert_allclose(frames.quat_rotate(s.gimbal_orientation, (1, 0, 0)), expected, atol=1e-12)
    # yaw given in the earth frame: 1.2 rad east of north, forward in ENU
    x, y, z, w = frames.quaternion_from_rpy(0.0, -0.3, 1.2)
    m.flags, m.q = mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME, [w, x, y, z]
    s = conv.convert(m, 1)
    assert s.gimbal_frame == "map"
    expected = (math.sin(1.2) * math.cos(0.3), math.cos(1.2) * math.cos(0.3), -math.sin(0.3))
    np.testing.assert_allclose(frames.quat_rotate(s.gimbal_orientation, (1, 0, 0)), expected, atol=1e-12)


def test_mount_orientation_is_horizon_referenced():
    """MOUNT_ORIENTATION: roll/pitch in the global frame, yaw relative to the vehicle; no vehicle attitude needed."""
    s = TelemetryConverter().convert(mavlink.MAVLink_mount_orientation_message(5, 0.0, -30.0, 10.0, 0.0), 1)
    assert s.gimbal_frame == "base_stabilized"
    expected = (math.cos(D(30)) * math.cos(D(10)), -math.cos(D(30)) * math.sin(D(10)), -math.sin(D(30)))
    np.testing.assert_allclose(frames.quat_rotate(s.gimbal_orientation, (1, 0, 0)), expected, atol=1e-12)


def test_bad_values_are_rejected_and_counted():
    conv = TelemetryConverter()
    assert conv.convert(mavlink.MAVLink_attitude_message(5, float("nan"), 0, 0, 0, 0, 0), 1) is None
    assert conv.convert(mavlink.MAVLink_attitude_message(5, 0, 2.0, 0, 0, 0, 0), 1) is None  # pitch > 90 deg
    assert conv.convert(mavlink.MAVLink_attitude_quaternion_message(5, 2, 0, 0, 0, 0, 0, 0, [0] * 4), 1) is None
    assert conv.convert(mavlink.MAVLink_local_position_ned_message(5, float("inf"), 0, 0, 0, 0, 0), 1) is None
    assert conv.convert(mavlink.MAVLink_mount_orientation_message(5, float("nan"), -30.0, 0.0, 0.0), 1) is None
    assert (conv.stats.nan, conv.stats.out_of_range) == (3, 2)


def test_odometry_gives_position_and_orientation_at_one_instant():
    conv = TelemetryConverter()
    x, y, z, w = frames.quaternion_from_rpy(0.0, 0.0, math.pi / 2)  # heading east
    m = mavlink.MAVLink_odometry_message(5_000_000, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                                         3.0, 4.0, -5.0, [w, x, y, z], 0, 0, 0, 0, 0, 0, [0] * 21, [0] * 21, 0, 0, 0)
    s = conv.convert(m, 42)
    assert s.position_m == (4.0, 3.0, 5.0)
    np.testing.assert_allclose(frames.quat_rotate(s.orientation, (1, 0, 0)), (1, 0, 0), atol=1e-12)  # east
    m.frame_id = mavlink.MAV_FRAME_BODY_FRD
    assert conv.convert(m, 42) is None and conv.stats.unsupported_frame == 1

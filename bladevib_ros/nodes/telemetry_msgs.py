"""TelemetrySample <-> mavros-compatible ROS messages (names, types and frames as mavros publishes).

``/mavros/local_position/pose`` (PoseStamped: position ENU, m, frame ``map``),
``/mavros/imu/data`` (Imu: orientation body FLU in ENU, ``base_link``),
``/mavros/mount_control/orientation`` (QuaternionStamped: gimbal FLU in ``base_link``,
``base_stabilized`` or ``map``), ``/mavros/rangefinder/rangefinder`` (Range, m). A pose gives
only its position, the orientation comes from ``imu/data`` (:func:`msg_to_telemetry`).
Unknown covariances follow REP-145.
"""
from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import PoseStamped, QuaternionStamped
from sensor_msgs.msg import Imu, Range

from bladevib_ros.core.types import GIMBAL_FRAMES, TelemetrySample
from bladevib_ros.nodes.messages import ns_to_stamp, stamp_to_ns

POSE_TOPIC = "/mavros/local_position/pose"
IMU_TOPIC = "/mavros/imu/data"
GIMBAL_TOPIC = "/mavros/mount_control/orientation"
RANGE_TOPIC = "/mavros/rangefinder/rangefinder"
TOPIC_TYPES = {POSE_TOPIC: PoseStamped, IMU_TOPIC: Imu, GIMBAL_TOPIC: QuaternionStamped, RANGE_TOPIC: Range}
TELEMETRY_TOPICS = tuple(TOPIC_TYPES)  # the mavros topic names, e.g. to pick a bag's recorded telemetry
MAP_FRAME, BODY_FRAME, RANGE_FRAME = "map", "base_link", "rangefinder"


def _set_q(dst, q) -> None:
    dst.x, dst.y, dst.z, dst.w = (float(c) for c in q)


def _get_q(src) -> tuple[float, float, float, float]:
    return (float(src.x), float(src.y), float(src.z), float(src.w))


def telemetry_to_msgs(sample: TelemetrySample, last_orientation=None) -> list[tuple[str, object]]:
    """The mavros messages of one sample, one per field that is set.

    ``last_orientation`` (x, y, z, w) fills the pose orientation when the sample
    has a position only, as mavros does; identity if unknown.

    Unknown covariances follow REP-145 (element 0 = -1 for angular velocity and linear
    acceleration, which the sample does not carry).
    """
    out: list[tuple[str, object]] = []
    stamp = ns_to_stamp(sample.stamp_ns)
    if sample.position_m is not None:
        msg = PoseStamped()
        msg.header.stamp, msg.header.frame_id = stamp, MAP_FRAME
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in sample.position_m)
        _set_q(msg.pose.orientation, sample.orientation or last_orientation or (0.0, 0.0, 0.0, 1.0))
        out.append((POSE_TOPIC, msg))
    if sample.orientation is not None:
        msg = Imu()
        msg.header.stamp, msg.header.frame_id = stamp, BODY_FRAME
        _set_q(msg.orientation, sample.orientation)
        msg.angular_velocity_covariance[0] = -1.0
        msg.linear_acceleration_covariance[0] = -1.0
        out.append((IMU_TOPIC, msg))
    if sample.gimbal_orientation is not None:
        msg = QuaternionStamped()
        msg.header.stamp, msg.header.frame_id = stamp, sample.gimbal_frame
        _set_q(msg.quaternion, sample.gimbal_orientation)
        out.append((GIMBAL_TOPIC, msg))
    if sample.range_m is not None:
        # Range.range is float32: round here so the message holds what goes on the wire
        # (rclpy keeps the Python float until serialisation; the offline path reads it unserialised).
        msg = Range(radiation_type=Range.INFRARED, field_of_view=0.0, min_range=0.0, max_range=math.inf,
                    range=float(np.float32(sample.range_m)))
        msg.header.stamp, msg.header.frame_id = stamp, RANGE_FRAME
        out.append((RANGE_TOPIC, msg))
    return out


def samples_to_msgs(samples) -> list[tuple[int, str, object]]:
    """(stamp_ns, topic, message) of a tlog's samples as the bag player publishes them.

    A position-only sample's pose carries the latest attitude, as mavros does.
    """
    out, orientation = [], None
    for sample in samples:
        out += [(sample.stamp_ns, topic, msg) for topic, msg in telemetry_to_msgs(sample, orientation)]
        orientation = sample.orientation or orientation
    return out


def msg_to_telemetry(topic: str, msg) -> TelemetrySample:
    """The sample carried by one mavros message (fields of other topics are None).

    Raises ValueError for a topic that is not a telemetry topic or a message
    whose values are not finite.

    mavros fills the pose orientation from its latest IMU attitude, which lags the position
    stamp; so only the position is taken from a pose and the orientation from ``imu/data``
    (stamped at its own instant).
    """
    stamp_ns = stamp_to_ns(msg.header.stamp)
    name = "/" + topic.lstrip("/")
    if name == POSE_TOPIC:
        p = msg.pose.position
        sample = TelemetrySample(stamp_ns, position_m=(float(p.x), float(p.y), float(p.z)))
        values = sample.position_m
    elif name == IMU_TOPIC:
        sample = TelemetrySample(stamp_ns, orientation=_get_q(msg.orientation))
        values = sample.orientation
    elif name == GIMBAL_TOPIC:
        frame = msg.header.frame_id or BODY_FRAME
        if frame not in GIMBAL_FRAMES:
            raise ValueError(f"gimbal orientation in frame {frame!r}: expected one of {', '.join(GIMBAL_FRAMES)}")
        sample = TelemetrySample(stamp_ns, gimbal_orientation=_get_q(msg.quaternion), gimbal_frame=frame)
        values = sample.gimbal_orientation
    elif name == RANGE_TOPIC:
        r = float(msg.range)
        if not msg.min_range <= r <= msg.max_range:  # sensor_msgs/Range: outside the limits is no reading
            raise ValueError(f"range {r} m outside [{msg.min_range}, {msg.max_range}]")
        sample = TelemetrySample(stamp_ns, range_m=r)
        values = (r,)
    else:
        raise ValueError(f"{topic} is not a telemetry topic")
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"non-finite value on {topic}")
    if name in (IMU_TOPIC, GIMBAL_TOPIC) and not 0.9 < math.sqrt(sum(v * v for v in values)) < 1.1:
        raise ValueError(f"quaternion on {topic} is not a unit quaternion")
    return sample

"""MAVLink messages -> :class:`TelemetrySample` (mavros frames), shared by the
live link, tlog replay and the offline analysis.

Accepted: ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, ODOMETRY, DISTANCE_SENSOR,
GIMBAL_DEVICE_ATTITUDE_STATUS, MOUNT_ORIENTATION (:class:`TelemetryConverter`), converted
with :mod:`frames` (positions m ENU, quaternions ENU/FLU, range m). Samples come from
:class:`bladevib_ros.io.mavlink_link.MavlinkLink` (live) or
:func:`bladevib_ros.io.tlog.load_tlog_telemetry` (files); :mod:`~bladevib_ros.core.timesync`
maps clocks, :mod:`~bladevib_ros.core.telemetry_check` (offline) and
:mod:`~bladevib_ros.core.telemetry_gate` (live) decide whether they may be fused.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from bladevib_ros.core import frames
from bladevib_ros.core.types import TelemetrySample

# MAVLink constants used here (common.xml), kept numeric so this module needs no dialect.
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
GIMBAL_DEVICE_FLAGS_YAW_LOCK = 16
GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME = 32
GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME = 64
MAV_SENSOR_ROTATION_NONE = 0  # forward-looking

MAX_POSITION_M = 1.0e5  # a local frame further than 100 km is a corrupt field
UNIX_USEC_THRESHOLD = 10**15  # time_usec above ~31 years is Unix time, not boot time

# Sent by a gimbal device component of the vehicle (e.g. 154) as well as by the autopilot.
GIMBAL_TYPES = frozenset({"GIMBAL_DEVICE_ATTITUDE_STATUS", "MOUNT_ORIENTATION"})
# Sensor messages taken from any component of the target vehicle (its sysid), each on that component's own
# boot clock: a gimbal device, a rangefinder on the companion computer (component 194, 191, ...).
COMPONENT_TYPES = GIMBAL_TYPES | {"DISTANCE_SENSOR"}
TELEMETRY_TYPES = frozenset({"ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ODOMETRY",
                             "DISTANCE_SENSOR", "GIMBAL_DEVICE_ATTITUDE_STATUS", "MOUNT_ORIENTATION"})


def autopilot_time_ns(msg) -> int | None:
    """The autopilot boot-clock time of a message in ns (``time_boot_ms`` or ``time_usec``), or None."""
    boot_ms = getattr(msg, "time_boot_ms", None)
    if boot_ms is not None:
        return int(boot_ms) * 1_000_000
    usec = getattr(msg, "time_usec", None)
    if usec is not None and 0 < int(usec) < UNIX_USEC_THRESHOLD:
        return int(usec) * 1000
    return None


def _finite(*values) -> bool:
    return all(math.isfinite(float(v)) for v in values)


@dataclass
class ConverterStats:
    converted: dict[str, int] = field(default_factory=dict)
    nan: int = 0
    out_of_range: int = 0
    other_sensor: int = 0  # DISTANCE_SENSOR of another orientation
    unsupported_frame: int = 0


class TelemetryConverter:
    """MAVLink message -> sample; counts what it converted and what it rejected.

    =============================== ======================================================
    ATTITUDE                        orientation (Euler NED/FRD -> quaternion ENU/FLU)
    ATTITUDE_QUATERNION             orientation (``repr_offset_q`` is ignored, as mavros does)
    LOCAL_POSITION_NED              position ENU
    ODOMETRY (frame LOCAL_NED,      position ENU + orientation, one instant
    child BODY_FRD)
    DISTANCE_SENSOR                 range_m, only from the configured sensor orientation
    GIMBAL_DEVICE_ATTITUDE_STATUS,  gimbal_orientation as reported: roll and pitch
    MOUNT_ORIENTATION               relative to the horizon, yaw relative to the vehicle
                                    (frame ``base_stabilized``) or to north (``map``)
    =============================== ======================================================

    Each message gives one sample holding only its own fields, stamped by the caller (the
    autopilot time mapped onto the host/image clock). Non-finite or impossible values are
    rejected and counted, never passed on.
    """

    def __init__(self, range_orientation: int | None = MAV_SENSOR_ROTATION_NONE):
        self.range_orientation = range_orientation  # None: any distance sensor
        self.stats = ConverterStats()

    def convert(self, msg, stamp_ns: int) -> TelemetrySample | None:
        mtype = msg.get_type()
        handler = getattr(self, "_" + mtype.lower(), None) if mtype in TELEMETRY_TYPES else None
        if handler is None:
            return None
        sample = handler(msg, int(stamp_ns))
        if sample is not None:
            self.stats.converted[mtype] = self.stats.converted.get(mtype, 0) + 1
        return sample

    # -- attitude ---------------------------------------------------------
    @staticmethod
    def _vehicle_attitude(q_ned_frd: frames.Quat, stamp_ns: int) -> TelemetrySample:
        return TelemetrySample(stamp_ns, orientation=frames.orientation_ned_frd_to_enu_flu(q_ned_frd))

    def _attitude(self, m, stamp_ns):
        if not _finite(m.roll, m.pitch, m.yaw):
            self.stats.nan += 1
            return None
        eps = 1e-3
        if abs(m.roll) > math.pi + eps or abs(m.pitch) > math.pi / 2 + eps or abs(m.yaw) > 2 * math.pi + eps:
            self.stats.out_of_range += 1
            return None
        return self._vehicle_attitude(frames.quaternion_from_rpy(m.roll, m.pitch, m.yaw), stamp_ns)

    def _unit_q(self, q_wxyz) -> frames.Quat | None:
        if not _finite(*q_wxyz):
            self.stats.nan += 1
            return None
        norm = math.sqrt(sum(float(c) ** 2 for c in q_wxyz))
        if not 0.9 < norm < 1.1:  # float32 transport keeps |q| within 1e-6; anything else is corrupt
            self.stats.out_of_range += 1
            return None
        return frames.quat_normalize(frames.from_mavlink_q(q_wxyz))

    def _attitude_quaternion(self, m, stamp_ns):
        q = self._unit_q((m.q1, m.q2, m.q3, m.q4))
        return None if q is None else self._vehicle_attitude(q, stamp_ns)

    # -- position ---------------------------------------------------------
    def _position(self, x, y, z) -> tuple[float, float, float] | None:
        if not _finite(x, y, z):
            self.stats.nan += 1
            return None
        if max(abs(x), abs(y), abs(z)) > MAX_POSITION_M:
            self.stats.out_of_range += 1
            return None
        return frames.position_ned_to_enu(x, y, z)

    def _local_position_ned(self, m, stamp_ns):
        p = self._position(m.x, m.y, m.z)
        return None if p is None else TelemetrySample(stamp_ns, position_m=p)

    def _odometry(self, m, stamp_ns):
        if m.frame_id != MAV_FRAME_LOCAL_NED or m.child_frame_id != MAV_FRAME_BODY_FRD:
            self.stats.unsupported_frame += 1
            return None
        p = self._position(m.x, m.y, m.z)
        q = self._unit_q(m.q) if p is not None else None
        if q is None:
            return None
        sample = self._vehicle_attitude(q, stamp_ns)
        sample.position_m = p
        return sample

    # -- range ------------------------------------------------------------
    def _distance_sensor(self, m, stamp_ns):
        if self.range_orientation is not None and m.orientation != self.range_orientation:
            self.stats.other_sensor += 1
            return None
        # ArduPilot reports max_distance + 1 (or 0) when it has no reading.
        if not m.min_distance <= m.current_distance <= m.max_distance:
            self.stats.out_of_range += 1
            return None
        return TelemetrySample(stamp_ns, range_m=m.current_distance / 100.0)

    # -- gimbal -----------------------------------------------------------
    @staticmethod
    def _gimbal(q_gimbal: frames.Quat, yaw_in_earth: bool, stamp_ns: int) -> TelemetrySample:
        """Gimbal attitude (roll/pitch w.r.t. the horizon) in the frame it is given in.

        It is not made relative to the body here: the latest vehicle attitude is up to
        one ATTITUDE period older than the gimbal sample, and a stabilised camera would
        take the body's jitter and noise from it. The drift compensator composes the
        camera attitude with the vehicle heading interpolated at each frame instead.
        """
        if yaw_in_earth:
            return TelemetrySample(stamp_ns, gimbal_orientation=frames.orientation_ned_frd_to_enu_flu(q_gimbal),
                                   gimbal_frame="map")
        # relative to the level heading frame, FRD -> FLU as between two bodies
        return TelemetrySample(stamp_ns, gimbal_orientation=frames.relative_frd_to_flu(q_gimbal),
                               gimbal_frame="base_stabilized")

    def _gimbal_device_attitude_status(self, m, stamp_ns):
        q = self._unit_q(m.q)
        if q is None:
            return None
        flags = int(m.flags)
        if flags & GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME:
            earth = True
        elif flags & GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME:
            earth = False
        else:  # legacy devices: yaw lock means an earth-referenced yaw
            earth = bool(flags & GIMBAL_DEVICE_FLAGS_YAW_LOCK)
        return self._gimbal(q, earth, stamp_ns)

    def _mount_orientation(self, m, stamp_ns):
        if not _finite(m.roll, m.pitch, m.yaw):
            self.stats.nan += 1
            return None
        if max(abs(m.roll), abs(m.pitch), abs(m.yaw)) > 360.0:
            self.stats.out_of_range += 1
            return None
        q = frames.quaternion_from_rpy(*(math.radians(a) for a in (m.roll, m.pitch, m.yaw)))
        return self._gimbal(q, False, stamp_ns)

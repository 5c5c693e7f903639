"""``mavlink_bridge``: autopilot telemetry (MAVLink) as mavros-compatible topics.

Publishes (reliable, relative names: mavros' names in the root namespace)
``mavros/local_position/pose`` (PoseStamped, ENU ``map``), ``mavros/imu/data`` (Imu, body FLU
in ENU), ``mavros/mount_control/orientation`` (QuaternionStamped, gimbal relative to the
body), ``mavros/rangefinder/rangefinder`` (Range, m) and ``/diagnostics``. ``connection`` is
a pymavlink string (:mod:`bladevib_ros.io.mavlink_link`, stamps on the ROS clock by
TIMESYNC) or a ``.tlog`` replayed at the recorded pace or following ``/clock``
(:class:`MavlinkBridge`).
"""
from __future__ import annotations

import sys
from pathlib import Path

from rclpy.clock import Clock, ClockType

from bladevib_ros.core.types import TelemetrySample
from bladevib_ros.io.mavlink_link import (DEFAULT_RATES_HZ, MAV_COMP_ID_ONBOARD_COMPUTER, LinkConfig, LinkConfigError,
                                          MavlinkLink, load_signing_key, parse_rates)
from bladevib_ros.io.tlog import load_tlog_telemetry
from bladevib_ros.nodes.common import PROBLEM_HOLD_S, PUBLISHER_DEPTH, Diagnostics, LeanNode, declare
from bladevib_ros.nodes.entry import node_main
from bladevib_ros.nodes.telemetry_msgs import TOPIC_TYPES, telemetry_to_msgs

_STEADY = Clock(clock_type=ClockType.STEADY_TIME)
TLOG_TIMINGS = ("recorded", "clock")
# Counted and reported as problems; "foreign" is only counted (other components are normal on a bus).
PROBLEM_COUNTERS = ("garbage", "crc_errors", "signature_errors", "nan", "out_of_range",
                    "io_errors", "open_errors", "link_losses", "reboots_detected", "rate_not_met",
                    "data_stream_fallbacks", "interval_refused", "command_timeouts", "tlog_errors",
                    "internal_errors")
LEVEL_OF_STATE = {"connected": "OK", "opening": "WARN", "waiting": "WARN", "lost": "ERROR"}


class MavlinkBridge(LeanNode):
    """Live MAVLink link or tlog replay -> mavros topics.

    ``connection``: ``udpin:0.0.0.0:14550``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, a serial
    device with ``baud``. A path ending in ``.tlog`` is replayed, stamped with the recorded
    receive times (:mod:`bladevib_ros.io.tlog`), at the recorded pace (``tlog_timing: recorded``)
    or following the ROS clock (``tlog_timing: clock``, with ``use_sim_time`` and the bag
    player's ``/clock``), so that telemetry stays in lockstep with the images.
    ``/diagnostics``: link state, stream rates requested/achieved, time offset and source, RTT,
    counters of rejected packets and values. Bad packets, values, link loss and reboots are
    counted and reported; the node keeps running. A parameter that cannot work (unknown
    message name, unreadable key file or tlog) stops the node at start with a one-line error.
    """

    def __init__(self, **kwargs):
        super().__init__("mavlink_bridge", **kwargs)
        self.connection = declare(self, "connection", "udpin:0.0.0.0:14550",
                                  "pymavlink connection string (udpin:/udpout:/tcp:/serial device) or a .tlog path")
        baud = declare(self, "baud", 921600, "serial baud rate", min_value=1200, max_value=12_000_000)
        target_system = declare(self, "target_system", 1, "autopilot system id (0 = first vehicle heard)",
                                min_value=0, max_value=255)
        target_component = declare(self, "target_component", 1,
                                   "autopilot component id (0 = that of the vehicle's HEARTBEAT)",
                                   min_value=0, max_value=255)
        source_system = declare(self, "source_system", 1, "our system id (a companion shares the vehicle's)",
                                min_value=1, max_value=255)
        source_component = declare(self, "source_component", MAV_COMP_ID_ONBOARD_COMPUTER,
                                   "our component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER)", min_value=1, max_value=255)
        rates = declare(self, "stream_rates", [f"{k}:{v:g}" for k, v in DEFAULT_RATES_HZ.items()],
                        "messages and rates to request, NAME:HZ (ATTITUDE or ATTITUDE_QUATERNION, "
                        "LOCAL_POSITION_NED or ODOMETRY, DISTANCE_SENSOR, GIMBAL_DEVICE_ATTITUDE_STATUS "
                        "or MOUNT_ORIENTATION)")
        key_file = declare(self, "signing_key_file", "",
                           "MAVLink 2 signing key file (32 bytes, 64 hex digits or a passphrase); '' = no signing")
        range_orientation = declare(self, "range_orientation", 0,
                                    "MAV_SENSOR_ORIENTATION of the DISTANCE_SENSOR to use (0 forward, 25 down, -1 any)",
                                    min_value=-1, max_value=100)
        link_timeout_s = declare(self, "link_timeout_s", 3.0, "silence after which the link is lost",
                                 min_value=0.5, max_value=60.0)
        record_tlog = declare(self, "record_tlog", "",
                              "live link: append every packet with its receive time to this .tlog ('' = off)")
        self.tlog_timing = declare(self, "tlog_timing", "recorded",
                                   "tlog replay pace: recorded (receive times) or clock (follow the ROS clock)")
        if self.tlog_timing not in TLOG_TIMINGS:
            raise LinkConfigError(f"tlog_timing must be one of {', '.join(TLOG_TIMINGS)}, got {self.tlog_timing!r}")

        self.diag = Diagnostics(self, hold_s=PROBLEM_HOLD_S)
        self._pubs = {t: self.create_publisher(cls, t.lstrip("/"), PUBLISHER_DEPTH) for t, cls in TOPIC_TYPES.items()}
        self._last_orientation = None
        self._reported: dict[str, int] = {}
        self.link: MavlinkLink | None = None
        self._replay: list[TelemetrySample] = []
        self._replay_index = 0
        orientation = None if range_orientation < 0 else range_orientation
        if self.connection.lower().endswith(".tlog"):
            self._open_tlog(Path(self.connection), orientation)
        else:
            config = LinkConfig(self.connection, baud=baud, target_system=target_system,
                                target_component=target_component, source_system=source_system,
                                source_component=source_component, rates_hz=parse_rates(list(rates)),
                                signing_key=load_signing_key(key_file) if key_file else None,
                                link_timeout_s=link_timeout_s, range_orientation=orientation,
                                tlog_path=record_tlog or None)
            self.link = MavlinkLink(config)
            self.link.start()
            self.diag.set("signing", "on" if key_file else "off")
            if record_tlog:
                self.diag.set("recording", record_tlog)
            self.diag.state("WARN", f"waiting for a HEARTBEAT on {self.connection}")
        self.create_timer(0.005, self._step, clock=_STEADY)
        self.create_timer(1.0, self._report, clock=_STEADY)

    # -- tlog -------------------------------------------------------------
    def _open_tlog(self, path: Path, orientation) -> None:
        tlog = load_tlog_telemetry(path, range_orientation=orientation)
        self._replay = tlog.samples
        self._replay_start = (_STEADY.now().nanoseconds, tlog.samples[0].stamp_ns if tlog.samples else 0)
        s = tlog.stats
        for key in ("records", "garbage_bytes", "crc_errors", "truncated", "foreign", "reboots"):
            self.diag.count(f"tlog_{key}", getattr(s, key))
        self.diag.set("time_source", tlog.time_source)
        self.diag.set("tlog", str(path))
        if not self._replay:
            self.diag.problem("WARN", f"{path} holds no usable telemetry", "tlog_empty")
        else:
            self.diag.state("OK", f"replaying {len(self._replay)} samples ({self.tlog_timing} timing)")
        if self.tlog_timing == "clock" and not self.get_parameter("use_sim_time").value:
            self.diag.problem("WARN", "tlog_timing 'clock' without use_sim_time follows the system clock")

    def _replay_now_ns(self) -> int:
        if self.tlog_timing == "clock":
            return self.get_clock().now().nanoseconds
        steady0, stamp0 = self._replay_start
        return stamp0 + (_STEADY.now().nanoseconds - steady0)

    # -- publishing -------------------------------------------------------
    def _step(self) -> None:
        if self.link is not None:
            samples = self.link.drain()
        else:
            now_ns = self._replay_now_ns()
            start = self._replay_index
            while self._replay_index < len(self._replay) and self._replay[self._replay_index].stamp_ns <= now_ns:
                self._replay_index += 1
            samples = self._replay[start:self._replay_index]
            if samples and self._replay_index == len(self._replay):
                self.diag.state("OK", "tlog replay finished")
        for sample in samples:
            self._publish(sample)

    def _publish(self, sample: TelemetrySample) -> None:
        if sample.orientation is not None:
            self._last_orientation = sample.orientation
        for topic, msg in telemetry_to_msgs(sample, self._last_orientation):
            self._pubs[topic].publish(msg)
            self.diag.count("published")

    def _report(self) -> None:
        if self.link is None:
            self.diag.set("replayed", self._replay_index)
            return
        st = self.link.status()
        self.diag.set("link_state", st.state)
        self.diag.set("target", f"{st.target[0]}/{st.target[1]}")
        self.diag.set("time_source", st.time_source)
        # full precision: an epoch-sized offset in %.6g would lose everything below 1000 s
        self.diag.set("time_offset_s", f"{st.offset_ns * 1e-9:.6f}" if st.offset_ns is not None else "unknown")
        self.diag.set("rtt_ms", f"{st.rtt_ms:.3f}" if st.rtt_ms is not None else "unknown")
        self.diag.set("reboots", st.reboots)
        for name, hz in st.requested_hz.items():
            self.diag.set(f"rate_{name}", f"{st.achieved_hz[name]:.1f}/{hz:g} Hz ({st.streams[name]})")
        self.diag.counters.update(st.counters)
        # The link state sets the level, except that a problem keeps it raised for PROBLEM_HOLD_S.
        self.diag.state(LEVEL_OF_STATE[st.state], f"link {st.state} ({self.connection})")
        for key in PROBLEM_COUNTERS:
            n = st.counters.get(key, 0)
            if n > self._reported.get(key, 0):
                detail = f": {st.last_error}" if key in ("io_errors", "open_errors") and st.last_error else ""
                self.diag.problem("WARN", f"{key} +{n - self._reported.get(key, 0)}{detail}")
                self._reported[key] = n

    def close(self) -> None:
        if self.link is not None:
            self.link.close()


def main(args=None) -> int:
    return node_main("mavlink_bridge", MavlinkBridge, args)


if __name__ == "__main__":
    sys.exit(main())

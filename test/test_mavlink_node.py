"""The mavlink_bridge node: live against the fake autopilot, and tlog replay into mavros topics."""
import socket
import time
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock

from bladevib_ros.io.mavlink_link import LinkConfigError
from bladevib_ros.io.tlog import read_tlog_telemetry
from bladevib_ros.nodes.mavlink_bridge import MavlinkBridge
from bladevib_ros.nodes.telemetry_msgs import (GIMBAL_TOPIC, IMU_TOPIC, POSE_TOPIC, RANGE_TOPIC, TOPIC_TYPES,
                                               msg_to_telemetry, telemetry_to_msgs)
from fake_autopilot import TRUTH_RANGE_CM, FakeAutopilot
from tracker_data import SHARED_DATA

SITL = SHARED_DATA / "flightlogs" / "sitl_arduplane_quadplane_vtol.tlog"


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Listener(Node):
    def __init__(self, **kwargs):
        super().__init__("listener", **kwargs)
        self.got = {t: [] for t in TOPIC_TYPES}
        self.diag = []
        qos = QoSProfile(depth=1000)
        for topic, cls in TOPIC_TYPES.items():
            self.create_subscription(cls, topic, lambda m, t=topic: self.got[t].append(m), qos)
        self.create_subscription(DiagnosticArray, "/diagnostics", self.diag.append, qos)
        self.clock_pub = self.create_publisher(Clock, "/clock", 10)

    def diag_values(self, name="mavlink_bridge"):
        for arr in reversed(self.diag):
            for st in arr.status:
                if st.name == name:
                    return {kv.key: kv.value for kv in st.values}, st
        return {}, None


def spin(executor, seconds, until=None):
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        executor.spin_once(timeout_sec=0.02)
        if until is not None and until():
            return True
    return until is None


def make(ctx, **params):
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    node = MavlinkBridge(context=ctx, parameter_overrides=overrides)
    listener = Listener(context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(listener)
    return node, listener, ex


def test_live_link_publishes_mavros_topics(ros_context):
    port = free_udp_port()
    node, listener, ex = make(ros_context, connection=f"udpin:127.0.0.1:{port}")
    ap = FakeAutopilot(port).start()
    try:
        assert spin(ex, 6.0, until=lambda: listener.diag_values()[0].get("time_source") == "timesync"
                    and all(len(v) > 5 for v in listener.got.values()))
        values, status = listener.diag_values()
        assert values["link_state"] == "connected" and float(values["rtt_ms"]) < 10
        assert abs(float(values["time_offset_s"]) - (time.time_ns() - ap.boot_ns_at(time.time_ns())) * 1e-9) < 1e-3
        pose = listener.got[POSE_TOPIC][-1]
        assert pose.header.frame_id == "map" and pose.pose.position.z == pytest.approx(30.0, abs=0.1)  # 30 m up
        imu = listener.got[IMU_TOPIC][-1]
        assert imu.header.frame_id == "base_link" and imu.angular_velocity_covariance[0] == -1
        assert pose.pose.orientation.w != 1.0  # filled from the latest attitude, as mavros does
        assert listener.got[RANGE_TOPIC][-1].range == pytest.approx(TRUTH_RANGE_CM / 100)
        s = msg_to_telemetry(GIMBAL_TOPIC, listener.got[GIMBAL_TOPIC][-1])
        assert s.gimbal_orientation is not None
        now = time.time_ns()
        assert all(now - 2e9 < msg_to_telemetry(POSE_TOPIC, m).stamp_ns < now for m in listener.got[POSE_TOPIC][-5:])
        # a fault on the link is reported (WARN, counter, message) and the node goes on
        ap.send_raw(ap.bad_crc_packet())
        n_before = len(listener.got[IMU_TOPIC])
        assert spin(ex, 2.5, until=lambda: int(listener.diag_values()[0].get("crc_errors", 0)) == 1)
        values, status = listener.diag_values()
        assert status.level == b"\x01" and "crc_errors +1" in values["last_problem"]
        assert len(listener.got[IMU_TOPIC]) > n_before + 20
    finally:
        ap.close()
        node.close()
        node.destroy_node()
        listener.destroy_node()


@pytest.mark.parametrize("source", ["sitl", "simulator"])
def test_tlog_replay_follows_clock(ros_context, source):
    if source == "sitl":
        path = SITL
    else:
        sim = pytest.importorskip("bladevib_ros.sim")
        try:
            path = Path(sim.ensure_session("ideal", duration_s=5)) / "telemetry.tlog"
        except Exception as exc:  # the simulator is another piece of work
            pytest.skip(f"simulator unavailable: {exc}")
    samples = read_tlog_telemetry(path)
    node, listener, ex = make(ros_context, connection=str(path), tlog_timing="clock", use_sim_time=True)
    try:
        t0 = samples[0].stamp_ns
        t_end = t0 + 5_000_000_000
        for t in range(t0, t_end + 1, 100_000_000):
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(t, 1_000_000_000)
            listener.clock_pub.publish(msg)
            spin(ex, 0.03)
        spin(ex, 0.2)
        expected = {}
        last_orientation = None
        for s in samples:
            if s.stamp_ns <= t_end:
                for topic, m in telemetry_to_msgs(s, last_orientation):
                    expected.setdefault(topic, []).append(m)
                last_orientation = s.orientation or last_orientation
        assert expected
        for topic, msgs in expected.items():
            got = listener.got[topic]
            assert len(got) == len(msgs), topic
            for a, b in zip(got, msgs):
                sa, sb = msg_to_telemetry(topic, a), msg_to_telemetry(topic, b)
                assert sa.stamp_ns == sb.stamp_ns
                for field in ("orientation", "position_m", "range_m", "gimbal_orientation"):
                    va, vb = getattr(sa, field), getattr(sb, field)
                    assert (va is None and vb is None) or va == pytest.approx(vb, rel=1e-6)  # float32 in Range
        assert not any(listener.got[t] for t in TOPIC_TYPES if t not in expected)
    finally:
        node.close()
        node.destroy_node()
        listener.destroy_node()


def test_bad_parameters_stop_the_node(ros_context):
    with pytest.raises(LinkConfigError):
        MavlinkBridge(context=ros_context, parameter_overrides=[Parameter("tlog_timing", value="fast")])
    with pytest.raises(LinkConfigError):
        MavlinkBridge(context=ros_context, parameter_overrides=[
            Parameter("connection", value=f"udpin:127.0.0.1:{free_udp_port()}"),
            Parameter("stream_rates", value=["NO_SUCH_MESSAGE:10"])])


def test_msg_to_telemetry_rejects_bad_messages():
    from geometry_msgs.msg import Quaternion
    from sensor_msgs.msg import Imu, Range
    imu = Imu()
    imu.orientation.x = float("nan")
    with pytest.raises(ValueError):
        msg_to_telemetry(IMU_TOPIC, imu)
    with pytest.raises(ValueError):
        msg_to_telemetry(IMU_TOPIC, Imu(orientation=Quaternion(w=0.0)))  # zero quaternion
    with pytest.raises(ValueError):
        msg_to_telemetry(RANGE_TOPIC, Range(min_range=0.2, max_range=40.0, range=50.0))
    with pytest.raises(ValueError):
        msg_to_telemetry("/camera/image_raw", Imu())


def test_tlog_replay_at_recorded_pace(ros_context):
    samples = read_tlog_telemetry(SITL)
    node, listener, ex = make(ros_context, connection=str(SITL), tlog_timing="recorded")
    try:
        t_start = time.monotonic()
        spin(ex, 1.5)
        elapsed_ns = (time.monotonic() - t_start) * 1e9
        n_pose = len(listener.got[POSE_TOPIC])
        t0 = samples[0].stamp_ns
        # what the recorded pace allows after 1.5 s (node start to here: a little less)
        upper = sum(1 for s in samples if s.position_m is not None and s.stamp_ns <= t0 + elapsed_ns)
        lower = sum(1 for s in samples if s.position_m is not None and s.stamp_ns <= t0 + elapsed_ns - 0.5e9)
        assert lower <= n_pose <= upper and n_pose < len([s for s in samples if s.position_m is not None])
        values, _ = listener.diag_values()
        assert values["time_source"] == "envelope" and int(values["tlog_records"]) == 23894
    finally:
        node.close()
        node.destroy_node()
        listener.destroy_node()

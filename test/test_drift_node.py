"""drift_compensator node in-process: tracks + camera_info + mavros telemetry -> displacement (mm)."""
from dataclasses import replace

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, PointCloud2
from std_msgs.msg import Header

from bladevib_ros.sim.hover import CONDITIONS, make_session
from bladevib_ros.io.points import dump_points
from bladevib_ros.nodes.drift_compensator import DriftCompensatorNode
from bladevib_ros.nodes.messages import msg_to_displacement, tracks_to_msg
from bladevib_ros.nodes.telemetry_msgs import TOPIC_TYPES, ns_to_stamp, telemetry_to_msgs

RANGE_DRIFT = CONDITIONS[1]


def _camera_info(session):
    c = session.condition
    K = np.asarray(session.camera.P)[:, :3]
    return CameraInfo(width=c.width, height=c.height, distortion_model="plumb_bob", d=[0.0] * 5,
                      k=[float(v) for v in K.ravel()], r=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                      p=[float(v) for v in np.asarray(session.camera.P).ravel()])


DISCOVERY_S = 10.0  # DDS discovery on a loaded 2-core machine can take more than 2 s


def _spin_until(executor, cond, timeout_s=2.0):
    import time
    end = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.005)
    return cond()


@pytest.fixture
def graph(ros_context, tmp_path):
    session = make_session(replace(RANGE_DRIFT, duration_s=5.0))
    points_file = tmp_path / "points.yaml"
    points_file.write_text(dump_points(session.points))
    node = DriftCompensatorNode(context=ros_context, parameter_overrides=[
        Parameter("points_file", value=str(points_file)), Parameter("mode", value="fused"),
        Parameter("smoothing_lag_frames", value=0)])  # causal: one displacement per tracks message at once
    from rclpy.node import Node
    test = Node("drift_test", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(test)
    try:
        yield session, node, test, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        test.destroy_node()


def test_node_publishes_displacement_and_drift_with_the_image_stamp(graph):
    session, node, test, executor = graph
    got, drift, diags = [], [], []
    test.create_subscription(PointCloud2, "displacement", got.append, 100)
    test.create_subscription(Vector3Stamped, "drift", drift.append, 100)
    test.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 100)
    pub_tracks = test.create_publisher(PointCloud2, "tracks", 10)
    pub_info = test.create_publisher(CameraInfo, "camera/camera_info", 10)
    pub_tel = {topic: test.create_publisher(t, topic, 50) for topic, t in TOPIC_TYPES.items()}
    assert _spin_until(executor, lambda: pub_tracks.get_subscription_count() > 0 and pub_info.get_subscription_count() > 0
                       and all(p.get_subscription_count() > 0 for p in pub_tel.values()), DISCOVERY_S)
    tel = session.telemetry
    j = n_tel = 0
    frames = session.frames
    n_before_info = 5  # tracks before camera_info are kept and processed when it arrives
    for i, fr in enumerate(frames):
        # the telemetry that has arrived when the frame's tracks do: past its horizon (stamp + telemetry_lead_s)
        while j < len(tel) and tel[j].stamp_ns <= fr.stamp_ns + 200_000_000:
            for topic, msg in telemetry_to_msgs(tel[j]):
                pub_tel[topic].publish(msg)
                n_tel += 1
            j += 1
            # one sample at a time: sensor-data QoS keeps 5 messages per topic (the first 0.2 s would overflow)
            assert _spin_until(executor, lambda: node.diag.counters.get("telemetry_in", 0) >= n_tel)
        pub_tracks.publish(tracks_to_msg(Header(stamp=ns_to_stamp(fr.stamp_ns), frame_id="camera"), fr))
        # sensor-data QoS keeps 5 messages: deliver each frame before the next
        assert _spin_until(executor, lambda: node.diag.counters.get("tracks_in", 0) >= i + 1)
        if i == n_before_info:
            info = _camera_info(session)
            info.header.stamp = ns_to_stamp(fr.stamp_ns)
            assert not got
            pub_info.publish(info)
        if i >= n_before_info:
            assert _spin_until(executor, lambda: len(got) >= i + 1), f"frame {i} not delivered"
    assert _spin_until(executor, lambda: len(drift) == len(frames))
    blade_ids = [p.id for p in session.points.points]
    out = [msg_to_displacement(m, blade_ids) for m in got]
    assert [o.stamp_ns for o in out] == [f.stamp_ns for f in frames]
    assert [d.header.stamp for d in drift] == [m.header.stamp for m in got]
    est = np.array([o.dx_mm for o in out])
    truth = session.truth_mm[:, :, 0]
    t = np.array([f.stamp_ns for f in frames]) / 1e9
    err = est[t > 1.0] - truth[t > 1.0]
    assert np.sqrt(np.mean(err ** 2)) < 0.2
    assert 1.6 < drift[-1].vector.z < 1.9  # mm/px at 2.5 m, f = 1400 px
    assert _spin_until(executor, lambda: any(
        any(kv.key == "telemetry_latency_ms" for kv in s.values) for d in diags for s in d.status
        if s.name == "drift_compensator"), timeout_s=3.0)
    # the tower/blade depth ratio measured from the fixed points' spacing and the rangefinder (same plane here)
    assert abs(float(node.diag.values["depth_ratio"]) - 1.0) < 1e-3


def test_bad_inputs_are_counted_and_the_node_keeps_running(graph):
    session, node, test, executor = graph
    got = []
    test.create_subscription(PointCloud2, "displacement", got.append, 100)
    pub_tracks = test.create_publisher(PointCloud2, "tracks", 10)
    pub_info = test.create_publisher(CameraInfo, "camera/camera_info", 10)
    pub_imu = test.create_publisher(TOPIC_TYPES["/mavros/imu/data"], "/mavros/imu/data", 10)
    gimbal_topic = "/mavros/mount_control/orientation"
    pub_gimbal = test.create_publisher(TOPIC_TYPES[gimbal_topic], gimbal_topic, 10)
    assert _spin_until(executor, lambda: pub_tracks.get_subscription_count() > 0 and pub_info.get_subscription_count() > 0
                       and pub_imu.get_subscription_count() > 0 and pub_gimbal.get_subscription_count() > 0, DISCOVERY_S)
    bad_info = CameraInfo(width=640, height=480)  # not calibrated
    pub_info.publish(bad_info)
    assert _spin_until(executor, lambda: node.diag.counters.get("bad_camera_info", 0) == 1)
    pub_info.publish(_camera_info(session))
    assert _spin_until(executor, lambda: node.diag.counters.get("bad_camera_info", 0) == 1 and node._comp is not None)
    imu = TOPIC_TYPES["/mavros/imu/data"]()
    imu.orientation.w = float("nan")
    pub_imu.publish(imu)
    assert _spin_until(executor, lambda: node.diag.counters.get("bad_telemetry", 0) == 1)
    gimbal = TOPIC_TYPES[gimbal_topic]()
    gimbal.header.frame_id, gimbal.quaternion.w = "camera", 1.0  # a frame the gimbal attitude cannot be in
    pub_gimbal.publish(gimbal)
    assert _spin_until(executor, lambda: node.diag.counters.get("bad_telemetry", 0) == 2)
    fr = session.frames[0]
    wrong = replace(fr, x=fr.x[:2], y=fr.y[:2], scale=fr.scale[:2], confidence=fr.confidence[:2], valid=fr.valid[:2])
    pub_tracks.publish(tracks_to_msg(Header(stamp=ns_to_stamp(fr.stamp_ns)), wrong))
    assert _spin_until(executor, lambda: node.diag.counters.get("dropped_bad_tracks", 0) == 1)
    for fr in session.frames[:3] + session.frames[100:102]:
        pub_tracks.publish(tracks_to_msg(Header(stamp=ns_to_stamp(fr.stamp_ns)), fr))
        assert _spin_until(executor, lambda n=len(got): len(got) == n + 1)
    # a late frame (stamp before the previous one) is dropped and counted
    pub_tracks.publish(tracks_to_msg(Header(stamp=ns_to_stamp(session.frames[99].stamp_ns)), session.frames[99]))
    assert _spin_until(executor, lambda: node.diag.counters.get("dropped_bad_tracks", 0) == 2)
    # a replay that starts over (more than 1 s back): the compensator restarts
    pub_tracks.publish(tracks_to_msg(Header(stamp=ns_to_stamp(session.frames[0].stamp_ns)), session.frames[0]))
    assert _spin_until(executor, lambda: len(got) == 6)
    assert node.diag.counters.get("restarts", 0) == 1


def test_memory_stays_bounded_while_a_replay_loops_without_tracks(graph):
    """bag_player looping (soak: 2x real time) while no tracks come (tracker busy or down): the
    node restarts its compensator only on a tracks stamp jump, so the compensator's telemetry
    must bound itself. Before TelemetryBuffer started a field over on a stamp jump back it kept
    every sample of every pass (~200 B each, without bound)."""
    session, node, test, executor = graph
    node._on_camera_info(_camera_info(session))  # callbacks called directly: the structure, not DDS, is tested
    msgs = [tm for sample in session.telemetry for tm in telemetry_to_msgs(sample)]
    per_pass = {}
    for _ in range(12):
        for topic, msg in msgs:
            node._on_telemetry(topic, msg)
        sizes = {f: len(ts) for f, ts in node._comp.telemetry._t.items()}
        per_pass = per_pass or sizes  # after the first pass
        assert sizes == per_pass
    assert node.diag.counters["telemetry_in"] == 12 * len(msgs) and "restarts" not in node.diag.counters
    assert max(len(node._pending_telemetry), len(node._telemetry_since_tracks)) <= node._pending_telemetry.maxlen
    # and the compensator works on the current pass: displacement for its frames
    got = []
    node._pub.publish = got.append
    for fr in session.frames[:30]:
        node._on_tracks(tracks_to_msg(Header(stamp=ns_to_stamp(fr.stamp_ns), frame_id="camera"), fr))
    assert len(got) == 30
    frames = [msg_to_displacement(m, [p.id for p in session.points.points]) for m in got]
    assert all(f.valid.all() for f in frames[5:])


def _look_ahead_node(ros_context, tmp_path, session, **params):
    points_file = tmp_path / "points_lead.yaml"
    points_file.write_text(dump_points(session.points))
    node = DriftCompensatorNode(context=ros_context, parameter_overrides=[
        Parameter("points_file", value=str(points_file)), *(Parameter(k, value=v) for k, v in params.items())])
    node._on_camera_info(_camera_info(session))  # callbacks called directly: arrival order is the test's
    published = []
    node._pub.publish = published.append
    return node, published


def _as_received(session):
    """Telemetry and tracks as the node decodes them (mavros messages, PointCloud2), with the messages."""
    from bladevib_ros.nodes.messages import msg_to_tracks
    from bladevib_ros.nodes.telemetry_msgs import msg_to_telemetry

    tel = [(s.stamp_ns, topic, msg) for s in session.telemetry for topic, msg in telemetry_to_msgs(s)]
    tracks = [tracks_to_msg(Header(stamp=ns_to_stamp(f.stamp_ns), frame_id="camera"), f) for f in session.frames]
    return tel, tracks, sorted((msg_to_telemetry(t, m) for _, t, m in tel), key=lambda s: s.stamp_ns), [msg_to_tracks(m) for m in tracks]


def test_a_frame_waits_for_its_telemetry_and_then_equals_offline(ros_context, tmp_path):
    """Live order: a frame's tracks arrive 30 ms after its stamp, the telemetry of its instant (stamped
    40 ms late) later still. The node holds each frame until telemetry past stamp + telemetry_lead_s
    has come, so its output is bit-identical to pipeline.compensate (which feeds exactly that telemetry)."""
    from bladevib_ros.core.drift import DriftParams
    from bladevib_ros.pipeline import TrackedSession, compensate

    session = make_session(replace(CONDITIONS[2], duration_s=4.0))  # attitude jitter, telemetry 40 ms late
    node, published = _look_ahead_node(ros_context, tmp_path, session)
    tel, tracks, tel_samples, track_frames = _as_received(session)
    events = [(stamp, 1, topic, msg) for stamp, topic, msg in tel]  # telemetry arrives at its (late) stamp
    events += [(f.stamp_ns + 30_000_000, 0, None, m) for f, m in zip(session.frames, tracks)]
    held_on_arrival = []
    for _, kind, topic, msg in sorted(events, key=lambda e: e[:2]):
        if kind == 0:
            n = len(published)
            node._on_tracks(msg)
            held_on_arrival.append(len(published) == n)
        else:
            node._on_telemetry(topic, msg)
    node.close()  # the last frames: telemetry has ended
    assert len(published) == len(session.frames) and sum(held_on_arrival) > 0.9 * len(session.frames)
    ids = [p.id for p in session.points.points]
    live = [msg_to_displacement(m, ids) for m in published]
    offline = compensate(TrackedSession(None, session.points, session.camera, None, track_frames, tel_samples, None),
                         DriftParams(mode="fused"))
    assert [d.stamp_ns for d in live] == [d.stamp_ns for d in offline]
    tail = len(session.frames) - 6  # released by close() without all their telemetry
    np.testing.assert_array_equal(np.array([d.dx_mm for d in live[:tail]]), np.array([d.dx_mm for d in offline[:tail]]))
    np.testing.assert_array_equal(np.array([d.dy_mm for d in live[:tail]]), np.array([d.dy_mm for d in offline[:tail]]))
    assert node.diag.counters.get("telemetry_wait_timeouts", 0) <= 6 and node.diag.values["held"] == "0"


def test_a_frame_is_released_after_telemetry_wait_s_when_telemetry_stops(ros_context, tmp_path):
    session = make_session(replace(RANGE_DRIFT, duration_s=3.0))
    node, published = _look_ahead_node(ros_context, tmp_path, session, telemetry_wait_s=0.05, smoothing_lag_frames=0)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        tel, tracks, _, _ = _as_received(session)
        stop_ns = session.frames[60].stamp_ns  # the autopilot link drops here
        for _, topic, msg in tel:
            if _ <= stop_ns:
                node._on_telemetry(topic, msg)
        for i in range(50):  # their telemetry is all there: no waiting
            node._on_tracks(tracks[i])
        assert len(published) == 50 and "telemetry_wait_timeouts" not in node.diag.counters
        node._on_tracks(tracks[61])  # its horizon is past the last telemetry: held, then released by the timer
        assert len(published) == 50 and node.diag.values["held"] == "1"
        assert _spin_until(executor, lambda: len(published) == 51, timeout_s=1.0)
        assert node.diag.counters["telemetry_wait_timeouts"] == 1 and float(node.diag.values["telemetry_wait_ms"]) >= 50
        later = [i for i, f in enumerate(session.frames) if f.stamp_ns > stop_ns + 300_000_000][:5]
        for i in later:  # telemetry older than telemetry_timeout_s: the link is down, no waiting
            node._on_tracks(tracks[i])
        assert len(published) == 56 and node.diag.counters["telemetry_wait_timeouts"] == 1
        ids = [p.id for p in session.points.points]
        assert [msg_to_displacement(m, ids).stamp_ns for m in published[50:]] == [
            session.frames[i].stamp_ns for i in [61, *later]]
    finally:
        executor.shutdown()
        node.destroy_node()


def test_frames_held_for_the_smoothing_lag_come_out_when_the_stream_stops(ros_context, tmp_path):
    """smoothing_lag_frames 3: each frame comes out when the third after it has been compensated, with its own
    header, as pipeline.compensate gives it; when the tracks stop, the last three come out after lag_flush_s."""
    from bladevib_ros.core.drift import DriftParams
    from bladevib_ros.pipeline import TrackedSession, compensate

    session = make_session(replace(RANGE_DRIFT, duration_s=2.0))
    node, published = _look_ahead_node(ros_context, tmp_path, session, smoothing_lag_frames=3, lag_flush_s=0.1)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        tel, tracks, tel_samples, track_frames = _as_received(session)
        for _, topic, msg in tel:  # all telemetry first: no frame waits for it
            node._on_telemetry(topic, msg)
        for i, msg in enumerate(tracks):
            node._on_tracks(msg)
            if i < 100:  # the last frames' telemetry horizon is past the session's: they wait for it
                assert len(published) == max(i - 2, 0)
        assert _spin_until(executor, lambda: len(published) == len(tracks), timeout_s=2.0)
        ids = [p.id for p in session.points.points]
        live = [msg_to_displacement(m, ids) for m in published]
        assert [m.header.stamp for m in published] == [m.header.stamp for m in tracks]
        offline = compensate(TrackedSession(None, session.points, session.camera, None, track_frames, tel_samples,
                                            None), DriftParams(mode="fused", smoothing_lag_frames=3))
        # (the last ones, released by telemetry_wait_s without all their telemetry, and the frames smoothed over them
        # differ from offline)
        np.testing.assert_array_equal(np.array([d.dx_mm for d in live[:100]]), np.array([d.dx_mm for d in offline[:100]]))
    finally:
        executor.shutdown()
        node.destroy_node()


def test_fixed_point_mode_does_not_wait_for_telemetry(ros_context, tmp_path):
    session = make_session(replace(RANGE_DRIFT, duration_s=2.0))
    node, published = _look_ahead_node(ros_context, tmp_path, session, mode="fixed_point", smoothing_lag_frames=0)
    try:
        tel, tracks, _, _ = _as_received(session)
        for _, topic, msg in tel[:10]:
            node._on_telemetry(topic, msg)
        for m in tracks[:20]:
            node._on_tracks(m)
        assert len(published) == 20
    finally:
        node.destroy_node()


def test_tracks_with_broken_edge_normals_are_dropped_and_cost_nothing(ros_context, tmp_path):
    """A tracks cloud whose edge normal is not a unit vector (a zero row, as a foreign publisher might send) is
    dropped, counted and logged; the frames after it come out exactly as if it had never arrived."""
    session = make_session(replace(RANGE_DRIFT, duration_s=2.0))
    n = len(session.points.points)
    normals = np.full((n, 2), np.nan)
    normals[[i for i, p in enumerate(session.points.points) if not p.is_fixed]] = (0.995, -0.0998)
    frames = [replace(f, edge_normal=normals) for f in session.frames[:12]]
    broken = np.where(np.isnan(normals), np.nan, 0.0)
    header = lambda f: Header(stamp=ns_to_stamp(f.stamp_ns), frame_id="camera")  # noqa: E731
    outputs = []
    for with_broken in (False, True):
        node, published = _look_ahead_node(ros_context, tmp_path, session, mode="fixed_point",
                                           smoothing_lag_frames=0)
        try:
            for k, fr in enumerate(frames):
                if with_broken and k == 6:
                    node._on_tracks(tracks_to_msg(header(fr), replace(session.frames[12], edge_normal=broken)))
                node._on_tracks(tracks_to_msg(header(fr), fr))
            assert node.diag.counters.get("dropped_bad_tracks", 0) == int(with_broken)
            outputs.append([bytes(m.data) for m in published])
        finally:
            node.destroy_node()
    assert len(outputs[0]) == 12 and outputs[1] == outputs[0]


def test_a_burst_of_tracks_while_the_node_is_busy_is_all_compensated(ros_context, tmp_path):
    """In one process the node shares its executor (a modal window, a slow frame): 60 tracks published while it
    does not run are all compensated once it does, none lost inside a 5-deep middleware queue."""
    from rclpy.node import Node

    session = make_session(replace(RANGE_DRIFT, duration_s=2.0))
    node, published = _look_ahead_node(ros_context, tmp_path, session, mode="fixed_point")
    peer = Node("drift_burst", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(peer)
    try:
        _, tracks, _, _ = _as_received(session)
        pub = peer.create_publisher(PointCloud2, "tracks", 100)
        # >= 1: "== 1" failed twice in full runs (not alone); a previous test's participant, already gone, can stay
        # discovered until its lease ends, which a second subscriber would be
        assert _spin_until(executor, lambda: pub.get_subscription_count() >= 1, DISCOVERY_S), \
            [i.node_name for i in peer.get_subscriptions_info_by_topic("/tracks")]
        for m in tracks[:60]:
            pub.publish(m)
        assert _spin_until(executor, lambda: len(published) == 60, timeout_s=5.0)
        assert not any("drop" in k for k in node.diag.counters)
        ids = [p.id for p in session.points.points]
        assert [msg_to_displacement(m, ids).stamp_ns for m in published] == [f.stamp_ns for f in session.frames[:60]]
    finally:
        executor.shutdown()
        node.destroy_node()
        peer.destroy_node()

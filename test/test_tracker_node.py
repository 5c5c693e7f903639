"""The tracker node in a private context: tracks of a known shift, run-time points, faults."""

import numpy as np
import pytest
import yaml

from tracker_data import fork_frame, fourier_shift
from node_harness import NodeHarness

pytestmark = pytest.mark.ros

KNOBS = [(305.0, 110.0), (365.0, 110.0)]


def _points_file(path, xy):
    path.write_text(yaml.safe_dump({"points": [{"id": f"P{i + 1}", "x": x, "y": y, "size": 32}
                                               for i, (x, y) in enumerate(xy)]}))
    return str(path)


class Harness(NodeHarness):
    def __init__(self, context, points_file):
        from rclpy.parameter import Parameter
        from sensor_msgs.msg import Image, PointCloud2

        from bladevib_ros.nodes.common import SENSOR_QOS
        from bladevib_ros.nodes.tracker import Tracker

        self.node = Tracker(context=context, namespace="drone1",
                            parameter_overrides=[Parameter("points_file", value=points_file)])
        super().__init__(context, self.node)
        self.pub = self.peer.create_publisher(Image, "camera/image_rect", 10)
        self.tracks: list = []
        self.peer.create_subscription(PointCloud2, "tracks", self.tracks.append, SENSOR_QOS)
        self.spin_until(lambda: self.pub.get_subscription_count() and self.peer.count_publishers("tracks"))




    def send(self, img, stamp_s, expect=True):
        from sensor_msgs.msg import Image

        from bladevib_ros.io.images import array_to_image_fields
        msg = Image(**array_to_image_fields(np.clip(img * 255, 0, 255).astype(np.uint8), "mono8"))
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp_s), int(round((stamp_s % 1) * 1e9))
        msg.header.frame_id = "cam_optical"
        n = len(self.tracks)
        self.pub.publish(msg)
        if expect:
            self.spin_until(lambda: len(self.tracks) > n)
            return self.tracks[-1]
        for _ in range(10):
            self.executor.spin_once(timeout_sec=0.02)
        assert len(self.tracks) == n
        return None

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.peer.destroy_node()


def test_node_tracks_replaces_points_and_survives_faults(ros_context, tmp_path):
    from rclpy.parameter import Parameter

    from bladevib_ros.nodes.messages import msg_to_tracks
    img = fork_frame()
    h = Harness(ros_context, _points_file(tmp_path / "points.yaml", KNOBS))
    try:
        first = h.send(img, 10.0)
        assert first.header.frame_id == "cam_optical" and first.header.stamp.sec == 10
        msg = h.send(fourier_shift(img, 0.6, -0.4), 10.1)
        tr = msg_to_tracks(msg)
        assert msg.header.stamp.nanosec == 100_000_000
        np.testing.assert_allclose(tr.x, np.array(KNOBS)[:, 0] + 0.6, atol=0.03)  # 8-bit quantised
        np.testing.assert_allclose(tr.y, np.array(KNOBS)[:, 1] - 0.4, atol=0.03)
        assert tr.valid.all()

        h.send(img, 10.05, expect=False)  # stamp going backwards: dropped, reported
        h.spin_until(lambda: int(h.values().get("dropped_stamp_order", 0)) >= 1)

        h.send(img[:300], 10.2)  # size change: reported, restarted on the new size
        h.spin_until(lambda: int(h.values().get("size_changes", 0)) >= 1)

        bad = h.node.set_parameters([Parameter("points_file", value=str(tmp_path / "missing.yaml"))])[0]
        assert not bad.successful
        ok = h.node.set_parameters([Parameter("points_file",
                                              value=_points_file(tmp_path / "one.yaml", [(365.0, 110.0)]))])[0]
        assert ok.successful
        tr = msg_to_tracks(h.send(img, 10.3))
        assert tr.x.shape == (1,) and tr.x[0] == 365.0
        h.spin_until(lambda: "fps" in h.values() and h.values().get("lost_points") == "0")
    finally:
        h.close()


def test_points_outside_the_image_are_reported(ros_context, tmp_path):
    h = Harness(ros_context, _points_file(tmp_path / "points.yaml", [(1000.0, 110.0)]))
    try:
        h.send(fork_frame(), 1.0, expect=False)
        h.spin_until(lambda: int(h.values().get("dropped_points_outside", 0)) >= 1)
    finally:
        h.close()


def test_tracks_message_carries_the_edge_normals_and_reads_clouds_without_them():
    from std_msgs.msg import Header

    from bladevib_ros.core.types import TrackFrame
    from bladevib_ros.nodes.messages import TRACK_DTYPE_WITHOUT_NORMALS, _cloud, msg_to_tracks, tracks_to_msg

    normal = np.array([[0.995, -0.1], [np.nan, np.nan]])
    frame = TrackFrame(5, np.array([1.0, 2.0]), np.array([3.0, 4.0]), np.ones(2), np.array([9.0, 8.0]),
                       np.array([True, False]), normal)
    back = msg_to_tracks(tracks_to_msg(Header(), frame))
    np.testing.assert_array_equal(back.edge_normal, normal)
    np.testing.assert_array_equal(back.valid, frame.valid)
    old = np.zeros(2, TRACK_DTYPE_WITHOUT_NORMALS)  # a cloud recorded before the normals
    old["id"], old["x"], old["valid"] = [0, 1], [1.0, 2.0], [1, 1]
    got = msg_to_tracks(_cloud(Header(), old))
    assert got.edge_normal is None and got.x.tolist() == [1.0, 2.0]


def test_a_points_change_that_comes_late_is_taken_at_a_later_image_and_published_as_taken(ros_context, tmp_path):
    """The click asked for an image the tracker had already tracked: it takes the change at a later image (its next
    one, or the one after when the message is still on its way) and says which on /bladevib/points_applied."""
    from std_msgs.msg import String

    from bladevib_ros.io.points import load_points
    from bladevib_ros.nodes.messages import msg_to_tracks, stamp_ns_of
    from bladevib_ros.nodes.points_topic import APPLIED_TOPIC, PUBLISHER_QOS, SUBSCRIBER_QOS, TOPIC, change_text, parse_change

    img = fork_frame()
    h = Harness(ros_context, _points_file(tmp_path / "points.yaml", KNOBS[:1]))
    try:
        applied = []
        h.peer.create_subscription(String, APPLIED_TOPIC, lambda m: applied.append(parse_change(m.data)), SUBSCRIBER_QOS)
        ask = h.peer.create_publisher(String, TOPIC, PUBLISHER_QOS)
        h.spin_until(lambda: ask.get_subscription_count() and h.peer.count_publishers(APPLIED_TOPIC))
        h.send(img, 20.0)
        h.send(fourier_shift(img, 0.5, 0.0), 20.1)
        two = load_points(_points_file(tmp_path / "two.yaml", KNOBS))
        ask.publish(String(data=change_text(two, 20_000_000_000)))  # the first image: already tracked
        sent = [h.send(fourier_shift(img, 0.5 + 0.1 * k, 0.0), 20.2 + 0.1 * k) for k in range(5)]
        h.spin_until(lambda: applied)
        switched = next(stamp_ns_of(m.header) for m in sent if len(msg_to_tracks(m).x) == 2)
        assert [(c.from_stamp_ns, c.points.ids) for c in applied] == [(switched, ["P1", "P2"])]
        h.spin_until(lambda: h.values().get("points_late") == "1")
    finally:
        h.close()

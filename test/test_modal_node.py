"""The modal_identifier node in a private context: modes of a known free decay, baseline alarm, faults."""
import json

import numpy as np
import pytest
import yaml

from bladevib_ros.sim.modal_records import cantilever, free_decay, stamps
from node_harness import NodeHarness

pytestmark = pytest.mark.ros


def _files(tmp_path, truth, baseline_shift=None):
    pts = tmp_path / "points.yaml"
    pts.write_text(yaml.safe_dump({"measure_axis": "y", "mm_per_px": 1.0, "points": [
        {"id": "F1", "role": "fixed", "x": 10.0, "y": 10.0, "size": 16},
        *({"id": c, "role": "blade", "x": 100.0, "y": 50.0 + 40 * i, "size": 16} for i, c in enumerate(truth.channels))]}))
    base = ""
    if baseline_shift:
        base = str(tmp_path / "baseline.json")
        modes = [{"frequency_hz": f * baseline_shift, "damping_ratio": z, "shape": dict(zip(truth.channels, s.tolist()))}
                 for f, z, s in zip(truth.freq_hz, truth.damping, truth.shapes)]
        (tmp_path / "baseline.json").write_text(json.dumps({"modes": modes}))
    return str(pts), base


class Harness(NodeHarness):
    def __init__(self, context, points_file, baseline=""):
        from rclpy.parameter import Parameter
        from sensor_msgs.msg import PointCloud2
        from std_msgs.msg import String

        from bladevib_ros.nodes.modal_identifier import ModalIdentifierNode

        self.node = ModalIdentifierNode(context=context, namespace="drone1", parameter_overrides=[
            Parameter("points_file", value=points_file), Parameter("window_s", value=12.0),
            Parameter("hop_s", value=4.0), Parameter("baseline_file", value=baseline)])
        super().__init__(context, self.node, spin_step_s=0.02)
        self.pub = self.peer.create_publisher(PointCloud2, "displacement", 10)
        self.modes, self.json = [], []
        self.peer.create_subscription(PointCloud2, "modes", self.modes.append, 10)
        self.peer.create_subscription(String, "modes/json", self.json.append, 10)
        self.spin_until(lambda: self.pub.get_subscription_count() and self.peer.count_publishers("modes"))
        self.sent = 0



    def send(self, t_s, dy_mm, valid):
        from std_msgs.msg import Header

        from bladevib_ros.core.types import DisplacementFrame
        from bladevib_ros.nodes.messages import displacement_to_msg
        h = Header(frame_id="blade")
        h.stamp.sec, h.stamp.nanosec = int(t_s), int(round((t_s % 1) * 1e9)) % 1_000_000_000
        n = len(dy_mm)
        frame = DisplacementFrame(int(t_s * 1e9), [f"P{i + 1}" for i in range(n)], np.zeros(n), dy_mm, valid)
        self.pub.publish(displacement_to_msg(h, frame, list(range(1, n + 1))))
        self.sent += 1
        # paced as a live stream: the node has taken this sample before the next (it queues, and counts, a burst)
        self.spin_until(lambda: self.node.diag.counters.get("samples", 0) >= self.sent)


    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.peer.destroy_node()


def _signals(seed=3):
    rng = np.random.default_rng(seed)
    truth = cantilever(4, 1.5, (0.01, 0.02))
    t = 1000.0 + stamps(16.1, 60, rng, drop_fraction=0.02)
    Y, _ = free_decay(truth, t - 1000.0, 30.0, 0.1, rng)
    return truth, t, Y, rng


def test_node_publishes_the_modes_of_each_window(ros_context, tmp_path):
    from bladevib_ros.nodes.messages import msg_to_modes
    truth, t, Y, rng = _signals()
    pts, _ = _files(tmp_path, truth)
    h = Harness(ros_context, pts)
    try:
        valid = rng.random(Y.shape) > 0.01
        for ti, yi, vi in zip(t, Y, valid):
            h.send(ti, yi, vi)
        h.spin_until(lambda: len(h.modes) >= 2 and len(h.json) >= 2)  # windows ending at 1012 s and 1016 s
        msg = h.modes[0]
        assert msg.header.frame_id == "blade" and 1011.9 < msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 < 1012.2
        rec = msg_to_modes(msg)
        assert np.allclose(rec["frequency_hz"], truth.freq_hz, rtol=1e-3)
        assert np.allclose(rec["damping_ratio"], truth.damping, rtol=0.1)
        shapes = np.column_stack([rec[f"shape_{c}"] for c in truth.channels])
        assert np.allclose(shapes, truth.shapes, atol=0.02)
        assert list(rec["track_id"]) == [0, 1] and np.all(np.isnan(rec["baseline_shift_pct"]))
        doc = json.loads(h.json[0].data)
        assert [m["frequency_hz"] for m in doc["modes"]] == list(rec["frequency_hz"])
        # The next window (4-16 s) keeps both modes on their tracks; the 9.4 Hz mode (2 %) has decayed to ~1 %
        # of its start by 4 s, so it stands lower above the noise (measured 15.6 dB, 1.7 %).
        later = msg_to_modes(h.modes[1])
        assert list(later["track_id"]) == [0, 1]
        np.testing.assert_allclose(later["frequency_hz"], truth.freq_hz, rtol=5e-3)
        assert later["snr_db"][1] < rec["snr_db"][1] - 10
        # A bad message is counted, the node keeps running.
        from sensor_msgs.msg import PointCloud2
        h.pub.publish(PointCloud2(height=1, width=1, point_step=3, data=b"abc"))
        h.send(t[-1], Y[-1], valid[-1])  # out of order
        h.spin_until(lambda: h.values().get("bad_messages") == "1" and h.values().get("out_of_order") == "1")
        assert int(h.values()["windows"]) == len(h.modes)
        # the 2 % frames the stamps lack are the input's gaps, not drops of this node (the graph's health line)
        from bladevib_ros.graph import counters_health
        assert int(h.values()["missing_frames_in_window"]) > 0
        assert counters_health("modal_identifier", h.values()).drops == 0
    finally:
        h.close()


def test_node_warns_on_a_shift_against_the_baseline(ros_context, tmp_path):
    from diagnostic_msgs.msg import DiagnosticStatus

    from bladevib_ros.nodes.messages import msg_to_modes
    truth, t, Y, rng = _signals(4)
    pts, base = _files(tmp_path, truth, baseline_shift=1.05)
    h = Harness(ros_context, pts, base)
    try:
        for ti, yi in zip(t[t < 1012.1], Y[t < 1012.1]):
            h.send(ti, yi, np.ones(4, bool))
        h.spin_until(lambda: h.modes and h.status is not None and h.status.level == DiagnosticStatus.WARN)
        rec = msg_to_modes(h.modes[-1])
        assert np.allclose(rec["baseline_shift_pct"], 100 * (1 / 1.05 - 1), atol=0.1)
        assert np.all(rec["baseline_mac"] > 0.99) and "shift vs baseline" in h.status.message
    finally:
        h.close()


def test_a_burst_while_the_node_is_busy_reaches_the_window(ros_context, tmp_path):
    """100 samples published while the node does not run (a window's identification, a node sharing the
    executor) all reach the window, none lost inside a 5-deep middleware queue."""
    from bladevib_ros.core.types import DisplacementFrame
    from bladevib_ros.nodes.messages import displacement_to_msg
    from std_msgs.msg import Header

    truth, t, Y, _ = _signals()
    pts, _ = _files(tmp_path, truth)
    h = Harness(ros_context, pts)
    try:
        n = len(truth.channels)
        for ti, yi in zip(t[:100], Y[:100]):
            hd = Header(frame_id="blade")
            hd.stamp.sec, hd.stamp.nanosec = int(ti), int(round((ti % 1) * 1e9)) % 1_000_000_000
            frame = DisplacementFrame(int(ti * 1e9), [f"P{i + 1}" for i in range(n)], np.zeros(n), yi, np.ones(n, bool))
            h.pub.publish(displacement_to_msg(hd, frame, list(range(1, n + 1))))
        h.spin_until(lambda: h.values().get("samples") == "100")
        assert not any("drop" in k for k in h.values())
    finally:
        h.close()

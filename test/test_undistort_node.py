"""The undistort node in a private context: output content and header, faults on /diagnostics."""
import time

import cv2
import numpy as np
import pytest

from bladevib_ros.core.camera import CameraModel, Rectifier
from bladevib_ros.io.camera_yaml import dump_camera_yaml
from node_harness import NodeHarness

pytestmark = pytest.mark.ros

W, H = 320, 240
MODEL = CameraModel(W, H, [[260.0, 0, 161.2], [0, 259.0, 119.3], [0, 0, 1]], [-0.3, 0.1, 0.001, -0.0005, 0.0])
IMG = cv2.GaussianBlur(np.random.default_rng(0).integers(0, 255, (H, W, 3)).astype(np.uint8), (0, 0), 1.5)


class Harness(NodeHarness):
    """Publishers into the node under test, and what comes back."""

    def __init__(self, context, node_params):
        from rclpy.parameter import Parameter
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image

        from bladevib_ros.nodes.common import SENSOR_QOS
        from bladevib_ros.nodes.undistort import Undistort

        self.node = Undistort(context=context, namespace="drone1",
                              parameter_overrides=[Parameter(k, value=v) for k, v in node_params.items()])
        super().__init__(context, self.node)
        self.pub_raw = self.peer.create_publisher(Image, "camera/image_raw", 10)
        self.pub_jpeg = self.peer.create_publisher(CompressedImage, "camera/image_raw/compressed", 10)
        self.pub_info = self.peer.create_publisher(CameraInfo, "camera/camera_info", 10)
        self.rect: list = []
        self.peer.create_subscription(Image, "camera/image_rect", self.rect.append, SENSOR_QOS)
        self.spin_until(lambda: self.pub_raw.get_subscription_count() and self.pub_jpeg.get_subscription_count()
                        and self.peer.count_publishers("camera/image_rect"))




    def wait_counter(self, key, at_least=1):
        self.spin_until(lambda: int(self.values().get(key, 0)) >= at_least)
        return self.status

    def send_and_receive(self, publish):
        n = len(self.rect)
        publish()
        self.spin_until(lambda: len(self.rect) > n)
        return self.rect[-1]

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.peer.destroy_node()


def image_msg(arr, encoding, stamp_s=1, frame_id="cam_optical"):
    from sensor_msgs.msg import Image

    from bladevib_ros.io.images import array_to_image_fields
    msg = Image(**array_to_image_fields(arr, encoding))
    msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id = stamp_s, 250, frame_id
    return msg


def jpeg_msg(arr, stamp_s=1, data=None):
    from sensor_msgs.msg import CompressedImage
    msg = CompressedImage(format="bgr8; jpeg compressed bgr8",
                          data=data if data is not None else cv2.imencode(".jpg", arr)[1].tobytes())
    msg.header.stamp.sec, msg.header.frame_id = stamp_s, "cam_optical"
    return msg


def info_msg(model):
    from sensor_msgs.msg import CameraInfo
    return CameraInfo(**model.to_camera_info_fields())


def wide(grey):
    """A mono8 frame as undistort rectifies it by default (mono16: x 257, resampled without rounding to 8 bits)."""
    return grey.astype(np.uint16) * np.uint16(257)


def as_array(msg):
    from bladevib_ros.io.images import image_to_array
    return image_to_array(msg)


@pytest.fixture
def harness(ros_context, request):
    h = Harness(ros_context, getattr(request, "param", {}))
    try:
        yield h
    finally:
        h.close()


@pytest.mark.parametrize("harness", [{"max_pending_frames": 1}], indirect=True)
def test_raw_images_are_rectified_and_faults_are_counted(harness):
    from diagnostic_msgs.msg import DiagnosticStatus
    h = harness
    grey = cv2.cvtColor(IMG, cv2.COLOR_BGR2GRAY)
    # No calibration yet: the node says what it waits for, holds the latest frame and drops the older.
    h.pub_raw.publish(image_msg(grey, "mono8", stamp_s=1))
    h.pub_raw.publish(image_msg(grey, "mono8", stamp_s=2))
    status = h.wait_counter("dropped_no_camera_info")
    assert status.level == DiagnosticStatus.WARN and "waiting for camera_info on /drone1/camera/camera_info" in status.message
    assert not h.rect
    held = h.send_and_receive(lambda: h.pub_info.publish(info_msg(MODEL)))
    assert held.header.stamp.sec == 2 and np.array_equal(as_array(held), Rectifier(MODEL).rectify(wide(grey)))

    out = h.send_and_receive(lambda: h.pub_raw.publish(image_msg(IMG, "bgr8", stamp_s=7)))
    assert (out.header.stamp.sec, out.header.stamp.nanosec, out.header.frame_id) == (7, 250, "cam_optical")
    assert out.encoding == "mono16" and (out.width, out.height) == (W, H)
    assert np.array_equal(as_array(out), Rectifier(MODEL).rectify(wide(grey)))

    # Faults: each frame dropped and counted, and the node keeps working.
    depth = image_msg(np.zeros((H, 4 * W), np.uint8), "mono8")
    depth.encoding, depth.width = "32FC1", W
    h.pub_raw.publish(depth)
    h.pub_raw.publish(image_msg(grey[: H // 2, : W // 2].copy(), "mono8"))
    short = image_msg(grey, "mono8")
    short.data = short.data[: W * 10]
    h.pub_raw.publish(short)
    h.wait_counter("dropped_bad_encoding")
    h.wait_counter("dropped_size_mismatch")
    status = h.wait_counter("dropped_undecodable")
    assert status.level == DiagnosticStatus.WARN and "frame dropped" in h.values()["last_problem"]
    out = h.send_and_receive(lambda: h.pub_raw.publish(image_msg(grey, "mono8", stamp_s=9)))
    assert out.header.stamp.sec == 9 and np.array_equal(as_array(out), Rectifier(MODEL).rectify(wide(grey)))

    # The same calibration again does not rebuild the maps; a new one does.
    for _ in range(3):
        h.pub_info.publish(info_msg(MODEL))
    changed = CameraModel(W, H, MODEL.K, [-0.1, 0.0, 0.0, 0.0, 0.0])
    h.pub_info.publish(info_msg(changed))
    h.spin_until(lambda: int(h.values().get("map_builds", 0)) >= 2)
    out = h.send_and_receive(lambda: h.pub_raw.publish(image_msg(grey, "mono8", stamp_s=10)))
    assert np.array_equal(as_array(out), Rectifier(changed).rectify(wide(grey)))
    h.spin_until(lambda: int(h.values().get("frames_out", 0)) >= 4)
    assert int(h.values()["map_builds"]) == 2 and int(h.values()["frames_in"]) == 8
    assert int(h.values()["dropped_no_camera_info"]) == 1


@pytest.fixture
def calib_file(tmp_path):
    path = tmp_path / "camera.yaml"
    path.write_text(dump_camera_yaml(MODEL))
    return path


def test_compressed_colour_roi_from_calibration_file(ros_context, calib_file):
    h = Harness(ros_context, {"camera_info_file": str(calib_file), "output_encoding": "bgr8",
                              "roi": [40, 20, 200, 0], "interpolation": 2})
    try:
        jpeg = cv2.imencode(".jpg", IMG)[1].tobytes()
        out = h.send_and_receive(lambda: h.pub_jpeg.publish(jpeg_msg(IMG, stamp_s=3, data=jpeg)))
        assert out.encoding == "bgr8" and (out.width, out.height) == (200, H - 20) and out.header.stamp.sec == 3
        decoded = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        full = Rectifier(MODEL, cv2.INTER_CUBIC).rectify(decoded)
        assert np.array_equal(as_array(out), full[20:, 40:240])

        h.pub_jpeg.publish(jpeg_msg(IMG, data=b"\xff\xd8 not really a jpeg"))
        bad_format = jpeg_msg(IMG)
        bad_format.format = "tiff"
        h.pub_jpeg.publish(bad_format)
        h.pub_jpeg.publish(jpeg_msg(cv2.resize(IMG, (W // 2, H // 2))))
        h.pub_raw.publish(image_msg(IMG, "bgr8"))  # the other transport: ignored, counted
        h.wait_counter("dropped_undecodable")
        h.wait_counter("dropped_bad_encoding")
        h.wait_counter("dropped_size_mismatch")
        h.wait_counter("ignored_other_transport")
        out = h.send_and_receive(lambda: h.pub_jpeg.publish(jpeg_msg(IMG, stamp_s=4, data=jpeg)))
        assert out.header.stamp.sec == 4 and np.array_equal(as_array(out), full[20:, 40:240])
        assert h.values()["calibration"] == str(calib_file) and h.values()["roi"] == "40 20 200 220"
    finally:
        h.close()


def test_mono8_output_is_the_16_bit_rectification_rounded(ros_context, calib_file):
    """``output_encoding: mono8`` rounds the resampled image to 8 bits; the default mono16 keeps the values between
    the levels (what ``bladevib analyze`` tracks), within half an 8-bit level of the mono8 ones."""
    grey = cv2.cvtColor(IMG, cv2.COLOR_BGR2GRAY)
    outs = {}
    for encoding in ("mono8", "mono16"):
        h = Harness(ros_context, {"camera_info_file": str(calib_file), "output_encoding": encoding})
        try:
            outs[encoding] = h.send_and_receive(lambda: h.pub_raw.publish(image_msg(grey, "mono8", stamp_s=5)))
        finally:
            h.close()
    narrow, wide = as_array(outs["mono8"]), as_array(outs["mono16"])
    assert outs["mono8"].encoding == "mono8" and np.array_equal(narrow, Rectifier(MODEL).rectify(grey))
    assert outs["mono16"].encoding == "mono16" and wide.dtype == np.uint16
    assert np.abs(wide.astype(int) - 257 * narrow.astype(int)).max() <= 129 and np.any(wide % 257)


def test_bad_parameters_stop_the_node(ros_context, tmp_path):
    from rclpy.parameter import Parameter

    from bladevib_ros.core.camera import CameraModelError
    from bladevib_ros.errors import InputError
    from bladevib_ros.nodes.undistort import Undistort
    with pytest.raises(InputError, match="output_encoding"):
        Undistort(context=ros_context, parameter_overrides=[Parameter("output_encoding", value="yuv")])
    with pytest.raises(CameraModelError, match="cannot read"):
        Undistort(context=ros_context, parameter_overrides=[Parameter("camera_info_file", value=str(tmp_path / "x.yaml"))])


def test_bag_replayed_through_the_node(ros_context, tmp_path):
    """A recorded session (jpeg frames, one corrupt, + camera_info) via bag_player in lockstep."""
    from bladevib_ros.io.bag import CAMERA_INFO_TOPIC, COMPRESSED_TOPIC, TYPESTORE, open_writer
    from bladevib_ros.nodes.bag_player import BagPlayer
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import Image

    from bladevib_ros.nodes.common import SENSOR_QOS
    from bladevib_ros.nodes.undistort import Undistort

    T = TYPESTORE.types
    stamps = [1_700_000_000_000_000_000 + i * 20_000_000 for i in range(12)]
    bad = 4
    jpegs = [cv2.imencode(".jpg", np.roll(IMG, 3 * i, axis=1))[1].tobytes() for i in range(len(stamps))]
    writer = open_writer(tmp_path / "bag")
    img_conn = writer.add_connection(COMPRESSED_TOPIC, "sensor_msgs/msg/CompressedImage", typestore=TYPESTORE)
    info_conn = writer.add_connection(CAMERA_INFO_TOPIC, "sensor_msgs/msg/CameraInfo", typestore=TYPESTORE)
    for i, stamp in enumerate(stamps):
        sec, nsec = divmod(stamp, 10**9)
        header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="cam")
        roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        f = MODEL.to_camera_info_fields()
        info = T["sensor_msgs/msg/CameraInfo"](header=header, height=H, width=W, distortion_model=f["distortion_model"],
                                               d=np.array(f["d"]), k=np.array(f["k"]), r=np.array(f["r"]),
                                               p=np.array(f["p"]), binning_x=0, binning_y=0, roi=roi)
        writer.write(info_conn, stamp, TYPESTORE.serialize_cdr(info, "sensor_msgs/msg/CameraInfo"))
        data = b"\xff\xd8garbage" if i == bad else jpegs[i]
        msg = T["sensor_msgs/msg/CompressedImage"](header=header, format="jpeg", data=np.frombuffer(data, np.uint8))
        writer.write(img_conn, stamp + 1, TYPESTORE.serialize_cdr(msg, "sensor_msgs/msg/CompressedImage"))
    writer.close()

    node = Undistort(context=ros_context)
    player = BagPlayer(context=ros_context, parameter_overrides=[
        Parameter("bag", value=str(tmp_path / "bag")), Parameter("rate", value=0.0),
        Parameter("lockstep_topic", value="/camera/image_rect"), Parameter("lockstep_type", value="sensor_msgs/msg/Image"),
        Parameter("lockstep_ahead", value=0),  # undistort answers each image at once
        Parameter("lockstep_timeout_s", value=0.5), Parameter("exit_on_end", value=False),
        Parameter("end_grace_s", value=0.3)])
    probe = Node("probe", context=ros_context)
    got = []
    probe.create_subscription(Image, "/camera/image_rect", got.append, SENSOR_QOS)
    executor = SingleThreadedExecutor(context=ros_context)
    for n in (node, player, probe):
        executor.add_node(n)
    try:
        end = time.monotonic() + 30
        while not player.finished and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        assert player.finished
        good = [i for i in range(len(stamps)) if i != bad]
        assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got] == [stamps[i] for i in good]
        rect = Rectifier(MODEL)
        for i, m in zip(good, got):
            grey = cv2.imdecode(np.frombuffer(jpegs[i], np.uint8), cv2.IMREAD_GRAYSCALE)
            assert np.array_equal(as_array(m), rect.rectify(wide(grey)))
        assert node.diag.counters["dropped_undecodable"] == 1 and node.diag.counters["map_builds"] == 1
    finally:
        executor.shutdown()
        for n in (node, player, probe):
            n.destroy_node()


def test_console_script_exits_non_zero_with_one_line(tmp_path):
    import subprocess
    import sys
    missing = tmp_path / "camera.yaml"
    proc = subprocess.run([sys.executable, "-m", "bladevib_ros.nodes.undistort", "--ros-args",
                           "-p", f"camera_info_file:={missing}"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"undistort: error: cannot read camera calibration {missing}: No such file or directory"]


def test_stamp_jumps_forward_are_missing_frames_back_or_far_ahead_stream_breaks(harness):
    """A forward jump of the stamps is frames missing, whether the wall clock kept pace (a paused camera,
    or this process stalled while the camera went on: the two look alike) or not (a fast replay went on
    while the node stalled). Back by over a second (a replay starting over) or ahead by over
    BREAK_FORWARD_S (a new stream) is a stream break, not a loss."""
    h = harness
    grey = cv2.cvtColor(IMG, cv2.COLOR_BGR2GRAY)
    h.pub_info.publish(info_msg(MODEL))
    h.wait_counter("map_builds")
    period_ns = 1_000_000_000 // 60

    def frame(k):
        msg = image_msg(grey, "mono8")
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(100 * 10**9 + k * period_ns, 10**9)
        h.send_and_receive(lambda: h.pub_raw.publish(msg))

    def missing():
        return int(h.values().get("missing_frames", 0))

    for k in range(20):  # learns the period
        frame(k)
    assert missing() == 0
    frame(19 + 120)  # 2 s of stamps at once: 119 frames lost on the way
    h.spin_until(lambda: missing() > 0)
    assert missing() == 119 and int(h.values().get("stream_breaks", 0)) == 0
    time.sleep(1.0)
    frame(139 + 72)  # 1.2 s of stamps in 1 s of wall time: a paused camera or a stalled process
    h.spin_until(lambda: missing() > 119)
    assert missing() == 119 + 71 and int(h.values().get("stream_breaks", 0)) == 0
    frame(211 + 60 * 11)  # 11 s ahead: a new stream
    h.spin_until(lambda: int(h.values().get("stream_breaks", 0)) > 0)
    assert "a new stream" in h.values()["last_problem"]
    frame(872)
    h.wait_counter("frames_out", 24)
    assert missing() == 190 and int(h.values()["stream_breaks"]) == 1
    frame(0)  # 14.5 s back: a replay starting over, rectified, not a loss
    h.wait_counter("frames_out", 25)
    assert missing() == 190 and int(h.values()["stream_breaks"]) == 2

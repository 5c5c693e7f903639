"""bag_player over real DDS: every message, in order, with its header stamp; pacing; lockstep; bad bags."""
from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, PointCloud2
from session_bags import (PERIOD_NS, STAMP0_NS, keep, read_messages, receive_times_ns, spin_until,  # noqa: F401
                          write_attitude_tlog, write_session)

from bladevib_ros.io.bag import CAMERA_INFO_TOPIC, IMAGE_TOPIC, BagError
from bladevib_ros.nodes.bag_player import BagPlayer, cdr_stamp_ns, is_finished_status
from bladevib_ros.nodes.bag_recorder import BagRecorder

pytestmark = pytest.mark.ros
STAMPS = [STAMP0_NS + i * PERIOD_NS for i in range(30)]


def _overrides(**values):
    return [Parameter(k, value=v) for k, v in values.items()]


def _player(keep, context, bag, **values):
    values = {"exit_on_end": False, "end_grace_s": 0.2, **values}
    return keep(BagPlayer(context=context, parameter_overrides=_overrides(bag=str(bag), **values)))


def _recorder(keep, context, out):
    return keep(BagRecorder(context=context, parameter_overrides=_overrides(output=str(out), topics=[IMAGE_TOPIC, CAMERA_INFO_TOPIC])))


def _executor(context, *nodes):
    executor = SingleThreadedExecutor(context=context)
    for node in nodes:
        executor.add_node(node)
    return executor


def _stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def test_cdr_stamp_read_without_deserialising():
    from rclpy.serialization import serialize_message

    msg = Image()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000, 123_456_789
    assert cdr_stamp_ns(serialize_message(msg)) == 1_700_000_000_123_456_789
    with pytest.raises(BagError, match="too short"):
        cdr_stamp_ns(b"\x00\x01\x00\x00junk")


def test_real_time_round_trip_keeps_every_message_order_stamp_and_pace(keep, ros_context, tmp_path):
    src = write_session(tmp_path / "src", 30, "mcap")
    clock_ns, finished = [], []
    probe = keep(Node("probe", context=ros_context))
    probe.create_subscription(Clock, "/clock", lambda m: clock_ns.append(_stamp_ns(m.clock)), 100)
    probe.create_subscription(DiagnosticArray, "/diagnostics", lambda m: finished.append(is_finished_status(m)), 10)
    recorder = _recorder(keep, ros_context, tmp_path / "out")
    player = _player(keep, ros_context, src, rate=1.0)
    executor = _executor(ros_context, probe, recorder, player)
    spin_until(executor, lambda: player.finished)
    spin_until(executor, lambda: any(finished), 3.0)
    recorder.close()

    assert read_messages(tmp_path / "out") == read_messages(src)
    assert clock_ns == STAMPS
    span_s = (lambda t: (t[-1] - t[0]) * 1e-9)(receive_times_ns(tmp_path / "out"))
    nominal_s = 29 * PERIOD_NS * 1e-9  # 50 fps by the header stamps; late only on a loaded machine
    assert 0.9 * nominal_s < span_s < 1.5 * nominal_s
    assert player.diag.counters == {"messages": 60, "images": 30}


class SlowConsumer(Node):
    """The end of a pipeline: takes 30 ms per image, keeps only the newest image (depth 1, best effort)
    and answers on ``displacement`` with the image's stamp, except for the stamps in ``ignore``."""

    def __init__(self, context, ignore=()):
        super().__init__("slow_consumer", context=context)
        self.seen_ns: list[int] = []
        self.ignore = set(ignore)
        self.pub = self.create_publisher(PointCloud2, "displacement", 10)
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.create_subscription(Image, IMAGE_TOPIC, self.on_image, qos)

    def on_image(self, msg: Image) -> None:
        time.sleep(0.03)
        self.seen_ns.append(_stamp_ns(msg.header.stamp))
        if self.seen_ns[-1] not in self.ignore:
            self.pub.publish(PointCloud2(header=msg.header))


class ConsumerThread:
    """A consumer in a context and thread of its own, as if it were another process."""

    def __init__(self, **kwargs):
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = SlowConsumer(self.context, **kwargs)
        self.executor = _executor(self.context, self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # shut down mid-spin
                return

    def stop(self):
        rclpy.try_shutdown(context=self.context)
        self.thread.join(2.0)
        self.node.destroy_node()


def _play_to(keep, context, tmp_path, storage, consumer_kwargs, **player_values):
    src = write_session(tmp_path / "src", 20, storage)
    consumer = ConsumerThread(**consumer_kwargs)
    try:
        recorder = _recorder(keep, context, tmp_path / "out")
        # the slow consumer answers each image at once, not smoothing_lag_frames late
        player = _player(keep, context, src, rate=0.0, **{"lockstep_ahead": 0, **player_values})
        spin_until(_executor(context, recorder, player), lambda: player.finished)
        recorder.close()
    finally:
        consumer.stop()
    return src, consumer.node, player


def test_lockstep_never_drops_for_a_slow_consumer(keep, ros_context, tmp_path):
    src, consumer, player = _play_to(keep, ros_context, tmp_path, "sqlite3", {})
    assert consumer.seen_ns == STAMPS[:20]  # depth 1 and 30 ms per image, yet every image
    assert read_messages(tmp_path / "out") == read_messages(src)
    assert player.diag.counters.get("stalls", 0) == 0


def test_lockstep_ahead_defaults_to_the_drift_compensators_smoothing_lag(keep, ros_context, tmp_path):
    from bladevib_ros.core.drift import DriftParams

    player = _player(keep, ros_context, write_session(tmp_path / "src", 2, "mcap"), rate=0.0)
    assert player.lockstep_ahead == DriftParams().smoothing_lag_frames > 0


def test_without_lockstep_the_same_consumer_drops(keep, ros_context, tmp_path):
    src, consumer, player = _play_to(keep, ros_context, tmp_path, "mcap", {}, lockstep_topic="")
    assert len(consumer.seen_ns) < 20  # so the previous test's zero drops are lockstep's doing
    assert read_messages(tmp_path / "out") == read_messages(src)  # reliable subscribers still get all


def test_lockstep_timeout_counts_a_stall_and_moves_on(keep, ros_context, tmp_path):
    src, consumer, player = _play_to(keep, ros_context, tmp_path, "mcap", {"ignore": [STAMPS[5]]}, lockstep_timeout_s=0.3)
    assert consumer.seen_ns == STAMPS[:20]
    assert player.diag.counters["stalls"] == 1


def test_start_offset_and_corrupt_message(keep, ros_context, tmp_path):
    src = write_session(tmp_path / "src", 30, "mcap", junk_at=12)
    recorder = _recorder(keep, ros_context, tmp_path / "out")
    player = _player(keep, ros_context, src, rate=0.0, lockstep_topic="", start_offset_s=0.1)
    spin_until(_executor(ros_context, recorder, player), lambda: player.finished)
    recorder.close()
    got = read_messages(tmp_path / "out")
    assert [s for s, _ in got[IMAGE_TOPIC]] == STAMPS[5:12] + STAMPS[13:]  # 0.1 s = 5 frames skipped, junk skipped
    assert [s for s, _ in got[CAMERA_INFO_TOPIC]] == STAMPS[5:]
    assert player.diag.counters["corrupt"] == 1


def _truncated(src, name):
    dst = src.parent / name
    shutil.copytree(src, dst)
    storage = next(p for p in dst.iterdir() if p.suffix in (".mcap", ".db3"))
    with open(storage, "r+b") as f:
        f.truncate(storage.stat().st_size // 2)
    return dst


@pytest.mark.parametrize("case, match", [
    ("missing", "not found"),
    ("not_a_bag", "no metadata.yaml"),
    ("truncated_mcap", "cannot open bag"),
    ("truncated_sqlite3", "cannot open bag"),
    ("empty", "parameter 'bag' is empty"),
])
def test_bad_bags_give_one_line_errors(keep, ros_context, tmp_path, case, match):
    bag = {
        "missing": lambda: tmp_path / "nope",
        "not_a_bag": lambda: tmp_path,
        "truncated_mcap": lambda: _truncated(write_session(tmp_path / "m", 5, "mcap"), "t"),
        "truncated_sqlite3": lambda: _truncated(write_session(tmp_path / "s", 5, "sqlite3"), "t"),
        "empty": lambda: "",
    }[case]()
    with pytest.raises(BagError, match=match) as info:
        _player(keep, ros_context, bag)
    assert "\n" not in str(info.value)


def test_topic_of_unknown_type_is_skipped_not_refused(keep, ros_context, tmp_path):
    """Interfaces §1: a topic of a type Jazzy does not know is ignored (and counted), the bag still plays."""
    player = _player(keep, ros_context, write_session(tmp_path / "u", 5, "mcap", extra_topic=("/weird", "foo_msgs/msg/Bar")))
    assert player.diag.counters.get("skipped_topics") == 1
    assert "/weird" not in player._bag_pubs and IMAGE_TOPIC in player._bag_pubs


def test_console_script_exits_non_zero_with_one_line(tmp_path):
    bag = _truncated(write_session(tmp_path / "m", 5, "mcap"), "t")
    proc = subprocess.run([sys.executable, "-m", "bladevib_ros.nodes.bag_player", "--ros-args", "-p", f"bag:={bag}"],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith(f"bag_player: error: cannot open bag {bag}: File end magic is invalid.") and "mcap recover" in line


def test_telemetry_tlog_is_merged_in_time_order_with_the_images(keep, ros_context, tmp_path):
    from bladevib_ros.io.tlog import read_tlog_telemetry
    from bladevib_ros.nodes.telemetry_msgs import IMU_TOPIC
    from sensor_msgs.msg import Imu

    src = write_session(tmp_path / "src", 30, "mcap")
    write_attitude_tlog(src / "telemetry.tlog", n=20, period_ns=50_000_000)  # spans past the last image
    truth_ns = [s.stamp_ns for s in read_tlog_telemetry(src / "telemetry.tlog")]
    imu_ns, clock_ns = [], []
    probe = keep(Node("probe", context=ros_context))
    probe.create_subscription(Imu, IMU_TOPIC, lambda m: imu_ns.append(_stamp_ns(m.header.stamp)), 100)
    probe.create_subscription(Clock, "/clock", lambda m: clock_ns.append(_stamp_ns(m.clock)), 100)
    recorder = _recorder(keep, ros_context, tmp_path / "out")
    player = _player(keep, ros_context, src, rate=0.0, lockstep_topic="")
    spin_until(_executor(ros_context, probe, recorder, player), lambda: player.finished)
    recorder.close()

    assert len(truth_ns) == 20 and imu_ns == truth_ns
    # /clock only moves forward, to the last stamp (in lockstep the telemetry runs ahead: not every stamp)
    assert clock_ns == sorted(set(clock_ns)) and clock_ns[-1] == max(STAMPS + truth_ns)
    assert read_messages(tmp_path / "out") == read_messages(src)
    assert player.diag.counters["telemetry"] == 20


@pytest.mark.parametrize("lead_s", [0.0, 0.1])
def test_lockstep_telemetry_runs_ahead_of_each_image_by_the_lead(keep, ros_context, tmp_path, lead_s):
    """Before an image stamped S: every telemetry message stamped up to S + lead, and the first past it
    (which tells the drift compensator that its horizon is complete); paced playback stays in stamp order."""
    from bladevib_ros.io.tlog import read_tlog_telemetry

    src = write_session(tmp_path / "src", 30, "mcap")
    write_attitude_tlog(src / "telemetry.tlog", n=20, period_ns=50_000_000)
    truth_ns = [s.stamp_ns for s in read_tlog_telemetry(src / "telemetry.tlog")]
    player = _player(keep, ros_context, src, rate=0.0, lockstep_topic="", telemetry_lead_s=lead_s)
    order = list(player._playlist())
    assert sorted(i.stamp_ns for i in order if i.topic == IMAGE_TOPIC) == STAMPS
    for k, item in enumerate(order):
        if item.is_image:
            before = [i.stamp_ns for i in order[:k] if i.topic.startswith("/mavros/")]
            within = [t for t in truth_ns if t <= item.stamp_ns + lead_s * 1e9]
            assert before == (within + [t for t in truth_ns if t not in within][:1])
    paced = list(_player(keep, ros_context, src, rate=1.0, telemetry_lead_s=lead_s)._playlist())
    assert [i.stamp_ns for i in paced] == sorted(i.stamp_ns for i in paced)


def _spin_for(executor, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)


def test_waits_for_the_links_further_down_the_pipeline(keep, ros_context, tmp_path):
    """wait_for_subscribers: nothing is played while the publisher of tracks reports no matched subscription
    on /diagnostics (its subscriber, a node process, is still starting); once it does, every message goes out."""
    from bladevib_ros.nodes.common import Diagnostics

    src = write_session(tmp_path / "src", 10, "mcap")
    recorder = _recorder(keep, ros_context, tmp_path / "out")
    player = _player(keep, ros_context, src, rate=0.0, lockstep_topic="", settle_s=0.1, wait_for_subscribers=["tracks:1"])
    producer = keep(Node("producer", context=ros_context))
    producer.create_publisher(PointCloud2, "tracks", 10)
    producer.diag = Diagnostics(producer, period_s=0.1)
    executor = _executor(ros_context, recorder, player, producer)
    _spin_for(executor, 1.0)
    assert "messages" not in player.diag.counters and player.diag.status() == ("OK", "waiting for subscribers")
    keep(Node("late", context=ros_context)).create_subscription(PointCloud2, "tracks", lambda m: None, 10)
    spin_until(executor, lambda: player.finished, 10.0)
    recorder.close()
    assert read_messages(tmp_path / "out") == read_messages(src)
    assert player.diag._last_problem == "" and 1.0 < float(player.diag.values["wait_s"]) < 3.0


def test_starts_after_wait_timeout_naming_the_missing_link(keep, ros_context, tmp_path):
    src = write_session(tmp_path / "src", 5, "mcap")
    recorder = _recorder(keep, ros_context, tmp_path / "out")
    player = _player(keep, ros_context, src, rate=0.0, lockstep_topic="", wait_timeout_s=0.5,
                     wait_for_subscribers=["camera/image_rect:1", "/tracks:2"])
    spin_until(_executor(ros_context, recorder, player), lambda: player.finished, 10.0)
    recorder.close()
    assert read_messages(tmp_path / "out") == read_messages(src)
    assert ("started after 0.5 s with matched/wanted subscribers /camera/image_rect:0/1, /tracks:0/2"
            in player.diag._last_problem)


def test_exit_waits_until_a_diagnostics_listener_hears_the_finished_report(keep, ros_context, tmp_path):
    """diagnostics_listeners=1 (a graph monitor in another process, discovered late): the player repeats
    'finished' beyond its usual second while nobody listens, and exits soon after a listener appears."""
    src = write_session(tmp_path / "src", 5, "mcap")
    recorder = _recorder(keep, ros_context, tmp_path / "out")
    player = _player(keep, ros_context, src, rate=0.0, lockstep_topic="", settle_s=0.1, exit_on_end=True,
                     diagnostics_listeners=1)
    executor = _executor(ros_context, recorder, player)
    spin_until(executor, lambda: player.finished, 10.0)
    _spin_for(executor, 2.0)
    assert ros_context.ok()
    heard = []
    monitor = keep(Node("monitor", context=ros_context))
    monitor.create_subscription(DiagnosticArray, "/diagnostics", lambda m: heard.append(is_finished_status(m)), 10)
    executor.add_node(monitor)
    assert spin_until(executor, lambda: not ros_context.ok(), 5.0) < 2.0
    recorder.close()
    assert any(heard) and read_messages(tmp_path / "out") == read_messages(src)


def test_exit_without_a_diagnostics_listener_comes_after_wait_timeout(keep, ros_context, tmp_path):
    """Nobody ever listens on /diagnostics: the player does not hang, it exits wait_timeout_s after finishing."""
    src = write_session(tmp_path / "src", 5, "mcap")
    recorder = _recorder(keep, ros_context, tmp_path / "out")
    player = _player(keep, ros_context, src, rate=0.0, lockstep_topic="", settle_s=0.1, exit_on_end=True,
                     diagnostics_listeners=1, wait_timeout_s=1.5)
    executor = _executor(ros_context, recorder, player)
    spin_until(executor, lambda: player.finished, 10.0)
    assert 1.4 < spin_until(executor, lambda: not ros_context.ok(), 10.0) < 4.0
    recorder.close()
    assert read_messages(tmp_path / "out") == read_messages(src)


@pytest.mark.parametrize("entry", ["tracks", ":1", "tracks:", "tracks:0", "tracks:x"])
def test_bad_wait_for_subscribers_entry_is_a_one_line_error(keep, ros_context, tmp_path, entry):
    from bladevib_ros.nodes.bag_player import PlayerConfigError

    with pytest.raises(PlayerConfigError, match="is not '<topic>:<n>' with n >= 1"):
        _player(keep, ros_context, write_session(tmp_path / "src", 5, "mcap"), wait_for_subscribers=[entry])


def test_telemetry_recorded_in_the_bag_also_runs_ahead_in_lockstep(keep, ros_context, tmp_path):
    """A bag recorded live carries /mavros/* itself: those messages (raw CDR) get the same look-ahead."""
    import numpy as np
    from sensor_msgs.msg import CameraInfo, Imu
    from session_bags import T, _header, camera_info, image

    from bladevib_ros.io.bag import TYPESTORE, open_writer
    from bladevib_ros.nodes.telemetry_msgs import IMU_TOPIC

    path = tmp_path / "live"
    writer = open_writer(path, "mcap")
    img = writer.add_connection(IMAGE_TOPIC, "sensor_msgs/msg/Image", typestore=TYPESTORE)
    info = writer.add_connection(CAMERA_INFO_TOPIC, "sensor_msgs/msg/CameraInfo", typestore=TYPESTORE)
    imu = writer.add_connection(IMU_TOPIC, "sensor_msgs/msg/Imu", typestore=TYPESTORE)
    vec, quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    imu_ns = [STAMP0_NS + k * 30_000_000 for k in range(25)]  # spans past the last image
    events = [(s, "imu") for s in imu_ns] + [(s, "img") for s in STAMPS]
    for stamp, kind in sorted(events):  # receive time = stamp: telemetry interleaved with the images
        if kind == "imu":
            msg = T["sensor_msgs/msg/Imu"](header=_header(stamp, "base_link"), orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0),
                                           orientation_covariance=np.zeros(9), angular_velocity=vec(x=0.0, y=0.0, z=0.0),
                                           angular_velocity_covariance=np.zeros(9), linear_acceleration=vec(x=0.0, y=0.0, z=0.0),
                                           linear_acceleration_covariance=np.zeros(9))
            writer.write(imu, stamp, TYPESTORE.serialize_cdr(msg, "sensor_msgs/msg/Imu"))
        else:
            writer.write(info, stamp, TYPESTORE.serialize_cdr(camera_info(stamp), "sensor_msgs/msg/CameraInfo"))
            writer.write(img, stamp, TYPESTORE.serialize_cdr(image(stamp, 0), "sensor_msgs/msg/Image"))
    writer.close()
    player = _player(keep, ros_context, path, rate=0.0, lockstep_topic="", telemetry_lead_s=0.05, settle_s=0.2)
    order = list(player._playlist())
    assert sorted(i.stamp_ns for i in order if i.topic == IMU_TOPIC) == imu_ns
    for k, item in enumerate(order):
        if item.is_image:
            before = [i.stamp_ns for i in order[:k] if i.topic == IMU_TOPIC]
            within = [t for t in imu_ns if t <= item.stamp_ns + 50_000_000]
            assert before == within + [t for t in imu_ns if t not in within][:1]
    assert all(isinstance(i.payload, bytes) for i in order)  # published as stored
    got = []
    probe = keep(Node("probe", context=ros_context))
    probe.create_subscription(Imu, IMU_TOPIC, lambda m: got.append(_stamp_ns(m.header.stamp)), 100)
    probe.create_subscription(Image, IMAGE_TOPIC, lambda m: None, 100)  # every topic subscribed: the player starts
    probe.create_subscription(CameraInfo, CAMERA_INFO_TOPIC, lambda m: None, 100)
    spin_until(_executor(ros_context, probe, player), lambda: player.finished)
    assert got == imu_ns

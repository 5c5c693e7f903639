"""bag_recorder: raw recording that rosbags and the official mcap reader decode, signals, write errors."""
from __future__ import annotations

import errno
import signal
import subprocess
import sys
import threading
import time

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
from session_bags import PERIOD_NS, STAMP0_NS, keep, read_messages, spin_until  # noqa: F401

from bladevib_ros.io.bag import IMAGE_TOPIC
from bladevib_ros.nodes.bag_recorder import BagRecorder, RecorderError

pytestmark = pytest.mark.ros


def _image(i: int) -> Image:
    msg = Image(height=2, width=3, encoding="mono8", step=3, data=bytes([i % 256] * 6))
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(STAMP0_NS + i * PERIOD_NS, 1_000_000_000)
    return msg


def _mcap_stamps(bag) -> list[int]:
    """Header stamps of the images as the official mcap + mcap-ros2-support readers decode them."""
    (path,) = bag.glob("*.mcap")
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                for _, _, _, m in reader.iter_decoded_messages(topics=[IMAGE_TOPIC])]


def _recorder(keep, context, out, **values):
    values = {"output": str(out), "topics": [IMAGE_TOPIC], **values}
    return keep(BagRecorder(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()]))


def _publish(context, nodes, pub, n, executor_nodes=()):
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=context)
    for node in (*nodes, *executor_nodes):
        executor.add_node(node)
    spin_until(executor, lambda: pub.get_subscription_count() > 0, 10.0)
    for i in range(n):
        pub.publish(_image(i))
        executor.spin_once(timeout_sec=0.0)
    end = time.monotonic() + 0.3
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)


@pytest.mark.parametrize("best_effort", [False, True])
def test_records_every_message_of_reliable_and_best_effort_publishers(keep, ros_context, tmp_path, best_effort):
    source = keep(Node("source", context=ros_context))
    pub = source.create_publisher(Image, IMAGE_TOPIC, qos_profile_sensor_data if best_effort else 10)
    recorder = _recorder(keep, ros_context, tmp_path / "out")
    _publish(ros_context, [source, recorder], pub, 40)
    recorder.close()
    stamps = [STAMP0_NS + i * PERIOD_NS for i in range(40)]
    assert [s for s, _ in read_messages(tmp_path / "out", [IMAGE_TOPIC])[IMAGE_TOPIC]] == stamps
    assert _mcap_stamps(tmp_path / "out") == stamps
    assert recorder.diag.counters["messages"] == 40


def test_sqlite3_storage(keep, ros_context, tmp_path):
    source = keep(Node("source", context=ros_context))
    pub = source.create_publisher(Image, IMAGE_TOPIC, 10)
    recorder = _recorder(keep, ros_context, tmp_path / "out", storage="sqlite3")
    _publish(ros_context, [source, recorder], pub, 10)
    recorder.close()
    assert list((tmp_path / "out").glob("*.db3"))
    got = read_messages(tmp_path / "out", [IMAGE_TOPIC])[IMAGE_TOPIC]
    assert got == [(STAMP0_NS + i * PERIOD_NS, bytes([i] * 6)) for i in range(10)]


def test_disk_full_keeps_what_was_written_and_reports(keep, ros_context, tmp_path):
    source = keep(Node("source", context=ros_context))
    pub = source.create_publisher(Image, IMAGE_TOPIC, 10)
    recorder = _recorder(keep, ros_context, tmp_path / "out")
    real_write, calls = recorder._writer.write, []

    def write_until_full(conn, t, data):
        calls.append(t)
        if len(calls) > 12:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_write(conn, t, data)

    recorder._writer.write = write_until_full
    _publish(ros_context, [source, recorder], pub, 30)
    assert recorder.diag.counters == {"messages": 12, "write_errors": 1, "dropped": 18}
    assert "No space left on device" in recorder.diag._last_problem
    recorder.close()  # already closed: a no-op
    stamps = [STAMP0_NS + i * PERIOD_NS for i in range(12)]
    assert [s for s, _ in read_messages(tmp_path / "out", [IMAGE_TOPIC])[IMAGE_TOPIC]] == stamps
    assert _mcap_stamps(tmp_path / "out") == stamps


def test_bad_output_and_storage(keep, ros_context, tmp_path):
    with pytest.raises(RecorderError, match="already exists"):
        _recorder(keep, ros_context, tmp_path)
    with pytest.raises(RecorderError, match="storage must be one of mcap, sqlite3"):
        _recorder(keep, ros_context, tmp_path / "x", storage="rosbag1")


@pytest.mark.parametrize("sig", [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.slow)])
def test_signal_during_recording_leaves_a_complete_readable_bag(keep, ros_context, tmp_path, sig):
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "bladevib_ros.nodes.bag_recorder", "--ros-args",
                             "-p", f"output:={out}", "-p", f"topics:=[{IMAGE_TOPIC}]"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    try:
        source = keep(Node("source", context=ros_context))
        pub = source.create_publisher(Image, IMAGE_TOPIC, 100)
        deadline = time.monotonic() + 10
        while not any(f"recording {IMAGE_TOPIC}" in line for line in lines) and time.monotonic() < deadline:
            time.sleep(0.02)  # the recorder's subscription exists (not a stale one of an earlier test)
        _publish(ros_context, [source], pub, 50)  # includes 0.3 s for the last ones to arrive
        proc.send_signal(sig)
        proc.wait(timeout=2.0)
    finally:
        proc.kill()
        proc.wait()
        reader.join(2.0)
    assert proc.returncode == 0, "".join(lines)
    stamps = [STAMP0_NS + i * PERIOD_NS for i in range(50)]  # every message, none lost in a buffer
    assert [s for s, _ in read_messages(out, [IMAGE_TOPIC])[IMAGE_TOPIC]] == stamps
    assert _mcap_stamps(out) == stamps

"""The message layer between nodes: in-process hand-over (LocalPublisher -> Inbox, Tap), camera_info only when it
changes (ChangedOnly), stamps, and LeanNode's services answered outside the executor's wait set."""
import time

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CameraInfo, PointCloud2

from bladevib_ros.nodes.common import SENSOR_QOS, LeanNode
from bladevib_ros.nodes.inbox import Inbox, LocalPublisher, Tap
from bladevib_ros.nodes.messages import ChangedOnly, cdr_stamp_ns, ns_to_stamp, stamp_ns_of, stamp_to_ns

pytestmark = pytest.mark.ros


def _cloud(stamp_ns: int) -> PointCloud2:
    msg = PointCloud2()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    return msg


def _spin(executor, until, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while not until() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
    return until()


def test_stamps_round_trip_and_cdr_stamp_reads_the_serialised_header():
    stamp_ns = 1_700_000_000_123_456_789
    assert stamp_to_ns(ns_to_stamp(stamp_ns)) == stamp_ns
    assert cdr_stamp_ns(serialize_message(_cloud(stamp_ns))) == stamp_ns


def test_a_local_publisher_hands_the_message_itself_and_publishes_over_dds_only_for_others(ros_context):
    producer, consumer = LeanNode("producer", context=ros_context), LeanNode("consumer", context=ros_context)
    got, dropped = [], []
    Inbox(consumer, PointCloud2, "tracks", got.append, dropped.append)
    pub = LocalPublisher(producer, PointCloud2, "tracks", 10)
    sent_over_dds = []
    real_publish = pub._pub.publish
    pub._pub.publish = lambda m: (sent_over_dds.append(stamp_ns_of(m.header)), real_publish(m))
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (producer, consumer):
        executor.add_node(node)
    assert _spin(executor, lambda: pub.get_subscription_count() >= 1)
    first = _cloud(1)
    pub.publish(first)
    assert got == [first] and got[0] is first  # handled at once, the same object: no serialisation, no copy
    assert sent_over_dds == []  # nobody else subscribes

    other = Node("other", context=ros_context)  # e.g. a recorder: over DDS
    seen = []
    other.create_subscription(PointCloud2, "tracks", seen.append, SENSOR_QOS)
    executor.add_node(other)
    assert _spin(executor, lambda: pub.get_subscription_count() >= 2)
    for stamp in (2, 3):
        pub.publish(_cloud(stamp))
    assert _spin(executor, lambda: len(seen) == 2)
    for _ in range(20):  # the inbox's DDS copies arrive too: ignored
        executor.spin_once(timeout_sec=0.01)
    assert [stamp_ns_of(m.header) for m in got] == [1, 2, 3] and not dropped
    assert sent_over_dds == [2, 3]
    for node in (producer, consumer, other):
        node.destroy_node()


def test_a_tap_takes_handed_messages_in_batches_and_drops_their_dds_copies(ros_context):
    producer = LeanNode("producer", context=ros_context)
    tap_node = LeanNode("viewer_tap", context=ros_context, poll_services=False)  # in no executor
    tap = Tap(tap_node, PointCloud2, "tracks", depth=3)
    pub = LocalPublisher(producer, PointCloud2, "tracks", 10)
    sent_over_dds = []
    real_publish = pub._pub.publish
    pub._pub.publish = lambda m: (sent_over_dds.append(stamp_ns_of(m.header)), real_publish(m))
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(producer)
    assert _spin(executor, lambda: pub.get_subscription_count() >= 1)
    clouds = [_cloud(s) for s in range(1, 6)]
    for msg in clouds:
        pub.publish(msg)
    assert sent_over_dds == []  # the tap is in this process: handed, not serialised
    taken = tap.take()
    assert [m is c for m, c in zip(taken, clouds[2:])] == [True] * 3 and len(taken) == 3  # the newest 3, by reference
    assert tap.take() == []

    other = Node("other", context=ros_context)  # a recorder: now published over DDS, the tap gets copies
    other.create_subscription(PointCloud2, "tracks", lambda _: None, SENSOR_QOS)
    assert _spin(executor, lambda: pub.get_subscription_count() >= 2)
    pub.publish(_cloud(6))
    assert sent_over_dds == [6]
    time.sleep(0.2)  # time for its DDS copy to come (it must not be taken): dropped by the stamp
    assert [stamp_ns_of(m.header) for m in tap.take()] == [6]
    outsider = Node("outsider", context=ros_context)  # a publisher in another process: only DDS
    plain = outsider.create_publisher(PointCloud2, "tracks", 10)
    witnessed = []
    other.create_subscription(PointCloud2, "tracks", lambda m: witnessed.append(stamp_ns_of(m.header)), SENSOR_QOS)
    executor.add_node(other)
    assert _spin(executor, lambda: plain.get_subscription_count() >= 3)
    for stamp in (7, 8):
        plain.publish(_cloud(stamp))
    # both delivered: a reader in this process has them once another one here has seen the last
    assert _spin(executor, lambda: 8 in witnessed, timeout_s=30.0)
    assert [stamp_ns_of(m.header) for m in tap.take(newest_only=True)] == [8]
    for node in (producer, tap_node, other, outsider):
        node.destroy_node()


def test_camera_info_is_deserialised_only_when_it_changes_and_a_refused_one_again(ros_context):
    calls = []
    accept = {"ok": True}
    changed = ChangedOnly(CameraInfo, lambda m: calls.append(m.width) or accept["ok"])
    info = CameraInfo(width=640, height=480)
    for stamp in range(3):  # new stamps, same calibration
        info.header.stamp = ns_to_stamp(stamp)
        changed(serialize_message(info))
    assert calls == [640]
    info.width = 800
    accept["ok"] = False  # refused: handled again when it comes again, so it stays reported
    changed(serialize_message(info))
    changed(serialize_message(info))
    assert calls == [640, 800, 800]


def test_lean_node_answers_parameter_services_from_its_timer(ros_context):
    from rcl_interfaces.srv import GetParameters

    node = LeanNode("lean", context=ros_context)
    node.declare_parameter("x", 5)
    assert list(node.services) == []  # not in the executor's wait set
    client_node = Node("client", context=ros_context)
    client = client_node.create_client(GetParameters, "/lean/get_parameters")
    executor = SingleThreadedExecutor(context=ros_context)
    for n in (node, client_node):
        executor.add_node(n)
    assert _spin(executor, client.service_is_ready)
    future = client.call_async(GetParameters.Request(names=["x"]))
    t0 = time.monotonic()
    assert _spin(executor, future.done)
    assert future.result().values[0].integer_value == 5
    assert time.monotonic() - t0 < 2.0  # SERVICE_POLL_S = 0.1 s (generous for a loaded machine)
    for n in (node, client_node):
        n.destroy_node()

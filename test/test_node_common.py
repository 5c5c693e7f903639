"""nodes/common.Diagnostics (level hold, with a fake node and clock: no DDS) and nodes/entry.node_main."""
import pytest

from bladevib_ros.nodes.common import Diagnostics


class FakeNode:
    """What Diagnostics uses of a Node, recording the log."""

    def __init__(self):
        self.logged = []

    def get_name(self):
        return "fake"

    def create_publisher(self, *args):
        return None

    def create_timer(self, *args):
        return None

    def get_logger(self):
        node = self

        class Log:
            def warning(self, msg, **kw):
                node.logged.append(("WARN", msg))

            def error(self, msg, **kw):
                node.logged.append(("ERROR", msg))
        return Log()


class Clock:
    def __init__(self):
        self.s = 100.0

    def __call__(self):
        return self.s


def test_fault_level_holds_hold_s_after_the_last_fault_and_state_takes_over_then():
    clock, node = Clock(), FakeNode()
    d = Diagnostics(node, hold_s=5.0, clock=clock)
    d.state("OK", "tracking")
    d.problem("WARN", "frame dropped", "dropped")
    d.state("OK", "tracking")  # good frames at once: they must not hide the fault
    assert d.status() == ("WARN", "frame dropped")
    clock.s += 3.0
    d.problem("WARN", "frame dropped again", "dropped")  # restarts the hold; the episode's first message stays
    clock.s += 4.9
    d.state("OK", "tracking")
    assert d.status() == ("WARN", "frame dropped")
    d.problem("ERROR", "points outside")  # a higher level within the episode replaces it
    assert d.status() == ("ERROR", "points outside")
    d.state("WARN", "1 point(s) lost: P3")  # a lower state cannot lower it
    assert d.status() == ("ERROR", "points outside")
    clock.s += 5.0  # hold over: the latest state (given during the hold) is reported
    assert d.status() == ("WARN", "1 point(s) lost: P3")
    d.state("ERROR", "link lost")  # a state at least as high as the fault is never hidden
    assert d.status() == ("ERROR", "link lost")
    assert d.counters == {"dropped": 2} and d._last_problem == "points outside"
    assert node.logged == [("WARN", "frame dropped"), ("WARN", "frame dropped again"), ("ERROR", "points outside")]


def test_a_fault_of_one_kind_is_logged_at_most_once_a_second_and_every_one_counted():
    clock, node = Clock(), FakeNode()
    d = Diagnostics(node, clock=clock)
    for i in range(50):  # a node far behind drops frame after frame
        d.problem("WARN", f"frame {i} dropped", "dropped_behind")
        clock.s += 0.25
    d.problem("WARN", "camera_info ignored", "bad_camera_info")  # another kind: logged at once
    d.problem("ERROR", "frame 50 dropped", "dropped_behind")  # a higher level of the same counter too
    assert d.counters == {"dropped_behind": 51, "bad_camera_info": 1}
    assert node.logged == [("WARN", f"frame {i} dropped") for i in range(0, 50, 4)] + [
        ("WARN", "camera_info ignored"), ("ERROR", "frame 50 dropped")]
    assert d._last_problem == "frame 50 dropped"  # the newest, logged or not


def test_hold_ends_only_with_a_later_state():
    """No state() after the fault (no frame came): the level stays raised past hold_s."""
    clock = Clock()
    d = Diagnostics(FakeNode(), hold_s=5.0, clock=clock)
    d.state("OK", "tracking")
    d.problem("WARN", "points_file not changed")
    clock.s += 60.0
    assert d.status() == ("WARN", "points_file not changed")
    d.state("OK", "tracking")
    assert d.status() == ("OK", "tracking")


@pytest.mark.parametrize("hold_s", [0.0, 5.0])
def test_without_hold_the_next_state_lowers_the_level(hold_s):
    clock = Clock()
    d = Diagnostics(FakeNode(), hold_s=hold_s, clock=clock)
    d.state("OK", "compensating")
    d.problem("WARN", "telemetry ignored")
    d.problem("WARN", "tracks dropped")  # same clock tick: calls are ordered, not timed
    assert d.status() == ("WARN", "telemetry ignored")
    d.state("OK", "compensating")
    assert d.status() == (("WARN", "telemetry ignored") if hold_s else ("OK", "compensating"))


@pytest.fixture
def keep_signal_handlers():
    """node_main installs SIGINT/SIGTERM handlers for its context: give pytest its own back."""
    import signal

    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)


def test_node_main_bad_input_is_one_line_and_exit_2(keep_signal_handlers, capsys):
    from bladevib_ros.errors import InputError
    from bladevib_ros.nodes.entry import node_main

    def factory(**kwargs):
        raise InputError("points_file /nowhere.yaml: no such file")

    assert node_main("tracker", factory, ["tracker"]) == 2
    assert capsys.readouterr().err == "tracker: error: points_file /nowhere.yaml: no such file\n"


def test_node_main_spins_until_shutdown_then_closes_the_node(keep_signal_handlers):
    from rclpy.node import Node

    from bladevib_ros.nodes.entry import node_main

    class Stopper(Node):
        """Takes a parameter from the command line, stops its own context on the first tick."""

        def __init__(self, context, **kwargs):
            super().__init__("stopper", context=context, **kwargs)
            self.ticks = self.declare_parameter("ticks", 0).value
            self.closed = False
            self.create_timer(0.01, self._tick)
            self._context = context
            made.append(self)

        def _tick(self):
            self.ticks += 1
            self._context.try_shutdown()

        def close(self):
            self.closed = True

    made = []
    assert node_main("stopper", Stopper, ["stopper", "--ros-args", "-p", "ticks:=10"]) == 0
    assert made[0].ticks == 11 and made[0].closed


def test_report_gives_the_matched_subscriptions_of_each_publisher(ros_context):
    import time

    from rclpy.node import Node
    from sensor_msgs.msg import PointCloud2

    node, listener = Node("producer", context=ros_context), Node("listener", context=ros_context)
    try:
        node.create_publisher(PointCloud2, "report_tracks", 10)  # names no other test uses: an earlier
        # test's participant in this process can stay discovered on "tracks" for a while
        node.create_publisher(PointCloud2, "report_displacement", 10)
        d = Diagnostics(node)
        listener.create_subscription(PointCloud2, "report_tracks", lambda m: None, 10)
        deadline = time.monotonic() + 5
        while node.count_subscribers("report_tracks") < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        values = {kv.key: kv.value for kv in d.report().values}
        assert {k: v for k, v in values.items() if k.startswith("subscribers:")} == {
            "subscribers:/report_tracks": "1", "subscribers:/report_displacement": "0"}  # not /diagnostics, /parameter_events
    finally:
        listener.destroy_node()
        node.destroy_node()


def test_sigterm_during_a_callback_lets_it_finish_publishing(keep_signal_handlers):
    """The signal arrives inside a callback that publishes after it: no exception, exit 0."""
    import os
    import signal

    from rclpy.node import Node
    from std_msgs.msg import String

    from bladevib_ros.nodes.entry import node_main

    class Publisher(Node):
        def __init__(self, context, **kwargs):
            super().__init__("sigterm_publisher", context=context, **kwargs)
            self.pub = self.create_publisher(String, "sigterm_test", 10)
            self.create_timer(0.01, self._tick)
            self.published = 0
            made.append(self)

        def _tick(self):
            os.kill(os.getpid(), signal.SIGTERM)  # the handler runs right here, mid-callback
            self.pub.publish(String(data="after the signal"))
            self.published += 1

    made = []
    assert node_main("sigterm_publisher", Publisher, ["sigterm_publisher"]) == 0
    assert made[0].published == 1


def test_a_stopping_node_publishes_its_final_counters(keep_signal_handlers, monkeypatch):
    """At SIGTERM node_main publishes the node's diagnostics once more, after close(): a monitor
    (`bladevib graph --processes`) reads the final counters, not the last periodic report's (a recorder
    that got all its messages within its last second of life was summed up as 0 msgs)."""
    import os
    import signal

    from rclpy.node import Node

    from bladevib_ros.nodes.entry import node_main

    published = []
    publish = Diagnostics.publish

    def recording(self):
        published.append(dict(self.counters))
        publish(self)

    monkeypatch.setattr(Diagnostics, "publish", recording)

    class Counter(Node):
        def __init__(self, context, **kwargs):
            super().__init__("final_counters", context=context, **kwargs)
            self.diag = Diagnostics(self, period_s=60.0)  # no periodic report in this test's life
            self.create_timer(0.01, self._tick)

        def _tick(self):
            self.diag.count("messages", 5)
            os.kill(os.getpid(), signal.SIGTERM)

        def close(self):
            self.diag.count("written", 5)

    assert node_main("final_counters", Counter, ["final_counters"]) == 0
    assert published == [{"messages": 5, "written": 5}]


def test_every_node_derives_from_lean_node_whose_endpoints_have_no_event_handlers(ros_context):
    """The executor rebuilds every waitable into its wait set at each wait, in Python: rclpy's two default
    QoS event handlers per endpoint tripled the cost of a wait in the graph (nodes/common.LeanNode)."""
    from rclpy.event_handler import EventHandler, PublisherEventCallbacks
    from sensor_msgs.msg import PointCloud2

    from bladevib_ros.graph import NODES, node_class
    from bladevib_ros.nodes.common import LeanNode

    assert all(issubclass(node_class(name), LeanNode) for name in NODES)
    node = LeanNode("lean", context=ros_context)
    try:
        node.create_publisher(PointCloud2, "tracks", 10)
        node.create_subscription(PointCloud2, "displacement", lambda m: None, 10)
        assert not [w for w in node.waitables if isinstance(w, EventHandler)]
        # callbacks given explicitly are rclpy's as they are: the matched handler and its two defaults
        node.create_publisher(PointCloud2, "drift", 10, event_callbacks=PublisherEventCallbacks(matched=print))
        assert len([w for w in node.waitables if isinstance(w, EventHandler)]) == 3
    finally:
        node.destroy_node()


def test_diagnostics_report_a_link_that_cannot_connect_for_as_long_as_it_lasts(ros_context):
    """What rclpy's default event handlers only logged: an incompatible QoS or another type on a topic."""
    import time

    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image, PointCloud2

    from bladevib_ros.nodes.common import ENDPOINTS_KEY, LeanNode, endpoint_problems

    elsewhere = Context()  # another participant, as another process: one refuses a second type on a topic
    rclpy.init(context=elsewhere)
    node, other = LeanNode("producer", context=ros_context), Node("consumer", context=elsewhere)
    try:
        node.create_publisher(PointCloud2, "tracks", 10)  # reliable, volatile
        node.create_subscription(PointCloud2, "displacement", lambda m: None, 10)
        d = Diagnostics(node, hold_s=0.0)
        d.state("OK", "tracking")
        d.check_endpoints()
        assert d.status() == ("OK", "tracking") and d.values[ENDPOINTS_KEY] == "0"
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        late = other.create_subscription(PointCloud2, "tracks", lambda m: None, latched)  # wants old messages: none kept
        wrong = other.create_publisher(Image, "displacement", 10)
        deadline = time.monotonic() + 5  # discovered, with the name of their node (it may come a moment later)
        while sum("consumer" in p for p in endpoint_problems(node)) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        for _ in range(2):  # still there at the next report: still reported
            d.state("OK", "tracking")
            d.check_endpoints()
            level, message = d.status()
            assert level == "WARN" and d.values[ENDPOINTS_KEY] == "2"
        assert message == "/displacement: the publisher of consumer has type sensor_msgs/msg/Image, not " \
                          "sensor_msgs/msg/PointCloud2: no messages pass"
        assert d._last_problem == "/tracks: the subscription of consumer has incompatible QoS, no messages pass " \
                                  "(ERROR: Volatile publisher and transient local subscription)"
        d.problem("WARN", "frame dropped")  # a newer input fault stays the last problem while the links stay bad
        d.check_endpoints()
        assert d._last_problem == "frame dropped" and d.values[ENDPOINTS_KEY] == "2"
        other.destroy_subscription(late)
        other.destroy_publisher(wrong)
        deadline = time.monotonic() + 5
        while (node.count_subscribers("tracks") or node.count_publishers("displacement") > 1) and time.monotonic() < deadline:
            time.sleep(0.01)
        d.check_endpoints()
        d.state("OK", "tracking")
        assert d.status() == ("OK", "tracking") and d.values[ENDPOINTS_KEY] == "0"
    finally:
        other.destroy_node()
        node.destroy_node()
        rclpy.try_shutdown(context=elsewhere)


def test_periodic_timers_of_one_process_are_restarted_together_and_cancelled_ones_stay_cancelled(ros_context):
    """graph.InProcessGraph aligns them (one executor wait for all of them instead of one each)."""
    from rclpy.timer import Timer

    from bladevib_ros.nodes.common import LeanNode, align_periodic_timers

    nodes = [LeanNode(f"aligned{i}", context=ros_context) for i in range(3)]
    for node in nodes:
        node.diag = Diagnostics(node)  # as every node has it
    diags = [node.diag for node in nodes]
    idle = nodes[0].create_timer(0.5, lambda: None)
    idle.cancel()  # e.g. the drift compensator's telemetry wait while no frame is held
    reset = []
    real_reset = Timer.reset
    Timer.reset = lambda self: (reset.append(self), real_reset(self))
    try:
        align_periodic_timers(nodes)
    finally:
        Timer.reset = real_reset
    assert reset == [t for node, d in zip(nodes, diags) for t in (node._service_timer, d._timer)]
    assert idle.is_canceled() and not any(t.is_canceled() for t in reset)
    for node in nodes:
        node.destroy_node()

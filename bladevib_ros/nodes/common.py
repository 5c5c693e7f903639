"""What every node shares: its base class, parameters, QoS, /diagnostics (main() is in :mod:`bladevib_ros.nodes.entry`)."""
from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSCompatibility, qos_check_compatible, qos_profile_sensor_data

# REP-2003 as image_pipeline does on Jazzy: publishers reliable (default),
# subscribers best-effort, which connects to both reliable and best-effort publishers.
SENSOR_QOS = qos_profile_sensor_data
PUBLISHER_DEPTH = 10
PROBLEM_HOLD_S = 5.0  # how long a node's /diagnostics keeps a fault's level after it last happened
LOG_INTERVAL_S = 1.0  # a fault of one kind (level and counter) is logged at most this often; every one is counted
SUBSCRIBERS_KEY = "subscribers:"  # + a publisher's topic: /diagnostics value = its matched subscriptions
_UNREPORTED_TOPICS = ("/diagnostics", "/parameter_events", "/rosout")
SERVICE_POLL_S = 0.1  # how often a node answers its services (parameters, type descriptions)
ENDPOINTS_KEY = "incompatible_endpoints"  # /diagnostics value: the links endpoint_problems finds now
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"  # the graph's name of an endpoint whose node's discovery is still under way

LEVELS = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN,
          "ERROR": DiagnosticStatus.ERROR, "STALE": DiagnosticStatus.STALE}


class LeanNode(Node):
    """rclpy's Node with a lean wait set: no QoS event handlers unless given, services polled.

    The executor builds its wait set anew, in Python, at every wait, from every
    entity of every node, and a frame's way through the one-process graph takes
    ~9 waits. rclpy gives every publisher and subscription two default event
    handlers (incompatible QoS, incompatible type) that only log: with the
    graph's five nodes (72 handlers) one wait took 1.6 ms against 0.5 ms without
    them. :class:`Diagnostics` finds the same two faults once a second instead
    (:func:`endpoint_problems`) and reports them on /diagnostics as well as in
    the log. The node's services (7: parameters and type description) were then
    35 of the graph's ~65 entities per wait; they are hidden from the executor
    and answered by one timer every ``SERVICE_POLL_S`` (``ros2 param`` answers
    within 0.1 s). Every node here derives from it.
    """

    def __init__(self, *args, poll_services: bool = True, **kwargs):
        super().__init__(*args, **kwargs)
        if poll_services:  # else the node's own timer calls serve_requests (one executor entity less)
            self._service_timer = self.create_timer(SERVICE_POLL_S, self.serve_requests,
                                                    clock=Clock(clock_type=ClockType.STEADY_TIME))

    @property
    def services(self):
        """None for the executor's wait set: :meth:`serve_requests` answers them."""
        return iter(())

    def serve_requests(self) -> None:
        """Answer every request waiting at the node's services (as the executor would, one at a time)."""
        for srv in self._services:
            while True:
                with srv.handle:
                    request, header = srv.handle.service_take_request(srv.srv_type.Request)
                if header is None:
                    break
                srv.send_response(srv.callback(request, srv.srv_type.Response()), header)

    def create_publisher(self, msg_type, topic, qos_profile, *, event_callbacks=None, **kwargs):
        events = event_callbacks or PublisherEventCallbacks(use_default_callbacks=False)
        return super().create_publisher(msg_type, topic, qos_profile, event_callbacks=events, **kwargs)

    def create_subscription(self, msg_type, topic, callback, qos_profile, *, event_callbacks=None, **kwargs):
        events = event_callbacks or SubscriptionEventCallbacks(use_default_callbacks=False)
        return super().create_subscription(msg_type, topic, callback, qos_profile, event_callbacks=events, **kwargs)


def endpoint_problems(node: Node) -> list[str]:
    """Why a publisher or subscription of ``node`` cannot talk to another endpoint on its topic.

    Two reasons, the ones rclpy's default event handlers log (:class:`LeanNode`):
    QoS policies that do not match (``qos_check_compatible``: e.g. a reliable
    subscription to a best-effort publisher, a transient-local subscription to
    a volatile one), and another message type. Both sides' profiles are taken
    from the graph, so that they are compared as the middleware reports them.
    One line per publisher–subscription pair with one end in ``node``.
    """
    me = (node.get_name(), node.get_namespace())
    topics = {e.topic_name for e in (*node.publishers, *node.subscriptions)} - {"/parameter_events"}
    problems = []
    for topic in sorted(topics):
        subscriptions = node.get_subscriptions_info_by_topic(topic)
        for pub in node.get_publishers_info_by_topic(topic):
            for sub in subscriptions:
                mine = [(e.node_name, e.node_namespace) == me for e in (pub, sub)]
                if not any(mine):
                    continue
                other, role = (sub, "subscription") if mine[0] else (pub, "publisher")
                name = other.node_name if other.node_name != UNKNOWN_NODE else "a node not yet discovered"
                if pub.topic_type != sub.topic_type:
                    problems.append(f"{topic}: the {role} of {name} has type {other.topic_type}, "
                                    f"not {(pub, sub)[mine.index(True)].topic_type}: no messages pass")
                    continue
                compatibility, reason = qos_check_compatible(pub.qos_profile, sub.qos_profile)
                if compatibility == QoSCompatibility.ERROR:
                    problems.append(f"{topic}: the {role} of {name} has incompatible QoS, "
                                    f"no messages pass ({reason.strip().rstrip(';')})")
    return problems


def declare(node: Node, name: str, default, description: str, *,
            min_value: float | None = None, max_value: float | None = None, read_only: bool = False):
    """Declare a parameter with a description (and range) and return its value."""
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if min_value is not None and max_value is not None:
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            raise TypeError(f"range given for non-numeric parameter {name}")
        if isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(min_value), to_value=int(max_value), step=0)]
        else:
            desc.floating_point_range = [FloatingPointRange(from_value=float(min_value), to_value=float(max_value), step=0.0)]
    return node.declare_parameter(name, default, desc).value


class Diagnostics:
    """A node's status on /diagnostics (diagnostic_msgs/DiagnosticArray), published periodically.

    ``count`` keeps running totals (frames, drops, errors); ``set`` holds the latest
    values (rate, offsets); ``state`` is the node's current condition; ``problem``
    logs a fault (one kind, level and counter, at most once per ``LOG_INTERVAL_S``)
    and raises the reported level, so a fault is both in the log and on /diagnostics. Each report also gives, for every topic the node publishes, the
    number of subscriptions its publisher has matched (``subscribers:<topic>``):
    what another process can learn of a link only from the publishing side (the bag
    player waits for them before playing).

    A fault's level is reported until ``hold_s`` after the last fault *and* until a
    later ``state`` call: a ``state`` given during the hold cannot lower the level,
    it takes effect when the hold ends (a dropped frame followed at once by good
    ones would otherwise be replaced before the next publication). With
    ``hold_s=0`` the next ``state`` call lowers the level at once. ``clock`` gives
    seconds on a monotonic clock (injectable for tests). Each publication first
    checks the node's links (:meth:`check_endpoints`).
    """

    def __init__(self, node: Node, period_s: float | None = 1.0, hold_s: float = 0.0,
                 clock: Callable[[], float] = time.monotonic):
        self._node = node
        self._pub = node.create_publisher(DiagnosticArray, "/diagnostics", PUBLISHER_DEPTH)
        self.name = f"{node.get_name()}"
        self.counters: dict[str, int] = {}
        self.values: dict[str, str] = {}
        self.hold_s = hold_s
        self._clock = clock
        self._state = ("OK", "starting")
        self._fault: tuple[str, str] | None = None  # the highest (level, message) since the faults began
        self._fault_s = -math.inf  # clock() at the last problem()
        self._calls = itertools.count()  # orders state() and problem() calls (clock ticks can tie)
        self._state_call = self._fault_call = -1
        self._last_problem = ""
        self._logged_s: dict[tuple[str, str], float] = {}  # (level, counter or message) -> clock() at its last log line
        self._endpoint_problems: list[str] = []
        if period_s is not None:  # None: the node publishes from a timer of its own
            self._timer = node.create_timer(period_s, self.publish)

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def set(self, key: str, value) -> None:
        self.values[key] = value if isinstance(value, str) else f"{value:.6g}" if isinstance(value, float) else str(value)

    def state(self, level: str, message: str) -> None:
        """The node's current condition (replaces the previous one; see the class docstring for faults)."""
        self._state, self._state_call = (level, message), next(self._calls)

    def problem(self, level: str, message: str, counter: str | None = None, log: bool = True) -> None:
        """Something went wrong with an input: log it, count it, report it. ``log=False``: a fault already
        reported that is still there; it keeps the level raised but is neither logged again nor made the
        ``last_problem`` (a newer input fault stays that)."""
        if counter:
            self.count(counter)
        if log:
            # throttled here, not by rclpy's throttle_duration_sec: that one finds its call site with
            # inspect.getframeinfo, which reads the source file: ~0.4 ms per call even when nothing is
            # logged, paid for every dropped frame by a node that is already behind
            key, now = (level, counter or message), self._clock()
            if now - self._logged_s.get(key, -math.inf) >= LOG_INTERVAL_S:
                self._logged_s[key] = now
                logger = self._node.get_logger()
                (logger.error if level == "ERROR" else logger.warning)(message)
            self._last_problem = message
        if not self._fault_active() or _rank(level) > _rank(self._fault[0]):
            self._fault = (level, message)
        self._fault_s, self._fault_call = self._clock(), next(self._calls)

    def _fault_active(self) -> bool:
        return self._fault is not None and (self._clock() - self._fault_s < self.hold_s
                                            or self._fault_call > self._state_call)

    def status(self) -> tuple[str, str]:
        """The (level, message) reported now: the state's, or an active fault's when that is higher."""
        if self._fault_active() and _rank(self._fault[0]) > _rank(self._state[0]):
            return self._fault
        return self._state

    def report(self) -> DiagnosticStatus:
        """The status as published: level, message, counters, values, last problem, matched subscribers."""
        level, message = self.status()
        status = DiagnosticStatus(level=LEVELS[level], name=self.name, message=message,
                                  hardware_id=self._node.get_fully_qualified_name())
        items = {**{k: str(v) for k, v in self.counters.items()}, **self.values}
        if self._last_problem:
            items["last_problem"] = self._last_problem
        items.update({SUBSCRIBERS_KEY + pub.topic_name: str(pub.get_subscription_count())
                      for pub in self._node.publishers if pub.topic_name not in _UNREPORTED_TOPICS})
        status.values = [KeyValue(key=k, value=v) for k, v in items.items()]
        return status

    def check_endpoints(self) -> None:
        """:func:`endpoint_problems` as faults, logged when new and reported for as long as they last."""
        found = endpoint_problems(self._node)
        for text in found:
            self.problem("WARN", text, log=text not in self._endpoint_problems)
        self._endpoint_problems = found
        self.set(ENDPOINTS_KEY, len(found))

    def listeners(self) -> int:
        """Subscriptions matched by the /diagnostics publisher (monitors that hear the reports)."""
        return self._pub.get_subscription_count()

    def publish(self) -> None:
        self.check_endpoints()
        msg = DiagnosticArray(status=[self.report()])  # the field is "status" (a list); unknown kwargs are ignored
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(msg)


def align_periodic_timers(nodes) -> None:
    """Restart the service polls and the /diagnostics timers of ``nodes`` (one executor) at one instant.

    rcl keeps a periodic timer on its grid (next call = last due time + period), so
    timers started together with periods that divide one another stay due together
    and run in one executor wait: five nodes' polls started apart cost five waits
    every ``SERVICE_POLL_S``, aligned one.
    """
    for node in nodes:
        diag = node_diagnostics(node)
        for timer in (getattr(node, "_service_timer", None), getattr(diag, "_timer", None)):
            if timer is not None:
                timer.reset()


def node_diagnostics(node) -> Diagnostics | None:
    """The node's :class:`Diagnostics` (an attribute, ``self.diag`` in every node here), or None."""
    return next((v for v in vars(node).values() if isinstance(v, Diagnostics)), None)


def _rank(level: str) -> int:
    return list(LEVELS).index(level)


def declare_settings(node: Node, schema) -> dict:
    """Declare a core module's settings (core/settings.py) as parameters; return their values."""
    return {s.name: declare(node, s.name, s.default, s.description, min_value=s.min_value, max_value=s.max_value)
            for s in schema}


def take_delivered(subscription) -> list:
    """Messages already delivered to ``subscription`` that its callback has not seen yet, oldest first.

    An executor hands each subscription one message per wait, so a frame can
    overtake telemetry that was published before it. A node that must see its
    inputs in publication order takes the other queues first (the same take
    the executor itself does).
    """
    out = []
    with subscription.handle:
        while (info := subscription.handle.take_message(subscription.msg_type, subscription.raw)) is not None:
            out.append(info[0])
    return out

"""``bag_player``: replay a bag directory (shared interfaces §1) as live topics.

Bag messages are published under their topic names as the raw CDR bytes of the bag, on
reliable publishers, timed by their header stamps (``/clock`` for ``use_sim_time``); a
``telemetry.tlog`` beside the bag is published as mavros topics, merged in time order.
``rate`` > 0 paces playback (1.0 = real time); ``rate`` = 0 is lockstep on
``lockstep_topic`` with telemetry ``telemetry_lead_s`` ahead. Before the first message
the player waits for its consumers; at the end it reports ``finished`` on /diagnostics
(:func:`is_finished_status`) and, with ``exit_on_end``, shuts its context down
(:class:`BagPlayer`).
"""
from __future__ import annotations

import heapq
import itertools
import sys
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg

from bladevib_ros.core.drift import DriftParams
from bladevib_ros.errors import InputError
from bladevib_ros.io.bag import IMAGE_TYPES, TYPESTORE, BagError, SessionBag
from bladevib_ros.nodes.common import PUBLISHER_DEPTH, SENSOR_QOS, SUBSCRIBERS_KEY, Diagnostics, LeanNode, declare
from bladevib_ros.nodes.entry import node_main
from bladevib_ros.nodes.messages import cdr_stamp_ns, message_class, ns_to_stamp
from bladevib_ros.nodes.telemetry_msgs import TOPIC_TYPES

FINISHED = "finished"
TLOG_NAME = "telemetry.tlog"
IMAGE_MSGTYPES = frozenset(IMAGE_TYPES.values())
# Reliable keep-last history of the bag topics: a burst of this many messages (rate 0 without
# lockstep, a slow process) is kept for late acknowledgement instead of being overwritten.
# (Publisher.wait_for_all_acked is no flow control: across processes an acknowledgement waits for
# Fast DDS' periodic heartbeat, ~1 s per message.)
PLAYER_DEPTH = 100
# The 'finished' report is repeated for 1 s before exit_on_end's shutdown (counted from when
# diagnostics_listeners are matched) so that it arrives also where the player's /diagnostics
# publisher was discovered only moments ago (processes: the monitor may take seconds).
FINISHED_REPORTS, FINISHED_REPORT_PERIOD_S = 5, 0.2
_STEADY = Clock(clock_type=ClockType.STEADY_TIME)


def is_finished_status(msg: DiagnosticArray, name: str = "bag_player") -> bool:
    """True if a /diagnostics message says that the player ``name`` has finished playback."""
    return any(s.name == name and s.message == FINISHED for s in msg.status)


def starts_with_header(msgtype: str) -> bool:
    """True if the message's first field is a std_msgs/Header (so its stamp is at a fixed offset)."""
    fields = TYPESTORE.fielddefs[msgtype][1]
    return bool(fields) and fields[0][1][1:] == ("std_msgs/msg/Header",)


@dataclass
class Item:
    """One message to publish: a bag message (raw CDR) or a telemetry message (rclpy object)."""

    stamp_ns: int
    topic: str
    payload: object
    is_image: bool = False


def telemetry_ahead(items: list[Item], lead_ns: int) -> list[tuple[float, Item]]:
    """Telemetry (in stamp order) keyed for a lockstep merge with the images by stamp.

    A message is due before an image stamped S once the previous message of its topic
    is stamped at most S + lead: key = previous stamp - lead (-inf for a topic's
    first). So before the image go all messages stamped up to S + lead and, per topic,
    the first one past it; a consumer that has that one knows the others are there.
    """
    previous: dict[str, int] = {}
    keyed = []
    for item in items:
        p = previous.get(item.topic)
        keyed.append((float("-inf") if p is None else p - lead_ns, item))
        previous[item.topic] = item.stamp_ns
    return sorted(keyed, key=lambda pair: pair[0])


class PlayerConfigError(InputError):
    """A player parameter that cannot work."""


def parse_subscribers(entry: str) -> tuple[str, int]:
    """``"<topic>:<n>"`` -> (topic, n); :class:`PlayerConfigError` if it is not of that form."""
    topic, sep, n = entry.rpartition(":")
    if not (sep and topic and n.isdigit() and int(n) > 0):
        raise PlayerConfigError(f"wait_for_subscribers entry {entry!r} is not '<topic>:<n>' with n >= 1")
    return topic, int(n)


class BagPlayer(LeanNode):
    """Publishes a bag directory's topics (and its ``telemetry.tlog``) paced by header stamps.

    Lockstep (``rate`` = 0): after each image the player waits until the consumer at the end
    of the pipeline has published a message on ``lockstep_topic`` whose header stamp equals
    (or passes) the image's stamp, so nothing is dropped however slow the consumers are; a
    wait longer than ``lockstep_timeout_s`` is counted as a stall and playback moves on. With
    ``lockstep_ahead`` n it waits, after each image, for the answer to the image n before it
    (a consumer that answers n images late: the drift compensator's ``smoothing_lag_frames``),
    and at the end for the last one. In lockstep the telemetry (from the tlog or recorded in
    the bag) runs ahead of the images by ``telemetry_lead_s``: before an image stamped S,
    every telemetry message stamped up to S + lead is published and, per topic, the first one
    past it, which tells the drift compensator that the telemetry up to its horizon is
    complete (the order a live autopilot's telemetry would have). ``bladevib graph`` sets the
    lead from the drift compensator's ``telemetry_lead_s``.

    Before the first message every topic it publishes needs ``min_subscribers`` matched
    subscribers, in lockstep ``lockstep_topic`` a matched publisher, and every
    ``wait_for_subscribers`` entry ``"<topic>:<n>"`` (a link further down the pipeline:
    ``"tracks:1"``) a publisher whose node reports on /diagnostics that it has matched at
    least ``n`` subscriptions (``subscribers:<topic>``,
    :class:`~bladevib_ros.nodes.common.Diagnostics`): only the publishing side knows that its
    subscribers are matched. Then it waits ``settle_s`` more, so the first image is not lost
    by a node process that starts (or is discovered) later; ``bladevib graph`` fills the list
    from the nodes it starts.
    """

    def __init__(self, **kwargs):
        super().__init__("bag_player", **kwargs)
        bag = declare(self, "bag", "", "bag directory to play (metadata.yaml + storage files)")
        self.rate = declare(self, "rate", 1.0, "playback speed by header stamps: 1.0 real time; 0 lockstep with lockstep_topic",
                            min_value=0.0, max_value=1000.0)
        self.loop = declare(self, "loop", False, "start again at the end of the bag")
        self.start_offset_s = declare(self, "start_offset_s", 0.0, "skip this many seconds (header stamps) from the start",
                                      min_value=0.0, max_value=1e6)
        self.lockstep_topic = declare(self, "lockstep_topic", "displacement",
                                      "rate 0: wait after each image for a message with its stamp here ('' = no wait)")
        lockstep_type = declare(self, "lockstep_type", "sensor_msgs/msg/PointCloud2", "message type of lockstep_topic")
        self.lockstep_timeout_s = declare(self, "lockstep_timeout_s", 2.0, "rate 0: give up waiting after this long (counted as a stall)",
                                          min_value=0.001, max_value=3600.0)
        self.lockstep_ahead = declare(self, "lockstep_ahead", DriftParams().smoothing_lag_frames,
                                      "rate 0: images played before the oldest unanswered one is answered (the drift "
                                      "compensator answers smoothing_lag_frames late; default its default)",
                                      min_value=0, max_value=600)
        self.min_subscribers = declare(self, "min_subscribers", 1, "wait until every bag topic has this many subscribers",
                                       min_value=0, max_value=100)
        self.wait_timeout_s = declare(self, "wait_timeout_s", 10.0, "start anyway after waiting this long for subscribers",
                                      min_value=0.0, max_value=3600.0)
        wait_for = [parse_subscribers(e) for e in declare(
            self, "wait_for_subscribers", Parameter.Type.STRING_ARRAY,
            "before playing, wait until the publisher of each <topic>:<n> reports n matched subscriptions on /diagnostics") or []]
        self.wait_for_subscribers = {self.resolve_topic_name(topic, only_expand=True): n for topic, n in wait_for}
        self.settle_s = declare(self, "settle_s", 0.5, "once subscribers are there, wait this long for late ones (e.g. a recorder)",
                                min_value=0.0, max_value=60.0)
        self.end_grace_s = declare(self, "end_grace_s", 1.0, "keep running this long after the last message before finishing",
                                   min_value=0.0, max_value=3600.0)
        self.exit_on_end = declare(self, "exit_on_end", True, "shut the node (and a one-process graph) down after playback")
        self.diagnostics_listeners = declare(
            self, "diagnostics_listeners", 0, "exit_on_end: first repeat the 'finished' report until /diagnostics has this "
            "many subscribers (at most wait_timeout_s): a monitor in another process may be discovered late",
            min_value=0, max_value=100)
        self.telemetry = declare(self, "telemetry", True, f"publish {TLOG_NAME} from the bag directory as mavros topics")
        self.telemetry_lead_ns = round(1e9 * declare(
            self, "telemetry_lead_s", DriftParams().telemetry_lead_s,
            "rate 0: telemetry runs this far ahead of the images (the drift compensator's telemetry_lead_s)",
            min_value=0.0, max_value=10.0))

        self.diag = Diagnostics(self)
        if not bag:
            raise BagError("parameter 'bag' is empty: give the bag directory to play")
        self.bag_dir = Path(bag)
        self.bag = SessionBag(self.bag_dir)  # raises BagError with a one-line message
        unknown = [t for t in self.bag.skipped_topics if not t.endswith("/_service_event")]
        if unknown:  # interfaces §1: other topics are ignored, never a reason to refuse the bag
            self.diag.problem("WARN", f"not playing {', '.join(unknown)}: message type unknown to ROS 2 Jazzy",
                              "skipped_topics")
        # One publisher per topic: every publisher adds its QoS events to the executor's wait set.
        self._bag_pubs = {topic: self.create_publisher(message_class(msgtype), topic, PLAYER_DEPTH)
                          for topic, msgtype in {c.topic: c.msgtype for c in self.bag.connections}.items()}
        self._header = {c.topic: starts_with_header(c.msgtype) for c in self.bag.connections}
        self._image_topics = {c.topic for c in self.bag.connections if c.msgtype in IMAGE_MSGTYPES}
        self._telemetry_in_bag = sorted(set(TOPIC_TYPES) & set(self.bag.topics))
        self._telemetry = self._load_telemetry()
        # Publishers exist before playback, so that subscribers can match them before the first message.
        self._telemetry_pubs = {topic: self.create_publisher(msg_type, topic, PLAYER_DEPTH) for topic, msg_type in {
            item.topic: type(item.payload) for item in self._telemetry if item.topic not in self._bag_pubs}.items()}
        self._clock_pub = self.create_publisher(ClockMsg, "/clock", PUBLISHER_DEPTH)
        if self.rate == 0.0 and self.lockstep_topic:
            # Reliable, unlike the pipeline's sensor-data subscribers: a lost answer would cost a stall,
            # and the answering publisher is reliable (REP-2003), so the two connect.
            self._lockstep_sub = self.create_subscription(message_class(lockstep_type), self.lockstep_topic,
                                                          self._on_lockstep, PUBLISHER_DEPTH, raw=True)
        self._matched: dict[tuple[str, str], int] = {}  # (node, topic) -> matched subscriptions it last reported
        if self.wait_for_subscribers:
            self._diag_sub = self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, SENSOR_QOS)

        self._items: Iterator[Item] = iter(())
        self._next: Item | None = None
        self._t0_stamp_ns = 0  # stamp played at wall time _t0_wall_ns
        self._t0_wall_ns = 0
        self._clock_ns = -1
        self._waiting_for_ns: int | None = None  # lockstep: stamp of the image being processed downstream
        self._unanswered: deque[int] = deque()  # lockstep: stamps of the images played and not yet answered
        self._wait_started_ns = 0
        self._created_ns = time.monotonic_ns()
        self._ready_since_ns: int | None = None
        self._phase = "waiting for subscribers"  # -> playing -> ending -> finished
        self.diag.state("OK", self._phase)
        self.diag.set("bag", str(self.bag_dir))
        self._timer = self.create_timer(0.02, self._step, clock=_STEADY)

    # -- reading ---------------------------------------------------------------------------
    def _load_telemetry(self) -> list[Item]:
        """The telemetry as mavros messages, in stamp order: the bag's own mavros topics (raw CDR),
        else the tlog's samples (empty without either)."""
        tlog = self.bag_dir / TLOG_NAME
        in_bag = self._telemetry_in_bag
        if in_bag:  # recorded live: the bag's own telemetry topics win over the sidecar
            if self.telemetry and tlog.is_file():
                self.diag.problem("WARN", f"not replaying {TLOG_NAME}: the bag has {', '.join(in_bag)}")
            items = self._read_items(in_bag)
            return sorted(items, key=lambda item: item.stamp_ns)
        if not (self.telemetry and tlog.is_file()):
            return []
        from bladevib_ros.io.tlog import read_tlog_telemetry  # only sessions with a tlog need pymavlink
        from bladevib_ros.nodes.telemetry_msgs import samples_to_msgs

        try:
            samples = read_tlog_telemetry(tlog)
        except InputError as exc:  # a bad sidecar must not stop the images
            self.diag.problem("ERROR", f"{TLOG_NAME} not replayed: {exc}", "errors")
            return []
        self.diag.set("telemetry_samples", len(samples))
        return sorted((Item(stamp_ns, topic, msg) for stamp_ns, topic, msg in samples_to_msgs(samples)),
                      key=lambda item: item.stamp_ns)

    def _bag_items(self) -> Iterator[Item]:
        """The bag's messages but its telemetry topics (those are in ``_telemetry``), in bag order."""
        return self._read_items([c.topic for c in self.bag.connections if c.topic not in self._telemetry_in_bag])

    def _read_items(self, topics: list[str]) -> Iterator[Item]:
        last_ns = None
        for topic, receive_ns, raw, _ in self.bag.messages(topics):
            if self._header[topic]:
                try:
                    stamp_ns = cdr_stamp_ns(raw)
                except BagError as exc:  # one bad message: skip it, keep playing
                    self.diag.problem("WARN", f"skipped a message on {topic}: {exc}", "corrupt")
                    continue
            else:  # messages without a header (rare in sessions) keep their place after the previous one
                stamp_ns = last_ns if last_ns is not None else receive_ns
            last_ns = stamp_ns
            yield Item(stamp_ns, topic, raw, topic in self._image_topics)

    def _playlist(self) -> Iterator[Item]:
        """Bag and telemetry messages merged by stamp (in lockstep the telemetry ahead,
        :func:`telemetry_ahead`), from ``start_offset_s`` on."""
        bag = self._bag_items()
        first = next(bag, None)
        stamps = [i.stamp_ns for i in [first, *self._telemetry[:1]] if i is not None]
        if not stamps:
            return
        start_ns = min(stamps) + round(self.start_offset_s * 1e9)
        bag = itertools.chain([first] if first is not None else [], bag)
        if self.rate == 0.0:
            # on equal keys telemetry first: its predecessor is within the image's horizon
            ahead = (((k, 0), item) for k, item in telemetry_ahead(self._telemetry, self.telemetry_lead_ns))
            keyed = heapq.merge(ahead, (((item.stamp_ns, 1), item) for item in bag), key=lambda pair: pair[0])
            merged = (item for _, item in keyed)
        else:
            merged = heapq.merge(bag, self._telemetry, key=lambda item: item.stamp_ns)
        yield from (item for item in merged if item.stamp_ns >= start_ns)

    # -- playing ---------------------------------------------------------------------------
    def _subscribers_ready(self) -> bool:
        pubs = {**self._bag_pubs, **self._telemetry_pubs}
        return all(p.get_subscription_count() >= self.min_subscribers for p in pubs.values())

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            for kv in status.values:
                topic = kv.key[len(SUBSCRIBERS_KEY):]
                if kv.key.startswith(SUBSCRIBERS_KEY) and topic in self.wait_for_subscribers and kv.value.isdigit():
                    self._matched[status.name, topic] = int(kv.value)

    def _missing_subscribers(self) -> list[str]:
        """The ``wait_for_subscribers`` entries not met yet, as ``<topic>:<matched>/<n>``."""
        missing = []
        for topic, n in self.wait_for_subscribers.items():
            matched = max((m for (_, t), m in self._matched.items() if t == topic), default=0)
            if matched < n:
                missing.append(f"{topic}:{matched}/{n}")
        return missing

    def _ready(self) -> bool:
        """Consumers are there, the pipeline's links too, and in lockstep the node that answers on lockstep_topic."""
        lock = self.rate > 0.0 or not self.lockstep_topic or self._lockstep_sub.get_publisher_count() > 0
        return lock and self._subscribers_ready() and not self._missing_subscribers()

    def _start(self) -> None:
        if not self._subscribers_ready():
            missing = sorted(t for t, p in {**self._bag_pubs, **self._telemetry_pubs}.items() if p.get_subscription_count() < self.min_subscribers)
            self.diag.problem("WARN", f"started after {self.wait_timeout_s:g} s with fewer than {self.min_subscribers} "
                              f"subscribers on {', '.join(missing)}")
        if missing := self._missing_subscribers():
            self.diag.problem("WARN", f"started after {self.wait_timeout_s:g} s with matched/wanted subscribers "
                              f"{', '.join(missing)} (a node started late or not at all: its first messages are lost)")
        if self.wait_for_subscribers:
            self.destroy_subscription(self._diag_sub)  # only needed before the start
        wait_s = (time.monotonic_ns() - self._created_ns) * 1e-9
        self.diag.set("wait_s", wait_s)
        self.get_logger().info(f"playing after waiting {wait_s:.2f} s for the consumers")
        self._rewind()
        self._phase = "playing"
        self.diag.state("OK", self._phase)

    def _rewind(self) -> None:
        self._items = self._playlist()
        self._next = next(self._items, None)
        if self._next is not None:
            self._t0_stamp_ns, self._t0_wall_ns = self._next.stamp_ns, time.monotonic_ns()

    def _step(self) -> None:
        """Timer callback: publish whatever is due, then sleep until the next message is."""
        if self._phase == FINISHED:  # repeat the report: a just-discovered monitor may have missed it
            self.diag.publish()
            listeners = self.diag.listeners()
            if listeners >= self.diagnostics_listeners:
                self._reports_left -= 1
            elif time.monotonic_ns() - self._finished_ns > self.wait_timeout_s * 1e9:
                self.get_logger().warning(f"finished, but {listeners} of {self.diagnostics_listeners} "
                                          f"/diagnostics listeners matched after {self.wait_timeout_s:g} s: not heard")
                self._reports_left = 0
            if self._reports_left <= 0:
                self._timer.cancel()
                if self.exit_on_end:
                    self.context.try_shutdown()
            return
        try:
            self._play_due()
        except BagError as exc:
            self.diag.problem("ERROR", str(exc), "errors")
            self.diag.publish()
            raise

    def _play_due(self) -> None:
        now_ns = time.monotonic_ns()
        if self._phase == "waiting for subscribers":
            if self._ready_since_ns is None and self._ready():
                self._ready_since_ns = now_ns
            waited_too_long = now_ns - self._created_ns >= self.wait_timeout_s * 1e9
            settled = self._ready_since_ns is not None and now_ns - self._ready_since_ns >= self.settle_s * 1e9
            if not (settled or waited_too_long):
                return
            self._start()
        if self._waiting_for_ns is not None:
            waited_ns = now_ns - self._wait_started_ns
            if waited_ns < self.lockstep_timeout_s * 1e9:  # woken early: keep waiting for the consumer
                self._set_period(self.lockstep_timeout_s - waited_ns * 1e-9)
                return
            self.diag.problem("WARN", f"lockstep: no {self.lockstep_topic} for stamp {self._waiting_for_ns} "
                              f"within {self.lockstep_timeout_s:g} s", "stalls")
            self._answered(self._waiting_for_ns)
        published: set[str] = set()  # lockstep: the topics published in this callback
        while self._next is not None:
            item = self._next
            if self.rate > 0.0:
                due_ns = self._t0_wall_ns + (item.stamp_ns - self._t0_stamp_ns) / self.rate
                if due_ns > now_ns + 200_000:
                    self._set_period((due_ns - now_ns) * 1e-9)
                    return
            self._publish(item)
            self._next = next(self._items, None)
            if self._next is None and self.loop:
                self.diag.count("loops")
                self._rewind()
            if self.rate == 0.0:
                if item.is_image and self._lockstep_active():
                    self._unanswered.append(item.stamp_ns)
                if len(self._unanswered) > self.lockstep_ahead:
                    self._wait_for(self._unanswered[0])
                    return
                # The consumers run after each image and before a topic's next message (no queue of
                # theirs gets two from one callback); the messages before an image go out together.
                published.add(item.topic)
                if item.is_image or self._next is None or self._next.topic in published:
                    self._set_period(0.0)
                    return
            now_ns = time.monotonic_ns()
        if self._unanswered:  # the last images' answers, before the end is reported
            self._wait_for(self._unanswered[-1])
            return
        self._end_of_bag()

    def _wait_for(self, stamp_ns: int) -> None:
        self._waiting_for_ns, self._wait_started_ns = stamp_ns, time.monotonic_ns()
        self._set_period(self.lockstep_timeout_s)

    def _answered(self, stamp_ns: int) -> None:
        """The images up to ``stamp_ns`` need no answer any more (given, or waited for in vain)."""
        while self._unanswered and self._unanswered[0] <= stamp_ns:
            self._unanswered.popleft()
        if self._waiting_for_ns is not None and stamp_ns >= self._waiting_for_ns:
            self._waiting_for_ns = None
            self._set_period(0.0)

    def _end_of_bag(self) -> None:
        if self._phase != "ending":
            self._phase = "ending"
            self.diag.state("OK", self._phase)
            self._set_period(max(self.end_grace_s, 1e-3))
            return
        self._phase = FINISHED
        self.diag.state("OK", FINISHED)
        self.diag.publish()
        self.get_logger().info(f"finished: {self.diag.counters.get('messages', 0)} messages, "
                               f"{self.diag.counters.get('stalls', 0)} lockstep stalls")
        self._reports_left, self._finished_ns = FINISHED_REPORTS, time.monotonic_ns()
        self._set_period(FINISHED_REPORT_PERIOD_S)

    def _lockstep_active(self) -> bool:
        """Lockstep waits only if someone publishes the lockstep topic; otherwise it would stall on every frame."""
        active = bool(self.lockstep_topic) and self.count_publishers(self.lockstep_topic) > 0
        if bool(self.lockstep_topic) and not active and "lockstep" not in self.diag.values:
            self.diag.problem("WARN", f"lockstep: nobody publishes {self.lockstep_topic}; playing without waiting")
            self.diag.set("lockstep", "off")
        return active

    def _set_period(self, period_s: float) -> None:
        self._timer.timer_period_ns = max(int(period_s * 1e9), 100_000)
        self._timer.reset()

    def _publish(self, item: Item) -> None:
        if item.stamp_ns > self._clock_ns:
            self._clock_ns = item.stamp_ns
            self._clock_pub.publish(ClockMsg(clock=ns_to_stamp(item.stamp_ns)))
        pub = self._bag_pubs.get(item.topic)
        if pub is None:
            pub = self._telemetry_pubs[item.topic]
            self.diag.count("telemetry")
        pub.publish(item.payload)
        self.diag.count("messages")
        if item.is_image:
            self.diag.count("images")

    @property
    def finished(self) -> bool:
        """True once the whole bag has been played (in-process counterpart of :func:`is_finished_status`)."""
        return self._phase == FINISHED

    def _on_lockstep(self, raw: bytes) -> None:
        self._answered(cdr_stamp_ns(raw))

    def close(self) -> None:
        self.bag.close()


def main(args=None) -> int:
    return node_main("bag_player", BagPlayer, args)


if __name__ == "__main__":
    sys.exit(main())

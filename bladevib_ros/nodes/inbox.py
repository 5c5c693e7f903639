"""A frame subscription that cannot lose frames silently when its node falls behind.

A sensor-data subscription (KEEP_LAST, depth 5) overwrites older frames inside the
middleware when its node is slow, and nobody knows. An :class:`Inbox` takes every
delivered message into its own queue of the same depth and hands them to the node one per
executor turn, oldest first, reporting each frame pushed out through ``on_drop``; what the
transport loses shows in the stamps (``on_arrival``). In one process a
:class:`LocalPublisher` hands messages to the inboxes of its topic directly, and to its
:class:`Tap` s (a viewer's batches, outside the executor).
"""
from __future__ import annotations

import weakref
from collections import deque
from collections.abc import Callable

from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message

from bladevib_ros.nodes.common import SENSOR_QOS, take_delivered
from bladevib_ros.nodes.messages import cdr_stamp_ns, stamp_ns_of

MIDDLEWARE_DEPTH = 100  # frames arriving within one executor turn; the node's own queue bounds the backlog
# Images a node keeps when behind (its queue_depth), as a sensor-data queue: a burst of that many is
# taken whole; each one more adds a frame time of latency while the graph is slower than the camera.
FRAME_QUEUE_DEPTH = SENSOR_QOS.depth
HANDED_MEMORY = 200  # stamps of messages handed over in process, to ignore their DDS copies
# context -> resolved topic -> the inboxes subscribed to it in that context (neither kept alive by this)
_LOCAL: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _local_inboxes(context, topic: str) -> weakref.WeakSet:
    return _LOCAL.setdefault(context, {}).setdefault(topic, weakref.WeakSet())


class Inbox:
    """Subscribe ``topic`` (SENSOR_QOS) and call ``handle(msg)`` once per executor turn, oldest first.

    Messages are taken as soon as the executor turns to the node (``take_delivered``). The
    middleware queue itself (best effort as SENSOR_QOS, but ``MIDDLEWARE_DEPTH`` deep) only
    bridges one executor turn, so that a burst published while the node was busy (in one
    process the player publishes every frame that fell due in one timer callback) reaches it.
    An inbox ignores a DDS copy of a message it was handed (same stamp).
    """

    def __init__(self, node: Node, msg_type, topic: str, handle: Callable, on_drop: Callable[[object], None],
                 on_arrival: Callable[[object], None] | None = None, depth: int = SENSOR_QOS.depth):
        self._handle, self._on_drop, self._on_arrival = handle, on_drop, on_arrival
        self._queue: deque = deque()
        self.depth = depth
        qos = QoSProfile(history=SENSOR_QOS.history, depth=MIDDLEWARE_DEPTH, reliability=SENSOR_QOS.reliability,
                         durability=SENSOR_QOS.durability)
        self._sub = node.create_subscription(msg_type, topic, self._on_message, qos)
        self._next_turn = node.create_guard_condition(self._turn)  # one frame per turn: the other nodes run between
        self.msg_type = msg_type
        self._handed: deque[int] = deque(maxlen=HANDED_MEMORY)
        self._handling = False
        self.topic_name = self._sub.topic_name
        _local_inboxes(node.context, self.topic_name).add(self)

    def __len__(self) -> int:
        return len(self._queue)

    def _on_message(self, msg) -> None:
        self._take([msg])
        self._turn()

    def hand(self, msg) -> None:
        """A message from a :class:`LocalPublisher` of this process, queued as it is; handled at once
        if the node is idle (within the publisher's callback: one executor wait less per link)."""
        self._handed.append(stamp_ns_of(msg.header))
        self._take([msg], handed=True)
        if self._handling:
            self._next_turn.trigger()
        else:
            self._turn()

    def _take(self, msgs, handed: bool = False) -> None:
        delivered = [m for m in take_delivered(self._sub) if stamp_ns_of(m.header) not in self._handed]
        if not handed:
            msgs = [m for m in msgs if stamp_ns_of(m.header) not in self._handed]
        for msg in [*msgs, *delivered]:
            if self._on_arrival is not None:
                self._on_arrival(msg)
            self._queue.append(msg)
            if len(self._queue) > self.depth:
                self._on_drop(self._queue.popleft())

    def _turn(self) -> None:
        self._take([])
        if self._queue:
            self._handling = True
            try:
                self._handle(self._queue.popleft())
            finally:
                self._handling = False
        if self._queue:
            self._next_turn.trigger()

    def handle_all(self) -> None:
        """Hand every queued message to the node now (at shutdown, for a node that loses nothing)."""
        self._take([])
        while self._queue:
            self._handle(self._queue.popleft())

    def discard(self) -> int:
        """Empty the queue (at shutdown); the number of frames that were not handled."""
        n = len(self._queue)
        self._queue.clear()
        return n


class Tap:
    """The newest ``depth`` messages of ``topic``, taken in batches (:meth:`take`) by a node's own timer.

    Subscribed (SENSOR_QOS, serialised) on ``node``, a node in no executor: no callback, no
    wait-set entry. In one process the :class:`LocalPublisher` s of the topic hand it their
    messages by reference (no serialisation, and no DDS copy is published for it); a DDS copy
    of a handed message (same stamp) is dropped before it is deserialised, and so is every
    message but the newest when only that is wanted. Older messages beyond ``depth`` are
    dropped: a viewer wants the newest.
    """

    def __init__(self, node: Node, msg_type, topic: str, depth: int):
        qos = QoSProfile(history=SENSOR_QOS.history, depth=depth, reliability=SENSOR_QOS.reliability,
                         durability=SENSOR_QOS.durability)
        self._sub = node.create_subscription(msg_type, topic, lambda _: None, qos, raw=True)
        self.msg_type, self.topic_name = msg_type, self._sub.topic_name
        self._queue: deque = deque(maxlen=depth)
        self._handed: deque[int] = deque(maxlen=HANDED_MEMORY)
        _local_inboxes(node.context, self.topic_name).add(self)

    def hand(self, msg) -> None:
        self._handed.append(stamp_ns_of(msg.header))
        self._queue.append(msg)

    def take(self, newest_only: bool = False, serialised: bool = False) -> list:
        """What came since the last take (handed first, then delivered over DDS), oldest first within each;
        ``serialised``: those delivered over DDS as their CDR bytes (deserialised only if they are used)."""
        delivered = take_delivered(self._sub)
        if self._handed:  # only messages with a header are handed
            delivered = [raw for raw in delivered if cdr_stamp_ns(raw) not in self._handed]
        if newest_only:
            delivered = delivered[-1:]
        out = [*self._queue, *(raw if serialised else deserialize_message(raw, self.msg_type) for raw in delivered)]
        self._queue.clear()
        return out[-1:] if newest_only else out


class LocalPublisher:
    """A reliable publisher that hands each message to the :class:`Inbox` es of its topic in this process.

    Between nodes of one process a message then costs no serialisation, no copy
    and no middleware queue (rclpy has no intra-process transport of its own);
    it is published over DDS as well only while more subscriptions are matched
    than there are such inboxes and taps (a recorder, another process).

    No serialisation, no copy, no middleware queue: an idle node handles the message at once,
    so a frame passes the graph's links without an executor wait each; it is published over
    DDS only when subscriptions elsewhere are matched.
    """

    def __init__(self, node: Node, msg_type, topic: str, depth: int):
        self._pub = node.create_publisher(msg_type, topic, depth)
        self._msg_type, self._context = msg_type, node.context
        self.topic_name = self._pub.topic_name

    def publish(self, msg) -> None:
        local = [i for i in _LOCAL.get(self._context, {}).get(self.topic_name, ()) if i.msg_type is self._msg_type]
        for inbox in local:
            inbox.hand(msg)
        if self._pub.get_subscription_count() > len(local):
            self._pub.publish(msg)

    def get_subscription_count(self) -> int:
        return self._pub.get_subscription_count()

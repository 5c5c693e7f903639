"""A frame subscription that cannot lose frames silently when its node falls behind.

A sensor-data subscription keeps the last 5 messages (KEEP_LAST, depth 5):
when a node is slower than its input, older frames are overwritten inside the
middleware and nobody knows. An :class:`Inbox` takes every delivered message as
soon as the executor turns to the node (``take_delivered``), into its own queue
of the same depth, and hands them to the node one per executor turn, oldest
first, as the middleware queue would; a frame pushed out of that queue is
reported through ``on_drop``. The middleware queue itself (best effort as
SENSOR_QOS, but ``MIDDLEWARE_DEPTH`` deep) only bridges one executor turn, so
that a burst published while the node was busy (in one process the player
publishes every frame that fell due in one timer callback) reaches it. What
the transport loses can only be seen in the stamps (``on_arrival``).
"""
from __future__ import annotations

from collections import deque
from collections.abc import Callable

from rclpy.node import Node
from rclpy.qos import QoSProfile

from bladevib_ros.nodes.common import SENSOR_QOS, take_delivered

MIDDLEWARE_DEPTH = 100  # frames arriving within one executor turn; the node's own queue bounds the backlog


class Inbox:
    """Subscribe ``topic`` (SENSOR_QOS) and call ``handle(msg)`` once per executor turn, oldest first."""

    def __init__(self, node: Node, msg_type, topic: str, handle: Callable, on_drop: Callable[[object], None],
                 on_arrival: Callable[[object], None] | None = None, depth: int = SENSOR_QOS.depth):
        self._handle, self._on_drop, self._on_arrival = handle, on_drop, on_arrival
        self._queue: deque = deque()
        self.depth = depth
        qos = QoSProfile(history=SENSOR_QOS.history, depth=MIDDLEWARE_DEPTH, reliability=SENSOR_QOS.reliability,
                         durability=SENSOR_QOS.durability)
        self._sub = node.create_subscription(msg_type, topic, self._on_message, qos)
        self._next_turn = node.create_guard_condition(self._turn)  # one frame per turn: the other nodes run between

    def __len__(self) -> int:
        return len(self._queue)

    def _on_message(self, msg) -> None:
        self._take([msg])
        self._turn()

    def _take(self, msgs) -> None:
        for msg in [*msgs, *take_delivered(self._sub)]:
            if self._on_arrival is not None:
                self._on_arrival(msg)
            self._queue.append(msg)
            if len(self._queue) > self.depth:
                self._on_drop(self._queue.popleft())

    def _turn(self) -> None:
        self._take([])
        if self._queue:
            self._handle(self._queue.popleft())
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

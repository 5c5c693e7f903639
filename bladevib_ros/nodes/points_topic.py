"""``/bladevib/points``: monitoring points changed at run time (the console's clicks).

One ``std_msgs/String`` per change, the whole points.yaml text (interfaces §9) plus
``from_stamp_ns``: the change applies from the first image stamped at or after it.
Published reliable and transient local; the nodes subscribe reliable and *volatile* (which
also matches the bag player's replay). Only the tracker reads ``/bladevib/points``: it takes
a change at the first image stamped ``>= from_stamp_ns`` that it tracks, or at its next image
when the change reached it after that one (the click came late), and publishes the change as
it took it, ``from_stamp_ns`` that image's stamp, on ``/bladevib/points_applied`` before that
image's tracks. Every other node follows ``/bladevib/points_applied``, so all switch at the
tracker's image, and a recorded bag says which image that was (``bladevib analyze`` reads it);
the tracker resumes the points it had (:mod:`bladevib_ros.core.points_change`).
"""
from __future__ import annotations

from dataclasses import replace

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from bladevib_ros.io.points import APPLIED_TOPIC, POINTS_TOPIC, PointsChange, change_text, parse_change
from bladevib_ros.core.types import PointsConfig
from bladevib_ros.errors import InputError
from bladevib_ros.nodes.common import take_delivered

__all__ = ["APPLIED_TOPIC", "TOPIC", "PointsChange", "PointsUpdates", "change_text", "make_publisher", "parse_change"]

TOPIC = POINTS_TOPIC
PUBLISHER_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
SUBSCRIBER_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


class PointsUpdates:
    """The changes a node has received, handed out by the stamp of the messages it processes.

    ``topic``: :data:`APPLIED_TOPIC` (the tracker's decisions; every node but the tracker) or :data:`TOPIC`.
    ``take(stamp_ns)`` returns the points of the newest change due at ``stamp_ns`` (older due
    ones are superseded) or None, ``take_change`` the change itself (with the ids it moved, of
    every due one); a change that arrives when the node has already passed its
    ``from_stamp_ns`` is applied at the next message and counted in ``late`` (on
    :data:`APPLIED_TOPIC` that is a fault: the node then switches later than the tracker did). Bad
    messages go to ``on_error``. :meth:`poll` takes what was delivered and its callback has not seen
    yet: before a message whose stamp may be due, so that a change published before it is taken.
    """

    def __init__(self, node: Node, on_error, topic: str = APPLIED_TOPIC):
        self._pending: list[PointsChange] = []
        self._last_stamp_ns: int | None = None
        self._on_error = on_error
        self.late = 0
        self._sub = node.create_subscription(String, topic, self._on_message, SUBSCRIBER_QOS)

    def _on_message(self, msg: String) -> None:
        try:
            change = parse_change(msg.data)
        except InputError as exc:
            self._on_error(str(exc))
            return
        if self._last_stamp_ns is not None and change.from_stamp_ns <= self._last_stamp_ns:
            self.late += 1
            change = replace(change, from_stamp_ns=self._last_stamp_ns + 1)
        self._pending.append(change)
        self._pending.sort(key=lambda c: c.from_stamp_ns)

    def poll(self) -> None:
        for msg in take_delivered(self._sub):
            self._on_message(msg)

    def take_change(self, stamp_ns: int) -> PointsChange | None:
        self._last_stamp_ns = stamp_ns if self._last_stamp_ns is None else max(self._last_stamp_ns, stamp_ns)
        due = [c for c in self._pending if c.from_stamp_ns <= stamp_ns]
        self._pending = [c for c in self._pending if c.from_stamp_ns > stamp_ns]
        if not due:
            return None
        moved = tuple(dict.fromkeys(m for c in due for m in c.moved if m in due[-1].points.ids))
        return replace(due[-1], moved=moved)

    def take(self, stamp_ns: int) -> PointsConfig | None:
        change = self.take_change(stamp_ns)
        return None if change is None else change.points


def make_publisher(node: Node, topic: str = TOPIC):
    return node.create_publisher(String, topic, PUBLISHER_QOS)

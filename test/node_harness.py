"""One node under test and a peer node that talks to it, on one executor in a private context."""
from __future__ import annotations

import time


class NodeHarness:
    """Subclasses create ``self.node`` first, then call this and add publishers/subscriptions on ``self.peer``."""

    def __init__(self, context, node, spin_step_s: float = 0.05):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.node = node
        self.status = None  # the node's latest DiagnosticStatus
        self.peer = Node("peer", context=context, namespace="drone1")
        self.peer.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(node)
        self.executor.add_node(self.peer)
        self._spin_step_s = spin_step_s

    def _on_diag(self, msg):
        for s in msg.status:
            if s.name == self.node.get_name():
                self.status = s

    def spin_until(self, predicate, timeout_s: float = 20.0):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=self._spin_step_s)
        raise AssertionError("timed out")

    def values(self) -> dict:
        return {kv.key: kv.value for kv in self.status.values} if self.status else {}

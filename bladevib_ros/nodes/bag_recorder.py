"""``bag_recorder``: record topics into a bag directory (mcap by default) with rosbags.

Messages are taken as raw CDR bytes (no deserialisation) and written with
their receive time, as ``ros2 bag record`` does; header stamps travel inside
the messages untouched. The bag is closed (mcap summary and footer,
``metadata.yaml``) on shutdown, SIGINT or SIGTERM, so both rosbags and the
official ``mcap`` reader decode it. A write error (disk full, say) is
reported on /diagnostics; the bag is closed with everything written so far
and later messages are counted as dropped.

Like rosbag2 the recorder subscribes to a topic only once it has a publisher,
and matches that publisher's reliability: reliable publishers get a reliable
subscription (nothing dropped), best-effort ones a best-effort subscription.
"""
from __future__ import annotations

import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy

from bladevib_ros.errors import InputError
from bladevib_ros.io.bag import TYPESTORE, open_writer
from bladevib_ros.nodes.bag_player import message_class
from bladevib_ros.nodes.common import Diagnostics, declare, run_node
from bladevib_ros.paths import cache_dir

EXCLUDED_BY_DEFAULT = ("/rosout",)
STORAGES = ("mcap", "sqlite3")


class RecorderError(InputError):
    """The recorder cannot start (bad output directory or storage)."""


def default_output() -> Path:
    return cache_dir() / "recordings" / datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")


class BagRecorder(Node):
    """Subscribes (raw) to the chosen topics and writes every message into a bag."""

    def __init__(self, **kwargs):
        super().__init__("bag_recorder", **kwargs)
        output = declare(self, "output", "", "bag directory to create ('' = .cache/recordings/<UTC time>); must not exist")
        self.topics = declare(self, "topics", Parameter.Type.STRING_ARRAY,
                              "topics to record (unset = all except /rosout)") or []
        self.storage = declare(self, "storage", "mcap", f"storage plugin: {' or '.join(STORAGES)}")
        self.queue_depth = declare(self, "queue_depth", 100, "subscription queue depth per topic", min_value=1, max_value=100000)
        self.discovery_period_s = declare(self, "discovery_period_s", 0.2, "how often to look for new topics and publishers",
                                          min_value=0.01, max_value=60.0)
        self.diag = Diagnostics(self)
        if self.storage not in STORAGES:
            raise RecorderError(f"storage must be one of {', '.join(STORAGES)}, not {self.storage!r}")
        self.output = Path(output) if output else default_output()
        if self.output.exists():
            raise RecorderError(f"output {self.output} already exists; give a new bag directory")
        try:
            self.output.parent.mkdir(parents=True, exist_ok=True)
            self._writer = open_writer(self.output, self.storage)
        except OSError as exc:
            raise RecorderError(f"cannot create bag {self.output}: {exc}") from None
        self._bag_connections = {}  # topic -> rosbags Connection
        self._recorded = {}
        self.diag.set("output", str(self.output))
        self.diag.state("OK", "recording")
        self._discover()
        self._timer = self.create_timer(self.discovery_period_s, self._discover)

    def _wanted(self, topic: str) -> bool:
        return topic in self.topics if self.topics else topic not in EXCLUDED_BY_DEFAULT

    def _discover(self) -> None:
        """Subscribe to every wanted topic that has appeared with a publisher since the last look."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded or not self._wanted(topic):
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            msgtype = types[0]
            if msgtype not in TYPESTORE.fielddefs:
                self.diag.problem("WARN", f"not recording {topic}: type {msgtype} unknown to rosbags' Jazzy typestore", "skipped_topics")
                self._recorded[topic] = None
                continue
            best_effort = any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for p in publishers)
            qos = QoSProfile(depth=self.queue_depth,
                             reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE)
            self._bag_connections[topic] = self._writer.add_connection(topic, msgtype, typestore=TYPESTORE)
            self._recorded[topic] = self.create_subscription(
                message_class(msgtype), topic, lambda raw, t=topic: self._on_message(t, raw), qos, raw=True)
            self.diag.set("topics", len(self._bag_connections))
            self.get_logger().info(f"recording {topic} ({msgtype}, {'best effort' if best_effort else 'reliable'})")

    def _on_message(self, topic: str, raw: bytes) -> None:
        if self._writer is None:  # closed after a write error, or shutting down
            self.diag.count("dropped")
            return
        try:
            self._writer.write(self._bag_connections[topic], time.time_ns(), raw)
        except OSError as exc:
            self.diag.problem("ERROR", f"write to {self.output} failed ({exc}); bag closed with the "
                              f"{self.diag.counters.get('messages', 0)} messages written so far", "write_errors")
            self.diag.count("dropped")
            self.close()
            return
        self.diag.count("messages")

    def close(self) -> None:
        """Finish the bag (idempotent): summary, footer and metadata.yaml."""
        writer, self._writer = getattr(self, "_writer", None), None
        if writer is None:
            return
        try:
            writer.close()
        except OSError as exc:
            self.diag.problem("ERROR", f"closing {self.output} failed: {exc}", "write_errors")
            return
        self.get_logger().info(f"closed {self.output}: {self.diag.counters.get('messages', 0)} messages")


def main(args=None) -> int:
    try:
        return run_node(BagRecorder, args)
    except InputError as exc:
        print(f"bag_recorder: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

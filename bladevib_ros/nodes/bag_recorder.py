"""``bag_recorder``: record topics into a bag directory (mcap by default) with rosbags.

Messages are taken as raw CDR bytes and written with their receive time, as ``ros2 bag
record`` does; header stamps travel inside the messages. The bag is closed (mcap summary
and footer, ``metadata.yaml``) on shutdown, SIGINT or SIGTERM; after a write error
(reported on /diagnostics) it is finished from what is on disk (:func:`salvage_mcap`) and
later messages are counted as dropped. Like rosbag2 the recorder subscribes to a topic
once it has a publisher, matching that publisher's reliability (:class:`BagRecorder`).
"""
from __future__ import annotations

import struct
import sys
import time
from collections import defaultdict
from datetime import datetime, timezone
from io import BytesIO
from pathlib import Path

from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.rosbag2.storage_mcap import PendingChunk

from bladevib_ros.errors import InputError
from bladevib_ros.io.bag import TYPESTORE, open_writer
from bladevib_ros.nodes.common import Diagnostics, LeanNode, declare
from bladevib_ros.nodes.entry import node_main
from bladevib_ros.nodes.messages import message_class
from bladevib_ros.paths import cache_dir

EXCLUDED_BY_DEFAULT = ("/rosout",)
STORAGES = ("mcap", "sqlite3")


class RecorderError(InputError):
    """The recorder cannot start (bad output directory or storage)."""


def default_output() -> Path:
    return cache_dir() / "recordings" / datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")


class BagRecorder(LeanNode):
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
            self._after_write_error(exc)
            return
        self.diag.count("messages")

    def _after_write_error(self, exc: OSError) -> None:
        """Finish the bag with what is complete on disk; the rest (and everything later) is dropped."""
        writer, self._writer = self._writer, None
        written = self.diag.counters.get("messages", 0) + 1  # + the message that failed
        try:
            kept = salvage_mcap(writer) if self.storage == "mcap" else close_counted(writer)
        except OSError as exc2:
            kept, detail = 0, f"; closing failed too ({exc2}): the bag is not readable"
        else:
            detail = f"; bag closed with the {kept} messages complete on disk"
        self.diag.counters["messages"] = kept
        self.diag.count("dropped", written - kept)
        self.diag.problem("ERROR", f"write to {self.output} failed ({exc}){detail}", "write_errors")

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


def close_counted(writer) -> int:
    """Close a rosbags Writer (sqlite3 commits what it has); the number of messages in the bag."""
    writer.close()
    return sum(writer.counts.values())


def _chunk_extent(info: bytes) -> tuple[int, int, int, list[tuple[int, int]]]:
    """(start_ns, end_ns, end offset of the chunk and its message indexes, [(channel, index offset)])
    from a ChunkIndex record body (mcap spec: op 0x08)."""
    t0, t1, start, length, offsets_len = struct.unpack_from("<QQQQI", info, 0)
    offsets = [struct.unpack_from("<HQ", info, 36 + k) for k in range(0, offsets_len, 10)]
    (index_len,) = struct.unpack_from("<Q", info, 36 + offsets_len)
    return t0, t1, start + length + index_len, offsets


def salvage_mcap(writer) -> int:
    """Finish an mcap bag after a failed write (disk full, say): the number of messages kept.

    Writes reach the file in order, so it holds a prefix of the stream: the chunks
    complete in it are kept and a partial one is cut off, which also frees room
    for the summary. The chunk that was being written is still in memory and is
    written again; if it does not fit either it is left out. The writer then closes
    as usual: summary and footer from the kept chunks' indexes (mcap spec, "Summary
    section") and metadata.yaml with their message counts.
    """
    _close_unflushed(writer.storage.bio)
    try:
        return _close_from_complete_chunks(writer, keep_pending=True)
    except OSError:
        _close_unflushed(writer.storage.bio)
        return _close_from_complete_chunks(writer, keep_pending=False)


def _close_unflushed(bio) -> None:
    try:
        bio.close()  # its buffer cannot be flushed; the file descriptor is closed anyway
    except OSError:
        pass


def _close_from_complete_chunks(writer, keep_pending: bool) -> int:
    storage = writer.storage
    size = storage.path.stat().st_size
    counts = dict.fromkeys(storage.channel_stats, 0)
    kept, first_ns, last_ns = [], 2**63 - 1, 0
    with storage.path.open("r+b") as f:
        magic_and_header = f.read(17)
        end = 17 + struct.unpack_from("<Q", magic_and_header, 9)[0]  # magic (8), op (1), length (8), Header
        for info in storage.chunks:
            t0, t1, chunk_end, offsets = _chunk_extent(info.getvalue())
            if chunk_end > size:
                break
            for channel, offset in offsets:  # MessageIndex: op, length, channel u16, records length u32
                f.seek(offset + 11)
                counts[channel] += struct.unpack("<I", f.read(4))[0] // 16
            kept.append(info)
            end, first_ns, last_ns = chunk_end, min(first_ns, t0), max(last_ns, t1)
        f.truncate(end)
    pending = storage.chunk
    if keep_pending and pending.msgs:
        for channel, msgs in pending.msgs.items():
            counts[channel] += len(msgs)
        first_ns, last_ns = min(first_ns, pending.message_start_time), max(last_ns, pending.message_end_time)
    else:
        storage.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
    storage.bio = storage.path.open("r+b")
    storage.bio.seek(end)
    storage.chunks = kept
    storage.channel_stats = counts
    storage.message_start_time, storage.message_end_time = first_ns, last_ns
    writer.counts = dict(counts)
    writer.min_timestamp, writer.max_timestamp = first_ns, last_ns
    writer.close()
    return sum(counts.values())


def main(args=None) -> int:
    return node_main("bag_recorder", BagRecorder, args)


if __name__ == "__main__":
    sys.exit(main())

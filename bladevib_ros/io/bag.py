"""Reading and writing bag directories (shared interfaces §1) with rosbags.

One reader for everybody: the bag player node, ``bladevib track/analyze``,
the simulator's self-checks and the tests. Image timing always comes from the
header stamps, never from the bag's receive times.
"""
from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from bladevib_ros.errors import InputError
from bladevib_ros.io.images import ImageDecodeError, message_to_mono8

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

IMAGE_TOPIC = "/camera/image_raw"
COMPRESSED_TOPIC = "/camera/image_raw/compressed"
CAMERA_INFO_TOPIC = "/camera/camera_info"
IMAGE_TYPES = {IMAGE_TOPIC: "sensor_msgs/msg/Image", COMPRESSED_TOPIC: "sensor_msgs/msg/CompressedImage"}


class BagError(InputError):
    """A bag directory that cannot be read as an inspection session."""


def stamp_to_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


@dataclass
class Frame:
    """One decoded camera frame from a bag."""

    index: int  # position among the bag's image messages
    stamp_ns: int  # header stamp (capture time)
    mono8: np.ndarray


@dataclass
class FrameStats:
    """What happened to the image messages while iterating."""

    decoded: int = 0
    undecodable: int = 0
    errors: list[str] = field(default_factory=list)  # first few messages, for reports


def _open_reader(path: Path):
    """rosbags' AnyReader; for a ROS 2 bag it cannot open, the plain rosbag2 Reader.

    AnyReader registers every connection's type definition and checks its hash:
    a service-event type (``pkg/srv/X_Event``, in Jazzy bags recorded with ``-a``)
    is filed under another name and fails with a KeyError. The rosbag2 Reader
    does not parse definitions; messages are decoded with the Jazzy ``TYPESTORE``.
    """
    try:
        reader = AnyReader([path], default_typestore=TYPESTORE)
        reader.open()
        return reader
    except KeyError:
        reader = Reader(path)
        reader.open()
        return reader


class SessionBag:
    """A bag directory opened for reading; use as a context manager.

    Connections whose message type the Jazzy typestore does not know (e.g.
    service-event topics, which break rosbags and mcap_ros2) are skipped and
    listed in ``skipped_topics`` rather than failing the whole bag.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_dir():
            raise BagError(f"bag directory not found: {self.path}")
        if not (self.path / "metadata.yaml").is_file():
            raise BagError(f"{self.path} is not a ROS 2 bag directory (no metadata.yaml)")
        try:
            self._reader = _open_reader(self.path)
        except Exception as exc:  # rosbags raises several unrelated types for corrupt input
            raise BagError(f"cannot open bag {self.path}: {exc}".splitlines()[0]) from None
        known = set(TYPESTORE.fielddefs)
        self.connections = [c for c in self._reader.connections if c.msgtype in known]
        self.skipped_topics = sorted({c.topic for c in self._reader.connections if c.msgtype not in known})
        self.topics = {c.topic: c.msgtype for c in self.connections}
        self.image_topic = next((t for t in (IMAGE_TOPIC, COMPRESSED_TOPIC) if self.topics.get(t) == IMAGE_TYPES[t]), None)
        self.frame_stats = FrameStats()

    def __enter__(self) -> SessionBag:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._reader.close()

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, bytes, object]]:
        """(topic, receive_time_ns, raw CDR bytes, connection) in bag order."""
        wanted = set(topics) if topics is not None else None
        conns = [c for c in self.connections if wanted is None or c.topic in wanted]
        if not conns:  # rosbags reads every connection when given none
            return
        try:
            for conn, t_ns, raw in self._reader.messages(connections=conns):
                yield conn.topic, t_ns, raw, conn
        except Exception as exc:
            raise BagError(f"bag {self.path} is corrupt or truncated: {exc}".splitlines()[0]) from None

    def deserialize(self, raw: bytes, msgtype: str):
        return TYPESTORE.deserialize_cdr(raw, msgtype)

    def camera_info(self):
        """The first CameraInfo message, or None if the bag has none."""
        if self.topics.get(CAMERA_INFO_TOPIC) != "sensor_msgs/msg/CameraInfo":
            return None
        for _, _, raw, conn in self.messages([CAMERA_INFO_TOPIC]):
            return self.deserialize(raw, conn.msgtype)
        return None

    def frames(self) -> Iterator[Frame]:
        """Decoded mono8 frames; undecodable ones are counted in ``frame_stats`` and skipped."""
        if self.image_topic is None:
            raise BagError(f"bag {self.path} has no {IMAGE_TOPIC} or {COMPRESSED_TOPIC} topic")
        for index, (_, _, raw, conn) in enumerate(self.messages([self.image_topic])):
            try:
                msg = self.deserialize(raw, conn.msgtype)
                mono = message_to_mono8(msg)
            except ImageDecodeError as exc:
                self._count_error(index, str(exc))
                continue
            except Exception as exc:  # a CDR payload that does not deserialise
                self._count_error(index, f"undeserialisable message: {exc}")
                continue
            self.frame_stats.decoded += 1
            yield Frame(index, stamp_to_ns(msg.header.stamp), mono)

    def _count_error(self, index: int, text: str) -> None:
        self.frame_stats.undecodable += 1
        if len(self.frame_stats.errors) < 20:
            self.frame_stats.errors.append(f"frame {index}: {text}")


def open_writer(path: str | Path, storage: str = "mcap") -> Writer:
    """A rosbags Writer for a new bag directory (Jazzy metadata version 9)."""
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    writer = Writer(Path(path), version=9, storage_plugin=plugin)
    writer.open()
    return writer

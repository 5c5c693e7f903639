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
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from bladevib_ros.errors import InputError
from bladevib_ros.io.images import ImageDecodeError, message_to_mono8, stamp_to_ns

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

IMAGE_TOPIC = "/camera/image_raw"
COMPRESSED_TOPIC = "/camera/image_raw/compressed"
CAMERA_INFO_TOPIC = "/camera/camera_info"
IMAGE_TYPES = {IMAGE_TOPIC: "sensor_msgs/msg/Image", COMPRESSED_TOPIC: "sensor_msgs/msg/CompressedImage"}
IMAGE_MSGTYPES = frozenset(IMAGE_TYPES.values())
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
DEFAULT_CAMERA = "/camera"  # the namespace of interfaces §1: chosen among several cameras
MCAP_RECOVER_HINT = "if the recorder stopped mid-write, `mcap recover FILE.mcap -o fixed.mcap` may rescue it"


class BagError(InputError):
    """A bag directory that cannot be read as an inspection session."""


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


def _tolerate_unknown_schema_encodings() -> None:
    """Let rosbags' readers open a type definition whose encoding they do not know.

    rosbag2 writes a type it has no ``.msg``/``.idl`` for (Jazzy's service
    events ``pkg/srv/X_Event``) with the definition encoding ``unknown``;
    rosbags looks the encoding up in a dict and fails the whole bag with a
    KeyError, in MCAP and sqlite3 storage alike. We never read those
    definitions (messages are decoded with the Jazzy ``TYPESTORE``), so such a
    definition is taken as an empty one: in MCAP by wrapping the schema
    lookup, in sqlite3 by a temporary view over ``message_definitions`` on
    the read-only connection (the bag file is not touched).
    """
    from rosbags.interfaces import MessageDefinition, MessageDefinitionFormat
    from rosbags.rosbag2 import storage_mcap, storage_sqlite3

    original = storage_mcap.get_msgdef
    if getattr(original, "tolerant", False):
        return

    def get_msgdef(schema):
        if schema is not None and schema.encoding not in ("ros2msg", "ros2idl", "omgidl", ""):
            return MessageDefinition(MessageDefinitionFormat.NONE, "")
        return original(schema)

    get_msgdef.tolerant = True
    storage_mcap.get_msgdef = get_msgdef
    storage_sqlite3.apsw = _TolerantApsw(storage_sqlite3.apsw)


class _TolerantApsw:
    """apsw as rosbags' sqlite3 reader uses it, with unknown definition encodings read as empty definitions."""

    KNOWN = "('ros2msg', 'ros2idl')"

    def __init__(self, apsw):
        self._apsw = apsw

    def __getattr__(self, name):
        return getattr(self._apsw, name)

    def Connection(self, *args, **kwargs):  # noqa: N802 - apsw's name
        conn = self._apsw.Connection(*args, **kwargs)
        (has_table,), = conn.execute("SELECT count(*) FROM sqlite_master WHERE type = 'table' "
                                     "AND name = 'message_definitions'").fetchall()
        if has_table:
            conn.execute(f"CREATE TEMP VIEW message_definitions AS SELECT id, topic_type, "
                         f"CASE WHEN encoding IN {self.KNOWN} THEN encoding ELSE 'ros2msg' END AS encoding, "
                         f"CASE WHEN encoding IN {self.KNOWN} THEN encoded_message_definition ELSE '' END "
                         f"AS encoded_message_definition, type_description_hash FROM main.message_definitions")
        return conn


_tolerate_unknown_schema_encodings()


def _open_error(path: Path, exc: Exception) -> str:
    text = f"cannot open bag {path}: {exc}".splitlines()[0]
    if any(p.suffix == ".mcap" for p in path.iterdir()) and any(
            w in str(exc).lower() for w in ("magic", "footer", "summary", "truncat", "unexpected", "invalid")):
        text += f" ({MCAP_RECOVER_HINT})"
    return text


def _camera_namespace(topic: str) -> str:
    """``/cam/image_raw/compressed`` -> ``/cam`` (image_transport's layout: ``<ns>/<image>[/<transport>]``)."""
    parts = topic.rstrip("/").split("/")
    if len(parts) > 2 and parts[-1] in ("compressed", "compressedDepth", "theora", "zstd"):
        parts = parts[:-1]
    return "/".join(parts[:-1]) or "/"


def camera_info_of(image_topic: str) -> str:
    """The CameraInfo topic beside an image topic: ``/cam/image_raw[/compressed]`` -> ``/cam/camera_info``."""
    return f"{_camera_namespace(image_topic).rstrip('/')}/camera_info"


def _image_preference(topic: str) -> tuple[int, str]:
    """Within one camera: the raw image first (lossless), then its compressed transport, then the rest."""
    name = topic[len(_camera_namespace(topic)):].strip("/")
    return ({"image_raw": 0, "image_raw/compressed": 1}.get(name, 2), topic)


@dataclass
class TopicUse:
    """Which topics of a bag a run used and which it ignored, with their message counts."""

    used: dict[str, int] = field(default_factory=dict)
    ignored: dict[str, int] = field(default_factory=dict)
    unknown_types: list[str] = field(default_factory=list)  # ignored topics of a type the Jazzy typestore lacks


def check_bag_dir(path: str | Path) -> Path:
    """``path`` if it is a bag directory at first sight (a folder with metadata.yaml), else a BagError."""
    path = Path(path)
    if not path.is_dir():
        raise BagError(f"bag directory not found: {path}")
    if not (path / "metadata.yaml").is_file():
        raise BagError(f"{path} is not a ROS 2 bag directory (no metadata.yaml)")
    return path


class SessionBag:
    """A bag directory opened for reading; use as a context manager.

    Only the connections that are read are ever decoded: the bag is opened with
    rosbags' rosbag2 ``Reader``, which does not parse the recorded type
    definitions (``AnyReader`` parses them all and fails on Jazzy's service
    events), and messages are decoded with the Jazzy ``TYPESTORE``. Connections
    of a type the typestore does not know are listed in ``skipped_topics``.

    ``image_topic`` / ``camera_info_topic`` choose the camera; by default the
    one camera of the bag, or the ``/camera`` of interfaces §1 among several
    (:attr:`image_topic` raises a BagError naming the candidates otherwise).
    """

    def __init__(self, path: str | Path, image_topic: str | None = None, camera_info_topic: str | None = None):
        self.path = check_bag_dir(path)
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except Exception as exc:  # rosbags raises several unrelated types for corrupt input
            raise BagError(_open_error(self.path, exc)) from None
        known = set(TYPESTORE.fielddefs)
        self.connections = [c for c in self._reader.connections if c.msgtype in known]
        self.skipped_topics = sorted({c.topic for c in self._reader.connections if c.msgtype not in known})
        self.topics = {c.topic: c.msgtype for c in self.connections}
        self.message_counts = {c.topic: 0 for c in self._reader.connections}
        for c in self._reader.connections:
            self.message_counts[c.topic] += int(c.msgcount or 0)
        self._requested = (image_topic, camera_info_topic)
        self._camera: tuple[str | None, str | None] | None = None
        self.frame_stats = FrameStats()

    # ---- the camera ----
    @property
    def image_topics(self) -> list[str]:
        return sorted(t for t, m in self.topics.items() if m in IMAGE_MSGTYPES)

    @property
    def image_topic(self) -> str | None:
        """The image topic read (None if the bag has none); BagError if the choice is ambiguous."""
        return self._choose_camera()[0]

    @property
    def camera_info_topic(self) -> str | None:
        return self._choose_camera()[1]

    def _choose_camera(self) -> tuple[str | None, str | None]:
        if self._camera is None:
            self._camera = self._resolve_camera(*self._requested)
        return self._camera

    def _resolve_camera(self, image: str | None, info: str | None) -> tuple[str | None, str | None]:
        infos = sorted(t for t, m in self.topics.items() if m == CAMERA_INFO_TYPE)
        if info is not None and info not in infos:
            raise BagError(f"bag {self.path} has no CameraInfo topic {info}; it has: {', '.join(infos) or 'none'}")
        if image is not None and image not in self.image_topics:
            raise BagError(f"bag {self.path} has no image topic {image}; it has: {', '.join(self.image_topics) or 'none'}")
        if image is None and self.image_topics:
            image = self._default_image(infos, info)
        if info is None and image is not None:
            single = infos[0] if len(infos) == 1 and len(self._cameras()) == 1 else None
            info = camera_info_of(image) if camera_info_of(image) in infos else single
        return image, info

    def _cameras(self) -> dict[str, list[str]]:
        """Image topics by camera namespace."""
        cameras: dict[str, list[str]] = {}
        for t in self.image_topics:
            cameras.setdefault(_camera_namespace(t), []).append(t)
        return cameras

    def _default_image(self, infos: list[str], info: str | None) -> str:
        """The image topic of the camera of ``info``, of the bag's one camera, of ``/camera`` among
        several, or of the one camera that has a camera_info; else a BagError naming the candidates."""
        cameras = self._cameras()
        if info is not None:
            cameras = {ns: ts for ns, ts in cameras.items() if ns == _camera_namespace(info)} or cameras
        if len(cameras) > 1 and DEFAULT_CAMERA in cameras:
            cameras = {DEFAULT_CAMERA: cameras[DEFAULT_CAMERA]}
        if len(cameras) > 1:
            with_info = {ns: ts for ns, ts in cameras.items() if camera_info_of(ts[0]) in infos}
            cameras = with_info if len(with_info) == 1 else cameras
        if len(cameras) > 1:
            raise BagError(f"bag {self.path} has several cameras: choose one with --image-topic "
                           f"({', '.join(self.image_topics)}) and --camera-info-topic ({', '.join(infos) or 'none'})")
        (topics,) = cameras.values()
        return min(topics, key=_image_preference)

    def topic_use(self, used: Iterable[str]) -> TopicUse:
        """:class:`TopicUse` of a run that read ``used`` (topics not in the bag are left out)."""
        used = set(used)
        return TopicUse({t: n for t, n in sorted(self.message_counts.items()) if t in used},
                        {t: n for t, n in sorted(self.message_counts.items()) if t not in used},
                        [t for t in self.skipped_topics if t not in used])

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
            hint = f" ({MCAP_RECOVER_HINT})" if any(p.suffix == ".mcap" for p in self.path.iterdir()) else ""
            raise BagError(f"bag {self.path} is corrupt or truncated: {exc}".splitlines()[0] + hint) from None

    def deserialize(self, raw: bytes, msgtype: str):
        return TYPESTORE.deserialize_cdr(raw, msgtype)

    def camera_info(self):
        """The first message of the chosen CameraInfo topic, or None if there is none."""
        if self.camera_info_topic is None:
            return None
        for _, _, raw, conn in self.messages([self.camera_info_topic]):
            return self.deserialize(raw, conn.msgtype)
        return None

    def require_image_topic(self) -> str:
        if self.image_topic is None:
            raise BagError(f"bag {self.path} has no image topic (sensor_msgs Image or CompressedImage); "
                           f"topics: {', '.join(sorted(self.message_counts)) or 'none'}")
        return self.image_topic

    def frames(self) -> Iterator[Frame]:
        """Decoded mono8 frames; undecodable ones are counted in ``frame_stats`` and skipped."""
        self.require_image_topic()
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

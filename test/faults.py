"""Fault injection for the reliability suite: broken inputs, and a live pipeline to inject them into.

Faulty inputs are built from good ones with a known defect (a JPEG cut in the
middle, a bag whose storage file is gone, a service-event topic), so each test
knows exactly what the node received. :class:`Pipeline` starts the real nodes
(undistort, tracker, drift_compensator, ...) in a private rclpy context and
plays the part of the camera driver and the autopilot: every message is
published over DDS, lockstep (one frame, then wait for its output), so a
missing output is a fault, never a lost message.
"""
from __future__ import annotations

import csv
import shutil
import sqlite3
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bladevib_ros.io.bag import CAMERA_INFO_TOPIC, COMPRESSED_TOPIC, TYPESTORE, SessionBag, open_writer

SESSION = dict(scene="ideal", duration_s=4, width=640, height=360)  # 240 frames at 60 fps, 5 blade + 2 fixed points
SESSION_LONG = dict(scene="ideal", duration_s=9, width=640, height=360)  # for the 5 s fixed-point outage


def session(long: bool = False) -> Path:
    """A small simulated session with exact track truth (cached by the simulator)."""
    from bladevib_ros.sim import ensure_session

    spec = dict(SESSION_LONG if long else SESSION)
    return Path(ensure_session(spec.pop("scene"), **spec))


# ---- broken inputs ------------------------------------------------------------------------
def corrupt_jpeg(data: bytes) -> bytes:
    """The JPEG with its entropy-coded data cut in half and the end-of-image marker kept off."""
    return bytes(data[: len(data) // 2])


def garbage_jpeg(data: bytes) -> bytes:
    """A JPEG header followed by noise: decoders either fail or return garbage, never crash."""
    rng = np.random.default_rng(5)
    return bytes(data[:20]) + rng.integers(0, 256, max(len(data) - 20, 64), dtype=np.uint8).tobytes()


def truncate_file(path: Path, fraction: float) -> None:
    """Cut a storage file (an mcap whose recorder died mid-write)."""
    size = path.stat().st_size
    with open(path, "r+b") as f:
        f.truncate(int(size * fraction))


def storage_files(bag: Path) -> list[Path]:
    return sorted(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))


def copy_bag(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def tiny_bag(path: Path, n_frames: int = 20, storage: str = "mcap", service_events: bool = False,
             unknown_type: bool = False, empty: bool = False, src: Path | None = None) -> Path:
    """A bag of the first ``n_frames`` compressed images + camera_info of ``src`` (default: the session).

    ``service_events`` adds a ``/bag_recorder/get_parameters/_service_event`` connection of type
    ``rcl_interfaces/srv/GetParameters_Event`` (what Jazzy's ``ros2 bag record -a`` writes; not in
    rosbags' typestore); ``unknown_type`` a topic of a custom type; ``empty`` writes the
    connections and no message.
    """
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    src = src or session()
    writer = open_writer(path, storage)
    conns = {}
    with SessionBag(src) as bag:
        for topic in (COMPRESSED_TOPIC, CAMERA_INFO_TOPIC):
            conns[topic] = writer.add_connection(topic, bag.topics[topic], typestore=TYPESTORE)
        extra = []
        if service_events:
            extra.append(("/bag_recorder/get_parameters/_service_event", "rcl_interfaces/srv/GetParameters_Event",
                          "uint8 x\n"))
        if unknown_type:
            extra.append(("/vendor/status", "vendor_msgs/msg/Status", "int32 code\n"))
        for topic, msgtype, definition in extra:  # declared with its own definition: TYPESTORE must not know it
            store = get_typestore(Stores.ROS2_JAZZY)  # a copy
            (fields,) = get_types_from_msg(definition, msgtype).values()  # (it files srv types under .../srv/msg/)
            store.register({msgtype: fields})
            conn = writer.add_connection(topic, msgtype, msgdef=definition, rihs01=store.hash_rihs01(msgtype))
            if not empty:
                writer.write(conn, 1_700_000_000_000_000_000, b"\x00\x01\x00\x00\x07\x00\x00\x00")
        if not empty:
            images = 0
            for topic, t_ns, raw, _ in bag.messages([COMPRESSED_TOPIC, CAMERA_INFO_TOPIC]):
                if topic == COMPRESSED_TOPIC:
                    if images == n_frames:
                        break
                    images += 1
                writer.write(conns[topic], t_ns, raw)
    writer.close()
    for name in ("points.yaml",):
        if (src / name).is_file():
            shutil.copy(src / name, path / name)
    return path


RECORD_ALL_EXTRA = {  # topic: type, as `ros2 bag record -a` on Jazzy writes them beside the cameras
    "/parameter_events": "rcl_interfaces/msg/ParameterEvent",
    "/rosout": "rcl_interfaces/msg/Log",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
# Service events: rosbag2 has no .msg for pkg/srv/X_Event and writes the schema as encoding "unknown",
# no data; a definition in the srv's own words (no sub-definitions) is what other recorders write.
SERVICE_EVENTS = {
    "/camera_driver/get_parameters/_service_event": ("rcl_interfaces/srv/GetParameters_Event", "unknown", ""),
    "/camera_driver/list_parameters/_service_event": (
        "rcl_interfaces/srv/ListParameters_Event", "ros2msg",
        "service_msgs/ServiceEventInfo info\nListParameters_Request[<=1] request\nListParameters_Response[<=1] response\n"),
}


def record_all_bag(path: Path, cameras=("/camera", "/gimbal_cam"), n_frames: int = 20, src: Path | None = None,
                   storage: str = "mcap") -> Path:
    """A bag like `ros2 bag record -a` on Jazzy writes: each of ``cameras`` (namespace) with the
    session's compressed images and camera_info, the usual /parameter_events, /rosout, /tf,
    /tf_static, /diagnostics, service-event topics (schemas as rosbag2 writes them, which rosbags'
    AnyReader cannot open) and a vendor topic of a type no typestore knows."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    src = src or session()
    writer = open_writer(path, storage)
    with SessionBag(src) as bag:
        images = [(t, raw) for _, t, raw, _ in bag.messages([COMPRESSED_TOPIC])][:n_frames]
        info = next(raw for _, _, raw, _ in bag.messages([CAMERA_INFO_TOPIC]))
    t0 = images[0][0]
    conns = {}
    for ns in cameras:
        conns[f"{ns}/image_raw/compressed"] = writer.add_connection(f"{ns}/image_raw/compressed",
                                                                   "sensor_msgs/msg/CompressedImage", typestore=TYPESTORE)
        conns[f"{ns}/camera_info"] = writer.add_connection(f"{ns}/camera_info", "sensor_msgs/msg/CameraInfo", typestore=TYPESTORE)
    for topic, msgtype in RECORD_ALL_EXTRA.items():
        conns[topic] = writer.add_connection(topic, msgtype, typestore=TYPESTORE)
    store = get_typestore(Stores.ROS2_JAZZY)
    for topic, (msgtype, _, _) in SERVICE_EVENTS.items():
        (fields,) = get_types_from_msg("uint8 x\n", msgtype).values()
        store.register({msgtype: fields})
        conns[topic] = writer.add_connection(topic, msgtype, msgdef="uint8 x\n", rihs01=store.hash_rihs01(msgtype))
    vendor = "vendor_msgs/msg/Status"
    store.register(get_types_from_msg("int32 code\n", vendor))
    conns["/vendor/status"] = writer.add_connection("/vendor/status", vendor, msgdef="int32 code\n",
                                                    rihs01=store.hash_rihs01(vendor))
    empty = {"/parameter_events": TYPESTORE.types["rcl_interfaces/msg/ParameterEvent"],
             "/tf": TYPESTORE.types["tf2_msgs/msg/TFMessage"]}
    stamp = TYPESTORE.types["builtin_interfaces/msg/Time"](sec=0, nanosec=0)
    other = {"/parameter_events": TYPESTORE.serialize_cdr(empty["/parameter_events"](
                 stamp=stamp, node="/camera_driver", new_parameters=[], changed_parameters=[], deleted_parameters=[]),
                 "rcl_interfaces/msg/ParameterEvent"),
             "/tf": TYPESTORE.serialize_cdr(empty["/tf"](transforms=[]), "tf2_msgs/msg/TFMessage")}
    for i, (t_ns, raw) in enumerate(images):
        for ns in cameras:
            writer.write(conns[f"{ns}/image_raw/compressed"], t_ns, raw)
            writer.write(conns[f"{ns}/camera_info"], t_ns, info)
        writer.write(conns["/tf"], t_ns + 1, other["/tf"])
        if i % 5 == 0:
            writer.write(conns["/parameter_events"], t_ns + 2, other["/parameter_events"])
            for topic in (*SERVICE_EVENTS, "/vendor/status"):
                writer.write(conns[topic], t_ns + 3, b"\x00\x01\x00\x00\x07\x00\x00\x00")
    writer.close()
    _as_rosbag2_writes_service_events(storage_files(path)[0])
    for name in ("points.yaml",):
        if (src / name).is_file():
            shutil.copy(src / name, path / name)
    return path


def _as_rosbag2_writes_service_events(storage_file: Path) -> None:
    """The service events' type definitions as rosbag2 writes them (rosbags' Writer writes only its own)."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    by_type = {m: (enc, d) for m, enc, d in SERVICE_EVENTS.values()}
    if storage_file.suffix == ".db3":
        with sqlite3.connect(storage_file) as con:
            for msgtype, (enc, data) in by_type.items():
                con.execute("UPDATE message_definitions SET encoding = ?, encoded_message_definition = ? "
                            "WHERE topic_type = ?", (enc, data, msgtype))
        return
    mcap_path = storage_file
    records = mcap_path.with_suffix(".orig")
    mcap_path.rename(records)
    with open(records, "rb") as fin, open(mcap_path, "wb") as fout:
        reader = make_reader(fin)
        out = Writer(fout, compression=CompressionType.NONE)
        out.start(profile="ros2", library="rosbag2")
        schema_ids, channel_ids = {}, {}
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if schema.id not in schema_ids:
                enc, data = by_type.get(schema.name, (schema.encoding, schema.data.decode()))
                schema_ids[schema.id] = out.register_schema(schema.name, enc, data.encode())
            if channel.id not in channel_ids:
                channel_ids[channel.id] = out.register_channel(channel.topic, channel.message_encoding,
                                                               schema_ids[schema.id], channel.metadata)
            out.add_message(channel_ids[channel.id], message.log_time, message.data, message.publish_time)
        out.finish()
    records.unlink()


def sqlite_bag_missing_db(path: Path, src: Path | None = None) -> Path:
    """A sqlite3 bag directory whose metadata.yaml names a .db3 file that is not there."""
    tiny_bag(path, n_frames=5, storage="sqlite3", src=src)
    for db in storage_files(path):
        with sqlite3.connect(db) as con:  # make sure it really was a sqlite3 bag before deleting it
            con.execute("select count(*) from messages").fetchone()
        db.unlink()
    return path


def points_yaml(path: Path, points: list[dict], **top) -> Path:
    import yaml

    doc = {"measure_axis": "x", "reference_length_mm": 800.0, **top, "points": points}
    path.write_text(yaml.safe_dump(doc))
    return path


# ---- truth ------------------------------------------------------------------------------
def track_truth(bag: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(t_ns [n], {id: [n, 2] rectified px}) from the session's track_truth.csv."""
    with open(bag / "track_truth.csv") as f:
        rows = list(csv.reader(f))
    head, data = rows[0], np.array(rows[1:], dtype=float)
    t_ns = np.array([int(round(float(r[0]) * 1e9)) for r in rows[1:]])
    ids = [h[:-2] for h in head[1::2]]
    return t_ns, {pid: data[:, 1 + 2 * i: 3 + 2 * i] for i, pid in enumerate(ids)}


# ---- a live pipeline ----------------------------------------------------------------------
@dataclass
class Recorded:
    rect: list = field(default_factory=list)
    tracks: list = field(default_factory=list)
    displacement: list = field(default_factory=list)
    status: dict = field(default_factory=dict)  # node name -> latest DiagnosticStatus
    levels: dict = field(default_factory=dict)  # node name -> every level seen (bytes)


class Pipeline:
    """Real nodes in one private context + a driver node publishing camera frames and telemetry.

    ``nodes``: names in :data:`bladevib_ros.graph.NODES`; ``params``: per-node parameter overrides.
    Frames come from a simulated session (``bag``): :meth:`frames` gives the deserialised
    CompressedImage messages, :meth:`send` publishes one (after the telemetry past its horizon)
    and waits for the last node's output or for a counter to move.
    """

    def __init__(self, context, bag: Path, nodes=("undistort", "tracker"), params: dict | None = None):
        import importlib
        import inspect

        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2

        from bladevib_ros.graph import NODES
        from bladevib_ros.io.tlog import read_tlog_telemetry
        from bladevib_ros.nodes.common import SENSOR_QOS
        from bladevib_ros.nodes.telemetry_msgs import TOPIC_TYPES

        self.bag = bag
        params = params or {}
        self.nodes = {}
        for name in nodes:
            module = importlib.import_module(NODES[name])
            cls = next(c for _, c in inspect.getmembers(module, inspect.isclass)
                       if issubclass(c, Node) and c is not Node and c.__module__ == module.__name__)
            defaults = {"points_file": str(bag / "points.yaml")} if name in ("tracker", "drift_compensator",
                                                                             "modal_identifier") else {}
            if name == "drift_compensator":  # send() waits for each frame's output: the causal node
                defaults["smoothing_lag_frames"] = 0
            overrides = [Parameter(k, value=v) for k, v in {**defaults, **params.get(name, {})}.items()]
            self.nodes[name] = cls(context=context, parameter_overrides=overrides)
        self.driver = Node("camera_driver", context=context)
        self.pub_jpeg = self.driver.create_publisher(CompressedImage, "camera/image_raw/compressed", 10)
        self.pub_raw = self.driver.create_publisher(Image, "camera/image_raw", 10)
        self.pub_info = self.driver.create_publisher(CameraInfo, "camera/camera_info", 10)
        self.pub_telemetry = {t: self.driver.create_publisher(c, t, 50) for t, c in TOPIC_TYPES.items()}
        self.got = Recorded()
        self.driver.create_subscription(Image, "camera/image_rect", self.got.rect.append, SENSOR_QOS)
        self.driver.create_subscription(PointCloud2, "tracks", self.got.tracks.append, SENSOR_QOS)
        self.driver.create_subscription(PointCloud2, "displacement", self.got.displacement.append, SENSOR_QOS)
        self.driver.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        self.executor = SingleThreadedExecutor(context=context)
        for node in (*self.nodes.values(), self.driver):
            self.executor.add_node(node)
        with SessionBag(bag) as b:
            self.info = deserialize_message(b.messages([CAMERA_INFO_TOPIC]).__next__()[2], CameraInfo)
            self._jpegs = [deserialize_message(raw, CompressedImage) for _, _, raw, _ in b.messages([COMPRESSED_TOPIC])]
        self.telemetry = read_tlog_telemetry(bag / "telemetry.tlog") if "drift_compensator" in nodes else []
        self._tel_index = 0
        self.output = {"undistort": self.got.rect, "tracker": self.got.tracks,
                       "drift_compensator": self.got.displacement}[list(nodes)[-1]] if nodes else []
        self.spin_until(self._connected, 10.0, "nodes did not discover each other")

    def _connected(self) -> bool:
        if "undistort" in self.nodes and not ((self.pub_jpeg.get_subscription_count() or self.pub_raw.get_subscription_count())
                                              and self.pub_info.get_subscription_count()):
            return False
        if self.driver.count_publishers("/diagnostics") < len(self.nodes):
            return False
        return all(self.driver.count_publishers(t) for t, n in (("camera/image_rect", "undistort"), ("tracks", "tracker"),
                                                                  ("displacement", "drift_compensator")) if n in self.nodes)

    def _on_diag(self, msg) -> None:
        for s in msg.status:
            self.got.status[s.name] = s
            self.got.levels.setdefault(s.name, []).append(s.level)

    # ---- frames ----
    def frames(self) -> list:
        """The session's CompressedImage messages (copies are not needed: tests modify fresh ones)."""
        return self._jpegs

    def frame(self, i: int, stamp_ns: int | None = None, data: bytes | None = None, fmt: str | None = None):
        from sensor_msgs.msg import CompressedImage

        src = self._jpegs[i]
        msg = CompressedImage(header=src.header, format=fmt if fmt is not None else src.format,
                              data=bytes(src.data) if data is None else data)
        if stamp_ns is not None:
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        return msg

    def stamp_ns(self, i: int) -> int:
        s = self._jpegs[i].header.stamp
        return s.sec * 1_000_000_000 + s.nanosec

    def send_info(self, info=None) -> None:
        self.pub_info.publish(info or self.info)
        self.spin_for(0.05)

    def _send_telemetry(self, stamp_ns: int) -> None:
        """The telemetry that has arrived with the frame stamped ``stamp_ns``: past its horizon
        (stamp + the drift compensator's ``telemetry_lead_s``, + 0.1 s so that the sample after it
        is there on every topic, as the lockstep bag_player sends it), else each frame waits out
        ``telemetry_wait_s``. One sample at a time: sensor-data QoS keeps 5 messages per topic."""
        from bladevib_ros.nodes.telemetry_msgs import telemetry_to_msgs

        node = self.nodes["drift_compensator"]
        up_to_ns = stamp_ns + int(round((node.params.telemetry_lead_s + 0.1) * 1e9))
        last_q = None
        while self._tel_index < len(self.telemetry) and self.telemetry[self._tel_index].stamp_ns <= up_to_ns:
            sample = self.telemetry[self._tel_index]
            last_q = sample.orientation if sample.orientation is not None else last_q
            n_in = node.diag.counters.get("telemetry_in", 0)
            msgs = telemetry_to_msgs(sample, last_q)
            for topic, msg in msgs:
                self.pub_telemetry[topic].publish(msg)
            self._tel_index += 1
            self.spin_until(lambda: node.diag.counters.get("telemetry_in", 0) >= n_in + len(msgs), 1.0, None)

    def send(self, msg, expect_output: bool = True, timeout_s: float = 3.0, raw: bool = False) -> bool:
        """Publish one frame (CompressedImage, or Image with raw=True) and wait for the last node's output.

        With ``expect_output=False`` it waits until the frame has been counted by the first node instead.
        """
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if self.telemetry:
            self._send_telemetry(stamp)
        n_out = len(self.output)
        first = self.nodes[next(iter(self.nodes))]
        n_in = first.diag.counters.get("frames_in", 0)
        (self.pub_raw if raw else self.pub_jpeg).publish(msg)
        if expect_output:
            return self.spin_until(lambda: len(self.output) > n_out, timeout_s, None)
        self.spin_until(lambda: first.diag.counters.get("frames_in", 0) > n_in, timeout_s, "frame not received")
        self.spin_for(0.02)
        return len(self.output) > n_out

    def send_range(self, indices, **kw) -> int:
        """Good frames ``indices``; returns how many produced an output."""
        return sum(self.send(self.frame(i), **kw) for i in indices)

    # ---- spinning / diagnostics ----
    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def spin_until(self, predicate, timeout_s: float, error: str | None = "timed out") -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        if error:
            raise AssertionError(error)
        return False

    def values(self, node: str) -> dict[str, str]:
        s = self.got.status.get(node)
        return {kv.key: kv.value for kv in s.values} if s else {}

    def wait_diag(self, node: str, counter: str, at_least: int = 1, timeout_s: float = 3.0):
        """The node's DiagnosticStatus once /diagnostics shows ``counter >= at_least``."""
        self.spin_until(lambda: int(self.values(node).get(counter, 0)) >= at_least, timeout_s,
                        f"{node}: /diagnostics never showed {counter} >= {at_least}: {self.values(node)}")
        return self.got.status[node]

    def close(self) -> None:
        self.executor.shutdown()
        for node in self.nodes.values():
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        self.driver.destroy_node()


def tracks_xy(msg) -> tuple[int, np.ndarray, np.ndarray]:
    """(stamp_ns, [n, 2] px, [n] valid) of a tracks PointCloud2."""
    from bladevib_ros.nodes.messages import msg_to_tracks

    f = msg_to_tracks(msg)
    return f.stamp_ns, np.column_stack([f.x, f.y]), f.valid


def track_errors_px(pipeline: Pipeline, msgs) -> np.ndarray:
    """|tracked - true| (px) of every point in each tracks message (NaN where not valid)."""
    t_ns, truth = track_truth(pipeline.bag)
    ids = list(truth)
    out = []
    for m in msgs:
        stamp, xy, valid = tracks_xy(m)
        i = int(np.argmin(np.abs(t_ns - stamp)))
        true = np.array([truth[p][i] for p in ids])
        err = np.linalg.norm(xy - true, axis=1)
        err[~valid] = np.nan
        out.append(err)
    return np.array(out)


WARN = b"\x01"  # DiagnosticStatus levels as received (byte fields)
ERROR = b"\x02"


def offline_tracks(pipeline: Pipeline, indices) -> list[tuple[np.ndarray, np.ndarray]]:
    """(xy [n, 2], valid [n]) per frame of the same core computation the nodes run, without DDS.

    The reference for "outputs intact": a fault-free run over the same good frames must give
    exactly the same tracks as the live pipeline that also saw the faults.
    """
    import cv2

    from bladevib_ros.core.camera import CameraModel, Rectifier
    from bladevib_ros.core.tracker import MultiPointTracker
    from bladevib_ros.io.images import compressed_to_array
    from bladevib_ros.io.points import load_points

    node = pipeline.nodes["tracker"]
    rect = Rectifier(CameraModel.from_camera_info(pipeline.info), cv2.INTER_LINEAR)
    tracker = MultiPointTracker(load_points(pipeline.bag / "points.yaml"), node.params)
    out = []
    for i in indices:
        msg = pipeline.frame(i)
        grey = compressed_to_array(msg, cv2.IMREAD_GRAYSCALE).astype(np.uint16) * np.uint16(257)  # undistort's mono16
        frame = tracker.update(rect.rectify(grey), pipeline.stamp_ns(i))
        out.append((np.column_stack([frame.x, frame.y]), np.asarray(frame.valid, bool)))
    return out


def assert_tracks_match(pipeline: Pipeline, indices, msgs=None, tol_px: float = 1e-6) -> None:
    """The live tracks equal the fault-free offline run over ``indices`` (and no frame is missing)."""
    msgs = pipeline.got.tracks if msgs is None else msgs
    ref = offline_tracks(pipeline, indices)
    assert len(msgs) == len(ref), f"{len(msgs)} tracks messages for {len(ref)} good frames"
    for m, (xy, valid) in zip(msgs, ref):
        _, live_xy, live_valid = tracks_xy(m)
        assert np.array_equal(live_valid, valid)
        assert np.nanmax(np.abs(live_xy - xy)) <= tol_px
    err = track_errors_px(pipeline, msgs)
    assert np.nanmedian(err) < 1.0  # and the reference itself tracks the truth


def grey_of(pipeline: Pipeline, i: int) -> np.ndarray:
    import cv2

    return cv2.imdecode(np.frombuffer(bytes(pipeline.frame(i).data), np.uint8), cv2.IMREAD_GRAYSCALE)


def raw_frame(pipeline: Pipeline, i: int, grey: np.ndarray | None = None, encoding: str = "mono8",
              stamp_ns: int | None = None):
    """Frame ``i`` as a sensor_msgs/Image (``grey`` replaces its pixels; ``encoding`` may lie)."""
    from sensor_msgs.msg import Image

    from bladevib_ros.io.images import array_to_image_fields

    fields = array_to_image_fields(grey_of(pipeline, i) if grey is None else grey, "mono8")
    fields["encoding"] = encoding
    return Image(header=pipeline.frame(i, stamp_ns=stamp_ns).header, **fields)


def occlude(grey: np.ndarray, raw_xy, half_px: int, textured: bool = True) -> np.ndarray:
    """Cover squares of side 2*half_px centred on raw-image positions: a textured blob (a bird, a
    cable bundle: random blurred texture) or, with ``textured=False``, a flat patch of the local median."""
    out = grey.copy()
    rng = np.random.default_rng(3)
    for x, y in np.atleast_2d(raw_xy):
        x0, y0 = max(int(x) - half_px, 0), max(int(y) - half_px, 0)
        patch = out[y0:int(y) + half_px, x0:int(x) + half_px]
        if textured:
            import cv2
            noise = cv2.GaussianBlur(rng.uniform(40, 200, patch.shape).astype(np.float32), (0, 0), 1.5)
            patch[...] = noise.astype(np.uint8)
        else:
            patch[...] = int(np.median(patch))
    return out


def raw_positions(pipeline: Pipeline, i: int, ids) -> np.ndarray:
    """True raw-image (distorted) pixel positions of points ``ids`` in frame ``i``."""
    from bladevib_ros.core.camera import CameraModel, Rectifier

    t_ns, truth = track_truth(pipeline.bag)
    k = int(np.argmin(np.abs(t_ns - pipeline.stamp_ns(i))))
    rect = np.array([truth[p][k] for p in ids])
    return Rectifier(CameraModel.from_camera_info(pipeline.info)).distort_points(rect)

"""Small bags with known content for the bag player / recorder / graph tests."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from bladevib_ros.io.bag import CAMERA_INFO_TOPIC, IMAGE_TOPIC, TYPESTORE, open_writer

T = TYPESTORE.types
STAMP0_NS = 1_700_000_000_123_456_789  # Unix-epoch capture times, as real sessions have
PERIOD_NS = 20_000_000  # 50 fps


def _header(stamp_ns: int, frame_id: str = "camera"):
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id)


def image(stamp_ns: int, index: int, width: int = 64, height: int = 48):
    data = ((np.arange(width * height) + index) % 251).astype(np.uint8)  # differs per frame
    return T["sensor_msgs/msg/Image"](header=_header(stamp_ns), height=height, width=width, encoding="mono8",
                                      is_bigendian=0, step=width, data=data)


def camera_info(stamp_ns: int, width: int = 64, height: int = 48):
    k = np.array([50.0, 0, width / 2, 0, 50.0, height / 2, 0, 0, 1])
    p = np.array([50.0, 0, width / 2, 0, 0, 50.0, height / 2, 0, 0, 0, 1, 0])
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return T["sensor_msgs/msg/CameraInfo"](header=_header(stamp_ns), height=height, width=width, distortion_model="plumb_bob",
                                           d=np.zeros(5), k=k, r=np.eye(3).ravel(), p=p, binning_x=0, binning_y=0, roi=roi)


def write_session(path: Path, n_frames: int = 30, storage: str = "mcap", extra_topic: tuple[str, str] | None = None,
                  junk_at: int | None = None, width: int = 64, height: int = 48) -> Path:
    """A bag with ``n_frames`` Images and CameraInfos at 50 fps; receive times lag the stamps by 3 ms.

    ``junk_at`` = i replaces image i by 8 bytes that are not an Image.

    ``extra_topic`` = (topic, msgtype) adds one connection whose type is declared
    in metadata but not known to the Jazzy typestore (with one message of junk).
    """
    writer = open_writer(path, storage)
    img = writer.add_connection(IMAGE_TOPIC, "sensor_msgs/msg/Image", typestore=TYPESTORE)
    info = writer.add_connection(CAMERA_INFO_TOPIC, "sensor_msgs/msg/CameraInfo", typestore=TYPESTORE)
    for i in range(n_frames):
        stamp = STAMP0_NS + i * PERIOD_NS
        writer.write(info, stamp + 3_000_000,
                     TYPESTORE.serialize_cdr(camera_info(stamp, width, height), "sensor_msgs/msg/CameraInfo"))
        raw = (b"\x00\x01\x00\x00junk" if i == junk_at
               else TYPESTORE.serialize_cdr(image(stamp, i, width, height), "sensor_msgs/msg/Image"))
        writer.write(img, stamp + 3_000_000, raw)
    if extra_topic:
        store = get_typestore(Stores.ROS2_JAZZY)  # a copy, so TYPESTORE keeps not knowing the type
        store.register(get_types_from_msg("int32 x\n", extra_topic[1]))
        conn = writer.add_connection(extra_topic[0], extra_topic[1], typestore=store)
        writer.write(conn, STAMP0_NS, b"\x00\x01\x00\x00\x01\x00\x00\x00")
    writer.close()
    return path


def receive_times_ns(path: Path, topic: str = IMAGE_TOPIC) -> list[int]:
    """The bag's receive (log) times of ``topic``."""
    with AnyReader([Path(path)], default_typestore=TYPESTORE) as reader:
        return [t for _, t, _ in reader.messages(connections=[c for c in reader.connections if c.topic == topic])]


def read_messages(path: Path, topics=(IMAGE_TOPIC, CAMERA_INFO_TOPIC)) -> dict[str, list[tuple[int, bytes]]]:
    """Per topic, [(header stamp ns, image/camera data as bytes)] in the bag's order (rosbags reader)."""
    out: dict[str, list] = {t: [] for t in topics}
    with AnyReader([Path(path)], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if c.topic in out]
        for conn, _, raw in reader.messages(connections=conns):
            if len(raw) < 16:  # the junk of write_session(junk_at=...)
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            payload = msg.data.tobytes() if conn.msgtype.endswith("Image") else msg.k.tobytes()
            out[conn.topic].append((stamp, payload))
    return out


def spin_until(executor, condition, timeout_s: float = 20.0) -> float:
    """Spin until ``condition()`` holds; returns the time it took. Fails the test on timeout."""
    import time

    start = time.monotonic()
    while not condition():
        if time.monotonic() - start > timeout_s:
            raise AssertionError(f"condition not met within {timeout_s} s")
        executor.spin_once(timeout_sec=0.02)
    return time.monotonic() - start


def write_attitude_tlog(path: Path, n: int = 20, period_ns: int = 50_000_000, start_ns: int = STAMP0_NS) -> list[int]:
    """A telemetry.tlog with a quadcopter's HEARTBEAT and ``n`` ATTITUDE packets received without latency
    (receive time = boot time + a constant), so their image-clock stamps are the receive times returned."""
    import struct

    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    stamps = [start_ns + k * period_ns for k in range(n)]
    with open(path, "wb") as f:
        heartbeat = mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
        f.write(struct.pack(">Q", stamps[0] // 1000 - 1000) + heartbeat.pack(mav))
        for k, stamp in enumerate(stamps):
            attitude = mav.attitude_encode(k * period_ns // 1_000_000, 0.01 * k, 0.0, 1.0, 0.0, 0.0, 0.0)
            f.write(struct.pack(">Q", stamp // 1000) + attitude.pack(mav))
    return stamps


@pytest.fixture
def keep(ros_context):
    """``keep(node)`` destroys the node at the end of the test, before the context shuts down.

    Entities of a context that was only shut down live on in DDS until garbage
    collection and still match later tests' publishers (a reliable publisher
    would wait for their acknowledgements)."""
    nodes = []
    yield lambda node: nodes.append(node) or node
    for node in reversed(nodes):
        close = getattr(node, "close", None)
        if close is not None:
            close()
        node.destroy_node()

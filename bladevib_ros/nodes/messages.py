"""The ROS message layer of every node, the player and the recorder: stamps, images, our data on PointCloud2.

Stamps: ``builtin_interfaces/Time`` <-> ns, and a CDR message's header stamp without
deserialising it. Images: an array as a ``sensor_msgs/Image`` (array side
:mod:`bladevib_ros.io.images`); camera_info through :class:`ChangedOnly`. Our clouds, one
per image with its header, one point per point in points.yaml order (ids are indices,
PointCloud2 has no strings; rectified-image axes, units in the field names): ``tracks``
(:func:`tracks_to_msg`), ``displacement`` (:func:`displacement_to_msg`), ``modes``
(:func:`modes_dtype`).
"""
from __future__ import annotations

import importlib
import struct
from collections.abc import Callable

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Image, PointCloud2, PointField
from std_msgs.msg import Header

from bladevib_ros.core.modal_types import ModalResult
from bladevib_ros.core.types import DisplacementFrame, TrackFrame
from bladevib_ros.io.images import array_to_image_fields, stamp_to_ns

CDR_STAMP_END = 12  # CDR encapsulation (4 bytes) + Header.stamp (int32 sec, uint32 nanosec)

_FIELD_TYPE = {np.dtype("<u4"): PointField.UINT32, np.dtype("<f8"): PointField.FLOAT64, np.dtype("u1"): PointField.UINT8}

TRACK_DTYPE = np.dtype({"names": ["id", "x", "y", "scale", "confidence", "valid", "normal_x", "normal_y"],
                        "formats": ["<u4", "<f8", "<f8", "<f8", "<f8", "u1", "<f8", "<f8"],
                        "offsets": [0, 8, 16, 24, 32, 40, 48, 56], "itemsize": 64})
TRACK_DTYPE_WITHOUT_NORMALS = np.dtype({"names": ["id", "x", "y", "scale", "confidence", "valid"],
                                        "formats": ["<u4", "<f8", "<f8", "<f8", "<f8", "u1"],
                                        "offsets": [0, 8, 16, 24, 32, 40], "itemsize": 48})
DISPLACEMENT_DTYPE = np.dtype({"names": ["id", "dx_mm", "dy_mm", "valid"],
                               "formats": ["<u4", "<f8", "<f8", "u1"],
                               "offsets": [0, 8, 16, 24], "itemsize": 32})


def _cloud(header: Header, records: np.ndarray) -> PointCloud2:
    dtype = records.dtype
    fields = [PointField(name=name, offset=dtype.fields[name][1], datatype=_FIELD_TYPE[dtype.fields[name][0]], count=1)
              for name in dtype.names]
    return PointCloud2(header=header, height=1, width=len(records), fields=fields, is_bigendian=False,
                       point_step=dtype.itemsize, row_step=dtype.itemsize * len(records),
                       data=records.tobytes(), is_dense=True)


def _records(msg: PointCloud2, *dtypes: np.dtype) -> np.ndarray:
    """The cloud's points as the first of ``dtypes`` whose layout it has."""
    names = [f.name for f in msg.fields]
    for dtype in dtypes:
        if names == list(dtype.names) and msg.point_step == dtype.itemsize:
            return np.frombuffer(bytes(msg.data), dtype=dtype, count=msg.width * msg.height)
    raise ValueError(f"unexpected PointCloud2 layout {names} / step {msg.point_step}")


# -- stamps --------------------------------------------------------------------------------
def ns_to_stamp(stamp_ns: int) -> Time:
    return Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))


def stamp_ns_of(header: Header) -> int:
    return stamp_to_ns(header.stamp)


def cdr_stamp_ns(raw: bytes) -> int:
    """Header stamp of a CDR message whose first field is std_msgs/Header, without deserialising.

    CDR (OMG DDS-XTypes 1.3, §7.4.3.5) starts with a 4-byte encapsulation header
    whose second byte is 0 (big endian) or 1 (little endian); the Header's
    ``builtin_interfaces/Time`` follows as ``int32 sec, uint32 nanosec``.
    """
    if len(raw) < CDR_STAMP_END:
        from bladevib_ros.io.bag import BagError  # the error path only: rosbags is slow to import

        raise BagError(f"message of {len(raw)} bytes is too short to hold a header stamp")
    sec, nanosec = struct.unpack_from("<iI" if raw[1] & 1 else ">iI", raw, 4)
    return sec * 1_000_000_000 + nanosec


def message_class(msgtype: str):
    """The rclpy message class of ``pkg/msg/Name``; :class:`BagError` if this installation lacks it."""
    parts = msgtype.split("/")
    try:
        if len(parts) != 3:
            raise ValueError(msgtype)
        return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
    except (ImportError, AttributeError, ValueError):
        from bladevib_ros.io.bag import BagError

        raise BagError(f"message type {msgtype} is unknown to this ROS 2 installation") from None


# -- images and calibration ----------------------------------------------------------------
def image_to_msg(header: Header, arr: np.ndarray, encoding: str | None = None) -> Image:
    """``arr`` as a sensor_msgs/Image with ``header`` (one copy of the pixels, into bytes)."""
    fields = array_to_image_fields(arr, encoding)
    data = fields.pop("data")
    msg = Image(header=header, **fields)
    # assigned, not passed: the generated constructor makes an array of a bytes ``data`` and then
    # copies that array once more (one 0.9 MB buffer less per 720p frame)
    msg.data = data
    return msg


class ChangedOnly:
    """A raw subscription's callback that deserialises a message only when it differs from the last one.

    A camera driver publishes the same camera_info with every frame; building a
    camera model from each (and deserialising it) cost two nodes ~0.5 ms per
    frame. The bytes after the header stamp are compared with the last message
    whose ``handle(msg)`` returned True; a message that was refused (False) is
    handled again when it comes again, so a bad calibration stays reported.
    """

    def __init__(self, msg_type, handle: Callable[[object], bool]):
        self._msg_type, self._handle = msg_type, handle
        self._accepted: bytes | None = None

    def __call__(self, raw: bytes) -> None:
        body = raw[CDR_STAMP_END:]
        if body == self._accepted:
            return
        self._accepted = body if self._handle(deserialize_message(raw, self._msg_type)) else None


def tracks_to_msg(header: Header, frame: TrackFrame) -> PointCloud2:
    """``tracks`` (tracker → drift_compensator), height 1, width = number of points, one point per
    monitoring point::

        id u4 (index in points.yaml) | x f8 px | y f8 px | scale f8 | confidence f8 | valid u1 | normal_x f8 | normal_y f8

    ``normal_x``, ``normal_y``: an edge point's edge normal (NaN for points measured in 2-D;
    ``TrackFrame.edge_normal``). Clouds without them are read too (:func:`msg_to_tracks`).
    """
    rec = np.zeros(len(frame.x), TRACK_DTYPE)
    rec["id"] = np.arange(len(frame.x))
    rec["x"], rec["y"], rec["scale"], rec["confidence"] = frame.x, frame.y, frame.scale, frame.confidence
    rec["valid"] = frame.valid
    normal = np.full((len(frame.x), 2), np.nan) if frame.edge_normal is None else frame.edge_normal
    rec["normal_x"], rec["normal_y"] = normal[:, 0], normal[:, 1]
    return _cloud(header, rec)


def msg_to_tracks(msg: PointCloud2) -> TrackFrame:
    rec = _records(msg, TRACK_DTYPE, TRACK_DTYPE_WITHOUT_NORMALS)
    order = np.argsort(rec["id"], kind="stable")
    rec = rec[order]
    normal = np.column_stack([rec["normal_x"], rec["normal_y"]]) if "normal_x" in rec.dtype.names else None
    return TrackFrame(stamp_ns_of(msg.header), rec["x"].copy(), rec["y"].copy(), rec["scale"].copy(),
                      rec["confidence"].copy(), rec["valid"].astype(bool), normal)


def displacement_to_msg(header: Header, frame: DisplacementFrame, point_index: list[int]) -> PointCloud2:
    """``point_index``: the points.yaml index of each blade point in ``frame``.

    ``displacement`` (drift_compensator → modal_identifier), one point per *blade* point::

        id u4 (index in points.yaml) | dx_mm f8 | dy_mm f8 | valid u1
    """
    rec = np.zeros(len(frame.ids), DISPLACEMENT_DTYPE)
    rec["id"] = point_index
    rec["dx_mm"], rec["dy_mm"], rec["valid"] = frame.dx_mm, frame.dy_mm, frame.valid
    return _cloud(header, rec)


def msg_to_displacement(msg: PointCloud2, ids_by_index: list[str]) -> DisplacementFrame:
    rec = _records(msg, DISPLACEMENT_DTYPE)
    return DisplacementFrame(stamp_ns_of(msg.header), [ids_by_index[i] for i in rec["id"]],
                             rec["dx_mm"].copy(), rec["dy_mm"].copy(), rec["valid"].astype(bool))


# --- modes (the modal identifier's PointCloud2) ---

MODE_FIELDS_F8 = ["frequency_hz", "damping_ratio", "frequency_cov", "damping_cov", "snr_db",
                  "baseline_shift_pct", "baseline_mac"]


def modes_dtype(point_ids: list[str]) -> np.dtype:
    """Record layout of one ``modes`` point: 8-byte aligned, shapes last."""
    names = MODE_FIELDS_F8 + ["track_id", "possible_alias"] + [f"shape_{p}" for p in point_ids]
    formats = ["<f8"] * len(MODE_FIELDS_F8) + ["<u4", "u1"] + ["<f8"] * len(point_ids)
    n8 = len(MODE_FIELDS_F8)
    offsets = [8 * i for i in range(n8)] + [8 * n8, 8 * n8 + 4] + [8 * (n8 + 1 + i) for i in range(len(point_ids))]
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": 8 * (n8 + 1 + len(point_ids))})


_PF = {np.dtype("<f8"): PointField.FLOAT64, np.dtype("<u4"): PointField.UINT32, np.dtype("u1"): PointField.UINT8}


def modes_to_msg(header: Header, result: ModalResult) -> PointCloud2:
    dtype = modes_dtype(result.channels)
    rec = np.zeros(len(result.modes), dtype)
    for i, md in enumerate(result.modes):
        for f in ("frequency_hz", "damping_ratio", "frequency_cov", "damping_cov", "snr_db"):
            rec[f][i] = getattr(md, f)
        rec["baseline_shift_pct"][i] = md.baseline["shift_pct"] if md.baseline else np.nan
        rec["baseline_mac"][i] = md.baseline["mac"] if md.baseline else np.nan
        rec["track_id"][i] = md.track_id if md.track_id is not None else 0xFFFFFFFF
        rec["possible_alias"][i] = md.possible_alias
        for c, v in zip(result.channels, md.shape):
            rec[f"shape_{c}"][i] = v
    fields = [PointField(name=n, offset=dtype.fields[n][1], datatype=_PF[dtype.fields[n][0]], count=1) for n in dtype.names]
    return PointCloud2(header=header, height=1, width=len(rec), fields=fields, is_bigendian=False,
                       point_step=dtype.itemsize, row_step=dtype.itemsize * len(rec), data=rec.tobytes(), is_dense=True)


def msg_to_modes(msg: PointCloud2) -> np.ndarray:
    """Decode a ``modes`` cloud into a structured array (field names as published)."""
    point_ids = [f.name[len("shape_"):] for f in msg.fields if f.name.startswith("shape_")]
    dtype = modes_dtype(point_ids)
    if [f.name for f in msg.fields] != list(dtype.names) or msg.point_step != dtype.itemsize:
        raise ValueError("unexpected modes layout")
    return np.frombuffer(bytes(msg.data), dtype=dtype, count=msg.width)

"""sensor_msgs Image / CompressedImage <-> numpy, and header stamps in ns, without cv_bridge.

Works on any object with the message's fields (rclpy messages and rosbags'
deserialised dataclasses alike), so nodes and the offline path decode the
same way.
"""
from __future__ import annotations

import cv2
import numpy as np

from bladevib_ros.errors import InputError


def stamp_to_ns(stamp) -> int:
    """A ``builtin_interfaces/Time`` (``sec``, ``nanosec``) in integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


_CHANNELS = {"mono8": (1, np.uint8), "mono16": (1, np.uint16), "bgr8": (3, np.uint8),
             "rgb8": (3, np.uint8), "bgra8": (4, np.uint8), "rgba8": (4, np.uint8)}


class ImageDecodeError(InputError):
    """An image message that cannot be turned into pixels."""


class UnsupportedEncodingError(ImageDecodeError):
    """An image message in an encoding / compressed format we do not decode."""


def image_to_array(msg) -> np.ndarray:
    """Decode a sensor_msgs/Image into an array (H, W) or (H, W, C), no copy when possible."""
    enc = msg.encoding.lower()
    if enc not in _CHANNELS:
        raise UnsupportedEncodingError(f"unsupported image encoding {msg.encoding!r} (want one of {', '.join(_CHANNELS)})")
    channels, dtype = _CHANNELS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    itemsize = np.dtype(dtype).itemsize
    if h <= 0 or w <= 0:
        raise ImageDecodeError(f"empty image {w}x{h}")
    if step < w * channels * itemsize:
        raise ImageDecodeError(f"step {step} too small for {w} px of {msg.encoding}")
    buf = np.frombuffer(memoryview(msg.data), np.uint8) if not isinstance(msg.data, np.ndarray) else msg.data.view(np.uint8)
    if buf.size < step * h:
        raise ImageDecodeError(f"image data has {buf.size} bytes, {step * h} expected for {w}x{h} {msg.encoding}")
    rows = buf[: step * h].reshape(h, step)[:, : w * channels * itemsize]
    arr = rows.view(dtype)
    if itemsize > 1 and bool(msg.is_bigendian) != (np.little_endian is False):
        arr = arr.byteswap()
    return arr.reshape(h, w) if channels == 1 else arr.reshape(h, w, channels)


def compressed_to_array(msg, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """Decode a sensor_msgs/CompressedImage (jpeg/png, image_transport format strings too).

    ``flags=cv2.IMREAD_GRAYSCALE`` decodes a colour jpeg straight to grey, about
    twice as fast as decoding colour (the decoder skips the chroma planes).
    """
    fmt = msg.format.lower()
    if not any(tag in fmt for tag in ("jpeg", "jpg", "png")):
        raise UnsupportedEncodingError(f"unsupported compressed format {msg.format!r} (want jpeg or png)")
    data = np.frombuffer(memoryview(msg.data), np.uint8) if not isinstance(msg.data, np.ndarray) else msg.data.view(np.uint8)
    if data.size == 0:
        raise ImageDecodeError("compressed image is empty")
    arr = cv2.imdecode(data, flags)
    if arr is None:
        raise ImageDecodeError(f"corrupt {msg.format!r} image ({data.size} bytes)")
    return arr


def to_mono(arr: np.ndarray, encoding: str = "bgr8") -> np.ndarray:
    """Grey image of the same bit depth; colour by ITU-R BT.601 weights (as cv2)."""
    if arr.ndim == 2:
        return arr
    code = {3: cv2.COLOR_RGB2GRAY if encoding.startswith("rgb") else cv2.COLOR_BGR2GRAY,
            4: cv2.COLOR_RGBA2GRAY if encoding.startswith("rgb") else cv2.COLOR_BGRA2GRAY}[arr.shape[2]]
    return cv2.cvtColor(arr, code)


def mono8_to_mono16(mono8: np.ndarray) -> np.ndarray:
    """mono8 on the mono16 scale, v x 257 (255 -> 65535) as uint16: what the rectification resamples, so
    that its interpolated values keep their fractions (``undistort`` and ``io.rectified.bag_frames``)."""
    return mono8.astype(np.uint16) * np.uint16(257)


def to_mono8(arr: np.ndarray, encoding: str = "bgr8") -> np.ndarray:
    mono = to_mono(arr, encoding)
    if mono.dtype == np.uint16:
        return (mono >> 8).astype(np.uint8)
    return mono


def message_to_mono8(msg) -> np.ndarray:
    """Any image message (Image or CompressedImage) to a mono8 array."""
    if hasattr(msg, "encoding"):
        return to_mono8(image_to_array(msg), msg.encoding.lower())
    return to_mono8(compressed_to_array(msg), "bgr8")


def array_to_image_fields(arr: np.ndarray, encoding: str | None = None) -> dict:
    """Fields of a sensor_msgs/Image for ``arr`` (data as bytes: much faster than an ndarray in rclpy).

    For an rclpy message assign ``data`` after constructing it: passed to the
    constructor it is copied twice (one more frame-sized buffer per frame).
    """
    arr = np.ascontiguousarray(arr)
    if encoding is None:
        encoding = {(2, np.uint8): "mono8", (2, np.uint16): "mono16", (3, np.uint8): "bgr8"}[(arr.ndim, arr.dtype.type)]
    channels = 1 if arr.ndim == 2 else arr.shape[2]
    return {"height": arr.shape[0], "width": arr.shape[1], "encoding": encoding,
            "is_bigendian": 0, "step": arr.shape[1] * channels * arr.itemsize, "data": arr.tobytes()}

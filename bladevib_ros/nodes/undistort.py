"""``undistort``: rectify camera images, like image_proc's rectify node.

Subscribes (relative, sensor-data QoS) ``camera/image_raw`` (mono8, mono16, bgr8, rgb8,
bgra8, rgba8), ``camera/image_raw/compressed`` (jpeg, png) and ``camera/camera_info`` unless
``camera_info_file`` is set. Publishes (reliable) ``camera/image_rect`` (mono16 by default: the
input as mono8 x 257, resampled without rounding to 8 bits again, as ``bladevib analyze`` rectifies;
or mono8, bgr8; the input's header), mapped to the camera matrix P (camera_info is not republished: its P
already describes the rectified image). Remap tables are built once per calibration.
Transport choice, waiting for calibration, faults and counters: :class:`Undistort`.
"""
from __future__ import annotations

import sys
import time
from collections import deque

import cv2
import numpy as np
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from bladevib_ros.core.camera import CameraModel, CameraModelError, ImageSizeError, Rectifier
from bladevib_ros.core.framing import FrameClock
from bladevib_ros.errors import InputError
from bladevib_ros.io.camera_yaml import load_camera_yaml
from bladevib_ros.io.images import (ImageDecodeError, UnsupportedEncodingError, compressed_to_array, image_to_array,
                                    mono8_to_mono16, to_mono8)
from bladevib_ros.nodes.common import PROBLEM_HOLD_S, PUBLISHER_DEPTH, SENSOR_QOS, Diagnostics, LeanNode, declare
from bladevib_ros.nodes.entry import node_main
from bladevib_ros.nodes.inbox import FRAME_QUEUE_DEPTH, Inbox, LocalPublisher
from bladevib_ros.nodes.messages import ChangedOnly, image_to_msg, stamp_ns_of

OUTPUT_ENCODINGS = ("mono16", "mono8", "bgr8")
TRANSPORTS = ("auto", "raw", "compressed")
LEARN_INTERVALS = 15  # FrameClock's period is the median of the first 15 intervals
BREAK_BACK_S = 1.0  # stamps going back further than this: a replay starting over, not one late frame
BREAK_FORWARD_S = 10.0  # stamps jumping ahead further than this: a new stream, not lost frames


def to_bgr8(arr: np.ndarray, encoding: str) -> np.ndarray:
    """An 8-bit BGR image from any decoded frame (grey is replicated into the three channels)."""
    if arr.dtype == np.uint16:
        arr = (arr >> 8).astype(np.uint8)
    if arr.ndim == 2:
        return cv2.cvtColor(arr, cv2.COLOR_GRAY2BGR)
    rgb = encoding.startswith("rgb")
    if arr.shape[2] == 4:
        return cv2.cvtColor(arr, cv2.COLOR_RGBA2BGR if rgb else cv2.COLOR_BGRA2BGR)
    return cv2.cvtColor(arr, cv2.COLOR_RGB2BGR) if rgb else arr


class Undistort(LeanNode):
    """Rectifies images to P with maps built once per calibration.

    With ``image_transport: auto`` the node uses whichever image topic delivers first and
    counts frames on the other one as ignored, so a driver that publishes both does not
    produce every frame twice. The tables are rebuilt only when camera_info changes. Until
    the first calibration arrives the node reports that it waits and holds the latest
    ``max_pending_frames`` frames, which it then rectifies one per timer tick (at twice their
    arrival rate, so that downstream queues keep up). A frame that cannot be used
    (undecodable, unsupported encoding, wrong size, or pushed out while waiting) is dropped,
    counted and reported on /diagnostics; the node keeps running. Frames coming faster than
    they are rectified wait in a queue of ``queue_depth`` (the newest are kept, older ones
    dropped, ``dropped_behind``; :mod:`bladevib_ros.nodes.inbox`). Frames missing from the
    input stream (stamp gaps against the learnt frame period) are counted in
    ``missing_frames``, a long forward jump too (a paused camera cannot be told from frames
    lost while this process stalled, and a stall must not lose frames without a count).
    Stamps going back by more than ``BREAK_BACK_S`` (a replay starting over) or forward by
    more than ``BREAK_FORWARD_S`` (a new stream) are a ``stream_breaks`` warning instead.
    """

    def __init__(self, **kwargs):
        super().__init__("undistort", **kwargs)
        self.camera_info_file = declare(self, "camera_info_file", "",
                                        "calibration YAML (camera_info_manager format); '' = use camera/camera_info")
        self.interpolation = declare(self, "interpolation", cv2.INTER_LINEAR,
                                     "0 nearest, 1 linear, 2 cubic, 3 area, 4 lanczos4 (as image_proc)",
                                     min_value=0, max_value=4)
        self.output_encoding = declare(self, "output_encoding", "mono16",
                                       "image_rect encoding: mono16 (mono8 x 257 resampled: no 8-bit rounding of the "
                                       "rectified image for the tracker to read as motion), mono8 or bgr8")
        self.roi = [int(v) for v in declare(self, "roi", [0, 0, 0, 0],
                                            "x, y, width, height of the published window in the rectified image "
                                            "(0 width/height = to the edge; all 0 = full image)")]
        self.fixed_point_maps = declare(self, "fixed_point_maps", False,
                                        "16-bit fixed-point remap tables (1/32 px sampling grid; slower than "
                                        "float tables with OpenCV 5.1, see docs/bench/undistort.md)")
        self.image_transport = declare(self, "image_transport", "auto",
                                       "which input to use: raw, compressed, or auto (the first to deliver)")
        self.max_pending_frames = declare(self, "max_pending_frames", 10,
                                          "frames held while waiting for the first camera_info, rectified when it "
                                          "comes; older ones are dropped", min_value=0, max_value=1000)
        self.queue_depth = declare(self, "queue_depth", FRAME_QUEUE_DEPTH, "frames waiting while the graph is behind; the "
                                   "oldest beyond it is dropped (counted): latency stays within this many frame times",
                                   min_value=1, max_value=100)
        if self.output_encoding not in OUTPUT_ENCODINGS:
            raise InputError(f"output_encoding must be one of {', '.join(OUTPUT_ENCODINGS)}, got {self.output_encoding!r}")
        if self.image_transport not in TRANSPORTS:
            raise InputError(f"image_transport must be one of {', '.join(TRANSPORTS)}, got {self.image_transport!r}")
        if len(self.roi) != 4:
            raise InputError(f"roi needs 4 integers x, y, width, height, got {self.roi}")

        self.diag = Diagnostics(self, hold_s=PROBLEM_HOLD_S)
        self._rectifier: Rectifier | None = None
        self._pending: deque = deque()  # (msg, transport, arrival_s) received before the first calibration
        self._drain_timer = None
        self._transport = None if self.image_transport == "auto" else self.image_transport
        self._rate_mark = (time.monotonic(), 0)  # (time, frames_out) at the last status refresh
        self._pub = LocalPublisher(self, Image, "camera/image_rect", PUBLISHER_DEPTH)
        self._inboxes = []
        for transport, msg_type, topic in (("raw", Image, "camera/image_raw"),
                                           ("compressed", CompressedImage, "camera/image_raw/compressed")):
            if self.image_transport in ("auto", transport):
                self._inboxes.append(Inbox(self, msg_type, topic, lambda m, t=transport: self._on_frame(m, t),
                                           self._on_behind, lambda m, t=transport: self._on_arrival(m, t),
                                           depth=self.queue_depth))
        self._frame_clock = FrameClock()
        self._learning_ns: list[int] = []  # intervals seen while the frame period is learnt
        self._info_topic = self.resolve_topic_name("camera/camera_info")
        if self.camera_info_file:
            self._use_model(load_camera_yaml(self.camera_info_file))  # a bad file stops the node: config error
            self.diag.set("calibration", self.camera_info_file)
        else:
            self.create_subscription(CameraInfo, "camera/camera_info", ChangedOnly(CameraInfo, self._on_camera_info),
                                     SENSOR_QOS, raw=True)
            self.diag.set("calibration", self._info_topic)
            self.diag.state("WARN", f"waiting for camera_info on {self._info_topic}")
        self._state_timer = self.create_timer(1.0, self._refresh_state)

    # -- calibration -----------------------------------------------------------------------
    def _on_camera_info(self, msg: CameraInfo) -> bool:
        """A calibration that differs from the last one accepted (:class:`ChangedOnly`); False if refused."""
        try:
            model = CameraModel.from_camera_info(msg)
        except CameraModelError as exc:
            self.diag.problem("WARN", f"camera_info ignored: {exc}", "bad_camera_info")
            return False
        if self._rectifier is None or model != self._rectifier.model:
            try:
                self._use_model(model)
            except CameraModelError as exc:  # e.g. the roi does not fit this camera
                self.diag.problem("WARN", f"camera_info ignored: {exc}", "bad_camera_info")
                return False
        return True

    def _use_model(self, model: CameraModel) -> None:
        t0 = time.perf_counter()
        roi = None if not any(self.roi) else tuple(self.roi)
        self._rectifier = Rectifier(model, self.interpolation, fixed_point=self.fixed_point_maps, roi=roi)
        self.diag.count("map_builds")
        self.diag.set("map_build_ms", 1e3 * (time.perf_counter() - t0))
        self.diag.set("camera", f"{model.width}x{model.height} {model.distortion_model}")
        self.diag.set("roi", " ".join(str(v) for v in self._rectifier.roi))
        self.diag.state("OK", "rectifying")
        if self._pending and self._drain_timer is None:
            # One held frame per timer tick, twice as fast as they came: a burst of them would
            # overflow a sensor-data subscriber's queue (depth 5) downstream.
            gaps = np.diff([arrival for _, _, arrival in self._pending])
            period_s = float(np.clip(np.median(gaps) / 2, 0.001, 0.05)) if gaps.size else 0.001
            self._drain_timer = self.create_timer(period_s, self._drain_one)

    def _drain_one(self) -> None:
        if self._pending:
            msg, transport, _ = self._pending.popleft()
            self._rectify_and_publish(msg, transport)
            self.diag.set("pending_frames", len(self._pending))
        if not self._pending:
            self._drain_timer.cancel()

    # -- frames ----------------------------------------------------------------------------
    def _decode(self, msg, transport: str) -> np.ndarray:
        """The frame to rectify: mono8 (x 257 as uint16 for mono16, as ``io.rectified.bag_frames``) or bgr8."""
        grey = self.output_encoding != "bgr8"
        if transport == "compressed":
            arr = compressed_to_array(msg, cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR)
            img = arr if grey else to_bgr8(arr, "bgr8")
        else:
            arr = image_to_array(msg)
            encoding = msg.encoding.lower()
            img = to_mono8(arr, encoding) if grey else to_bgr8(arr, encoding)
        return mono8_to_mono16(img) if self.output_encoding == "mono16" else img

    def _on_frame(self, msg, transport: str) -> None:
        if self._transport is None:
            self._transport = transport
            self.diag.set("input", self.resolve_topic_name(
                "camera/image_raw" if transport == "raw" else "camera/image_raw/compressed"))
        if transport != self._transport:
            self.diag.count("ignored_other_transport")
            return
        self.diag.count("frames_in")
        if self._rectifier is None or self._pending:  # queue behind held frames to keep the order
            self._hold(msg, transport)
        else:
            self._rectify_and_publish(msg, transport)

    def _on_arrival(self, msg, transport: str) -> None:
        """Frames missing from the stream (the camera or the transport lost them: this node never had
        them, so they are ``missing_frames``, not a ``dropped_*`` count): gaps in the stamps against
        the stream's period, which :class:`FrameClock` learns from the first intervals; the gaps among
        those are counted once it has."""
        if transport != (self._transport or transport):
            return
        clock, stamp_ns = self._frame_clock, stamp_ns_of(msg.header)
        last = clock.last_stamp_ns
        if last is not None and not -BREAK_BACK_S * 1e9 <= stamp_ns - last <= BREAK_FORWARD_S * 1e9:
            self.diag.problem("WARN", f"stamps jumped {(stamp_ns - last) * 1e-9:+.2f} s: a replay starting over or "
                                      "a new stream (not counted as missing frames)", "stream_breaks")
            clock.last_stamp_ns = last = None
        if clock.check(stamp_ns) != "ok" or last is None:
            return
        gaps_ns = [stamp_ns - last]
        if len(self._learning_ns) < LEARN_INTERVALS:
            self._learning_ns.append(stamp_ns - last)
            if len(self._learning_ns) < LEARN_INTERVALS:
                return
            gaps_ns = self._learning_ns
        missing = sum(max(0, round(dt / clock.period_ns) - 1) for dt in gaps_ns)
        if missing:
            self.diag.count("missing_frames", missing)
            self.diag.problem("WARN", f"{missing} frame(s) missing before stamp {stamp_ns} "
                                      f"(period {clock.period_ns / 1e6:.1f} ms): lost by (or paused in) the camera, on the way "
                                      "or while this process stalled", "gaps")

    def _on_behind(self, msg) -> None:
        self.diag.problem("WARN", f"frame {stamp_ns_of(msg.header)} dropped: behind the input (this node, or the executor "
                                  "it shares, is too slow)", "dropped_behind")

    def close(self) -> None:
        """At shutdown: frames still waiting are counted as dropped (never lost silently)."""
        if waiting := sum(inbox.discard() for inbox in self._inboxes) + len(self._pending):
            self.diag.count("dropped_at_shutdown", waiting)
        self._pending.clear()

    def _hold(self, msg, transport: str) -> None:
        """Keep the latest frames until the calibration arrives (across processes a frame can beat it)."""
        self._pending.append((msg, transport, time.monotonic()))
        if len(self._pending) > self.max_pending_frames:
            self._pending.popleft()
            self.diag.problem("WARN", f"frame dropped: waiting for camera_info on {self._info_topic} "
                                      f"(holding the latest {self.max_pending_frames})", "dropped_no_camera_info")
        self.diag.set("pending_frames", len(self._pending))

    def _rectify_and_publish(self, msg, transport: str) -> None:
        t0 = time.perf_counter()
        try:
            img = self._decode(msg, transport)
        except UnsupportedEncodingError as exc:
            self.diag.problem("WARN", f"frame dropped: {exc}", "dropped_bad_encoding")
            return
        except ImageDecodeError as exc:
            self.diag.problem("WARN", f"frame dropped: {exc}", "dropped_undecodable")
            return
        t1 = time.perf_counter()
        try:
            rect = self._rectifier.rectify(img)
        except ImageSizeError as exc:
            self.diag.problem("WARN", f"frame dropped: {exc}", "dropped_size_mismatch")
            return
        t2 = time.perf_counter()
        self._pub.publish(image_to_msg(msg.header, rect, self.output_encoding))
        self.diag.count("frames_out")
        self.diag.set("decode_ms", 1e3 * (t1 - t0))
        self.diag.set("remap_ms", 1e3 * (t2 - t1))

    # -- status ----------------------------------------------------------------------------
    def _refresh_state(self) -> None:
        """Output rate and condition (a fault's WARN outlasts it by PROBLEM_HOLD_S; the counters keep the history)."""
        now, frames = time.monotonic(), self.diag.counters.get("frames_out", 0)
        self.diag.set("rate_hz", (frames - self._rate_mark[1]) / max(now - self._rate_mark[0], 1e-9))
        self._rate_mark = (now, frames)
        if self._rectifier is None:
            self.diag.state("WARN", f"waiting for camera_info on {self._info_topic}")
        else:
            self.diag.state("OK", "rectifying")


def main(args=None) -> int:
    return node_main("undistort", Undistort, args)


if __name__ == "__main__":
    sys.exit(main())

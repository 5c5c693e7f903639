"""What a viewer takes from the graph and publishes: the component of the ``overlay`` and ``console`` nodes.

:class:`GraphView` takes ``camera/image_rect``, ``tracks``, ``displacement``, ``drift``,
``modes``, ``modes/json``, ``/diagnostics`` and ``/bladevib/points`` in batches (taps outside
the executor, handed by reference in one process) and publishes ``overlay/compressed``,
``overlay/markers``, ``plot/displacement``, ``plot/confidence``, ``plot/modes`` and the
graph's health on ``/diagnostics``; it hands what it decoded to a :class:`ViewListener`.
"""
from __future__ import annotations

import json
import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Protocol

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Point, Vector3Stamped
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CompressedImage, Image, JointState, PointCloud2
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import ImageMarker

from bladevib_ros.core.types import DisplacementFrame, PointsConfig, TrackFrame
from bladevib_ros.errors import InputError
from bladevib_ros.io.images import ImageDecodeError, image_to_array, to_mono8
from bladevib_ros.io.points import load_points
from bladevib_ros.nodes.common import PUBLISHER_DEPTH, Diagnostics, LeanNode, declare
from bladevib_ros.nodes.inbox import Tap
from bladevib_ros.nodes.messages import cdr_stamp_ns, msg_to_displacement, msg_to_modes, msg_to_tracks, stamp_ns_of
from bladevib_ros.nodes.points_topic import PointsUpdates
from bladevib_ros.report.overlay import OverlayStyle, confidence_colour, draw_overlay, encode_jpeg

DRAIN_HZ = 10.0  # the taps are taken this often (the console's traces and click latency follow it)
DIAGNOSTICS_TURNS = 10  # the node's /diagnostics every this many turns (1 s)
IMAGES_KEPT = 15  # images waiting for their tracks (0.25 s at 60 fps)
# (topic, type, depth): what the view takes per turn (0.1 s at 60 fps fits in 100)
TAPPED = (("camera/image_rect", Image, IMAGES_KEPT), ("tracks", PointCloud2, 100), ("displacement", PointCloud2, 100),
          ("drift", Vector3Stamped, 100), ("modes", PointCloud2, 10), ("modes/json", String, 10),
          ("/diagnostics", DiagnosticArray, 100))
LEVEL_NAMES = {DiagnosticStatus.OK: "OK", DiagnosticStatus.WARN: "WARN", DiagnosticStatus.ERROR: "ERROR",
               DiagnosticStatus.STALE: "STALE"}


class ViewListener(Protocol):
    """What the web console (:class:`~bladevib_ros.web.console_state.ConsoleState`) takes from a view."""

    def wants_frames(self) -> bool: ...
    def set_applied(self, points: PointsConfig) -> None: ...
    def set_image_size(self, width: int, height: int) -> None: ...
    def set_tracks(self, stamp_ns: int, x_px, y_px, valid) -> None: ...
    def add_displacement(self, frame: DisplacementFrame) -> None: ...
    def set_drift(self, drift_x_px: float, drift_y_px: float, mm_per_px: float) -> None: ...
    def set_frame(self, jpeg: bytes, stamp_ns: int) -> None: ...
    def set_status(self, node: str, level: str, message: str, values: dict[str, str]) -> None: ...
    def set_modes(self, doc: dict) -> None: ...


@dataclass(frozen=True)
class ViewSettings:
    points_file: str
    rate_hz: float
    style: OverlayStyle


def declare_view(node: LeanNode) -> ViewSettings:
    """The view's parameters, declared on ``node``."""
    points_file = declare(node, "points_file", "", "points.yaml with the monitoring points")
    rate_hz = declare(node, "rate_hz", 5.0, "overlay images per second (at most)", min_value=0.1, max_value=120.0)
    width = declare(node, "width_px", 640, "width of the overlay image (aspect ratio kept)", min_value=64, max_value=4096)
    quality = declare(node, "jpeg_quality", 80, "JPEG quality of the overlay", min_value=10, max_value=100)
    return ViewSettings(points_file, rate_hz, OverlayStyle(width_px=width, jpeg_quality=quality))


class GraphView:
    """Draws the overlay at ``rate_hz``, republishes the graph's numbers as plottable messages.

    ``overlay/compressed`` (sensor_msgs/CompressedImage, ``format`` "jpeg"): the rectified frame
    ``width_px`` wide with the points drawn, header of the image. ``overlay/markers``
    (visualization_msgs/ImageMarker, POINTS, one per point in full-resolution rectified pixels,
    coloured by confidence, same header and rate) for viewers that annotate
    ``camera/image_rect`` themselves. ``plot/displacement`` (sensor_msgs/JointState, per
    displacement message, sent in bursts at ``DRAIN_HZ``): ``name`` = ``<id>_dx_mm``,
    ``<id>_dy_mm`` per blade point, ``position`` = the values (NaN where not valid).
    ``plot/confidence`` (per tracks message): ``name`` = point ids, ``position`` = 0..1.
    ``plot/modes`` (per window): ``mode<k>_frequency_hz``, ``mode<k>_frequency_std_hz``,
    ``mode<k>_damping_ratio``, ``mode<k>_damping_std`` (k = 1.. by frequency). ``/diagnostics``:
    the highest level of the other nodes' reports, message = their WARN/ERROR messages
    (``alarms`` value), ``alarm_count``.

    A viewer costs the graph as little as it can: its node has one timer in the executor (the
    turn, which also answers the node's services and publishes its diagnostics), the taps
    hold messages by reference (images from another process serialised, until one is drawn),
    and what nobody takes is not made: a frame is drawn only when
    ``overlay/compressed`` has a subscriber or the listener ``wants_frames()``, markers and
    the per-message plots only when subscribed.
    """

    def __init__(self, node: LeanNode, settings: ViewSettings, listener: ViewListener | None = None):
        if not settings.points_file:
            raise InputError(f"{node.get_name()}: parameter points_file is required")
        self.points = load_points(settings.points_file)
        self.listener = listener
        self._node, self._rate_hz, self._style = node, settings.rate_hz, settings.style
        self.diag = Diagnostics(node, period_s=None)
        self._images: deque[Image | bytes] = deque(maxlen=IMAGES_KEPT)  # bytes: serialised, from another process
        self._image_size: tuple[int, int] | None = None
        self._tracks: TrackFrame | None = None  # the newest, for the overlay
        self._drawn_ns: int | None = None  # the stamp of the last overlay (a stopped stream is not drawn again)
        self._mm_per_px = math.nan
        self._others: dict[str, DiagnosticStatus] = {}
        self._turns = 0
        self._next_overlay_s = 0.0
        self._pub_overlay = node.create_publisher(CompressedImage, "overlay/compressed", PUBLISHER_DEPTH)
        self._pub_markers = node.create_publisher(ImageMarker, "overlay/markers", PUBLISHER_DEPTH)
        self._pub_disp = node.create_publisher(JointState, "plot/displacement", PUBLISHER_DEPTH)
        self._pub_conf = node.create_publisher(JointState, "plot/confidence", PUBLISHER_DEPTH)
        self._pub_modes = node.create_publisher(JointState, "plot/modes", PUBLISHER_DEPTH)
        self._tap = LeanNode(f"{node.get_name()}_tap", context=node.context, start_parameter_services=False,
                             enable_rosout=False, poll_services=False)
        self._taps = {topic: Tap(self._tap, msg_type, topic, depth) for topic, msg_type, depth in TAPPED}
        self._updates = PointsUpdates(self._tap, lambda text: self.diag.problem("WARN", text, "bad_points_changes"))
        node.create_timer(1.0 / DRAIN_HZ, self._turn)
        self.diag.state("OK", "waiting for camera/image_rect and tracks")

    def close(self) -> None:
        self._tap.destroy_node()

    def _turn(self) -> None:
        """What the taps took since the last turn, oldest first; then the overlay of the newest tracks."""
        self._node.serve_requests()
        self._turns += 1
        if self._turns % DIAGNOSTICS_TURNS == 0:
            self.diag.publish()
        for msg in self._taps["/diagnostics"].take():
            self._on_diagnostics(msg)
        for msg in self._taps["modes"].take():
            self._on_modes(msg)
        for msg in self._taps["modes/json"].take():
            self._on_modes_json(msg)
        self._updates.poll()
        if drift := self._taps["drift"].take(newest_only=True):
            self._on_drift(drift[-1])
        for image in self._taps["camera/image_rect"].take(serialised=True):
            self._images.append(image)
            if not isinstance(image, bytes):
                self._image_size = (int(image.width), int(image.height))
        tracks = self._taps["tracks"].take()
        for msg in tracks:
            self._on_tracks(msg)
        for msg in self._taps["displacement"].take():
            self._on_displacement(msg)
        if tracks and (newest := self._decode_tracks(tracks[-1])) is not None:
            self._tracks = newest
            if self.listener is not None:
                self._feed(newest)
        new = self._tracks is not None and self._tracks.stamp_ns != self._drawn_ns
        if new and time.monotonic() >= self._next_overlay_s:
            self._overlay(self._tracks)

    def _on_tracks(self, msg: PointCloud2) -> None:
        self.diag.count("frames")
        if (changed := self._updates.take(stamp_ns_of(msg.header))) is not None:
            self.points = changed
        if self._pub_conf.get_subscription_count() and (tracks := self._decode_tracks(msg)) is not None:
            self._pub_conf.publish(JointState(header=msg.header, name=self.points.ids,
                                              position=[float(c) for c in tracks.confidence]))

    def _decode_tracks(self, msg: PointCloud2) -> TrackFrame | None:
        """The tracks (None if they do not fit the points)."""
        try:
            tracks = msg_to_tracks(msg)
        except ValueError as exc:
            self.diag.problem("WARN", f"tracks ignored: {exc}", "bad_tracks")
            return None
        if len(tracks.x) != len(self.points.points):
            self.diag.problem("WARN", f"tracks of {len(tracks.x)} points, points.yaml has {len(self.points.points)}",
                              "bad_tracks")
            return None
        return tracks

    def _feed(self, tracks: TrackFrame) -> None:
        self.listener.set_applied(self.points)
        if self._image_size is not None:
            self.listener.set_image_size(*self._image_size)
        self.listener.set_tracks(tracks.stamp_ns, tracks.x, tracks.y, tracks.valid)

    def _overlay(self, tracks: TrackFrame) -> None:
        """The overlay and markers of ``tracks``, when wanted and its image is kept."""
        want_jpeg = self._pub_overlay.get_subscription_count() > 0 or (
            self.listener is not None and self.listener.wants_frames())
        want_markers = self._pub_markers.get_subscription_count() > 0
        if not (want_jpeg or want_markers):
            return
        image = next((m for m in reversed(self._images) if _stamp_ns(m) == tracks.stamp_ns), None)
        if image is None:
            return
        if isinstance(image, bytes):
            image = deserialize_message(image, Image)
            self._image_size = (int(image.width), int(image.height))
        self._next_overlay_s, self._drawn_ns = time.monotonic() + 1.0 / self._rate_hz, tracks.stamp_ns
        if want_jpeg:
            self._draw(image, tracks)
        if not want_markers:
            return
        colours = [confidence_colour(float(c)) for c in tracks.confidence]
        self._pub_markers.publish(ImageMarker(
            header=image.header, ns="bladevib", id=0, type=ImageMarker.POINTS, action=ImageMarker.ADD, scale=6.0,
            points=[Point(x=float(x), y=float(y)) for x, y in zip(tracks.x, tracks.y)],
            outline_colors=[ColorRGBA(r=c[2] / 255, g=c[1] / 255, b=c[0] / 255, a=1.0) for c in colours]))

    def _draw(self, image: Image, tracks: TrackFrame) -> None:
        t0 = time.perf_counter()
        try:
            grey = to_mono8(image_to_array(image), image.encoding.lower())
        except ImageDecodeError as exc:
            self.diag.problem("WARN", f"image not drawn: {exc}", "bad_images")
            return
        jpeg = encode_jpeg(draw_overlay(grey, self.points, tracks, self._mm_per_px, self._style), self._style.jpeg_quality)
        self._pub_overlay.publish(CompressedImage(header=image.header, format="jpeg", data=jpeg))
        if self.listener is not None:
            self.listener.set_frame(jpeg, stamp_ns_of(image.header))
        self.diag.count("published")
        self.diag.set("overlay_ms", 1e3 * (time.perf_counter() - t0))

    def _on_drift(self, msg: Vector3Stamped) -> None:
        self._mm_per_px = float(msg.vector.z)
        if self.listener is not None:
            self.listener.set_drift(msg.vector.x, msg.vector.y, msg.vector.z)

    def _on_displacement(self, msg: PointCloud2) -> None:
        plotted = self._pub_disp.get_subscription_count() > 0
        if self.listener is None and not plotted:
            return
        try:
            frame = msg_to_displacement(msg, self.points.ids)
        except (ValueError, IndexError) as exc:
            self.diag.problem("WARN", f"displacement ignored: {exc}", "bad_displacement")
            return
        if self.listener is not None:
            self.listener.add_displacement(frame)
        if plotted:
            names, values = [], []
            for pid, dx, dy, ok in zip(frame.ids, frame.dx_mm, frame.dy_mm, frame.valid):
                names += [f"{pid}_dx_mm", f"{pid}_dy_mm"]
                values += [float(dx), float(dy)] if ok else [math.nan, math.nan]
            self._pub_disp.publish(JointState(header=msg.header, name=names, position=values))

    def _on_modes(self, msg: PointCloud2) -> None:
        try:
            modes = msg_to_modes(msg)
        except ValueError as exc:
            self.diag.problem("WARN", f"modes ignored: {exc}", "bad_modes")
            return
        names, values = [], []
        for k, md in enumerate(modes, 1):
            f, z = float(md["frequency_hz"]), float(md["damping_ratio"])
            names += [f"mode{k}_frequency_hz", f"mode{k}_frequency_std_hz", f"mode{k}_damping_ratio", f"mode{k}_damping_std"]
            values += [f, f * float(md["frequency_cov"]), z, z * float(md["damping_cov"])]
        self._pub_modes.publish(JointState(header=msg.header, name=names, position=values))

    def _on_modes_json(self, msg: String) -> None:
        if self.listener is None:
            return
        try:
            doc = json.loads(msg.data)
        except ValueError as exc:
            self.diag.problem("WARN", f"modes/json ignored: {exc}", "bad_modes")
            return
        if isinstance(doc, dict):
            self.listener.set_modes(doc)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name != self.diag.name:
                self._others[status.name] = status
                if self.listener is not None:
                    self.listener.set_status(status.name, LEVEL_NAMES.get(status.level, "WARN"), status.message,
                                             {kv.key: kv.value for kv in status.values})
        alarms = [f"{s.name}: {s.message}" for s in self._others.values()
                  if s.level in (DiagnosticStatus.WARN, DiagnosticStatus.ERROR)]
        worst = max((s.level for s in self._others.values() if s.level != DiagnosticStatus.STALE),
                    default=DiagnosticStatus.OK)
        self.diag.set("alarms", "; ".join(alarms) or "none")
        self.diag.set("alarm_count", len(alarms))
        self.diag.state(LEVEL_NAMES.get(worst, "WARN"), "; ".join(alarms) or f"{len(self._others)} nodes OK")


def _stamp_ns(image: Image | bytes) -> int:
    return cdr_stamp_ns(image) if isinstance(image, bytes) else stamp_ns_of(image.header)

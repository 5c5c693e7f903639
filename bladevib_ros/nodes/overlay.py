"""``overlay``: what a viewer (Foxglove, PlotJuggler, rqt) shows of the graph.

Subscribes (sensor-data QoS) ``camera/image_rect``, ``tracks``, ``displacement``, ``drift``,
``modes``, ``/diagnostics`` and ``/bladevib/points`` (:mod:`bladevib_ros.nodes.points_topic`).
Publishes (reliable) ``overlay/compressed`` (jpeg, at most ``rate_hz``, points drawn by
:mod:`bladevib_ros.report.overlay`), ``overlay/markers`` (ImageMarker, rectified px),
``plot/displacement``, ``plot/confidence``, ``plot/modes`` (JointState) and the graph's
health summary on ``/diagnostics`` (:class:`OverlayNode`).
"""
from __future__ import annotations

import math
import sys
import time
from collections import deque

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Point, Vector3Stamped
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CompressedImage, Image, JointState, PointCloud2
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import ImageMarker

from bladevib_ros.errors import InputError
from bladevib_ros.io.images import ImageDecodeError, image_to_array, to_mono8
from bladevib_ros.io.points import load_points
from bladevib_ros.nodes.common import PUBLISHER_DEPTH, SENSOR_QOS, Diagnostics, LeanNode, declare, take_delivered
from bladevib_ros.nodes.entry import node_main
from bladevib_ros.nodes.messages import msg_to_displacement, msg_to_tracks, stamp_ns_of
from bladevib_ros.nodes.messages import msg_to_modes
from bladevib_ros.nodes.points_topic import PointsUpdates
from bladevib_ros.report.overlay import OverlayStyle, confidence_colour, draw_overlay, encode_jpeg

IMAGES_KEPT = 15  # images waiting for their tracks (0.25 s at 60 fps)
DRAIN_HZ = 10.0  # the tapped topics are taken this often (the console's traces and click latency follow it)
# (topic, type, queue depth): what the overlay takes per frame, drained at DRAIN_HZ (0.1 s at 60 fps fits)
TAPPED = (("camera/image_rect", Image, IMAGES_KEPT), ("tracks", PointCloud2, 100), ("displacement", PointCloud2, 100),
          ("drift", Vector3Stamped, 100))
LEVEL_NAMES = {DiagnosticStatus.OK: "OK", DiagnosticStatus.WARN: "WARN", DiagnosticStatus.ERROR: "ERROR",
               DiagnosticStatus.STALE: "STALE"}


def _qos(depth: int) -> QoSProfile:
    return QoSProfile(history=SENSOR_QOS.history, depth=depth, reliability=SENSOR_QOS.reliability,
                      durability=SENSOR_QOS.durability)


class OverlayNode(LeanNode):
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
    (``alarms`` value), ``alarm_count``. The drift estimate is the drift compensator's ``drift``
    and the typed modes the modal identifier's ``modes``, plottable as they are.
    """

    def __init__(self, name: str = "overlay", **kwargs):
        # no parameter services: nothing here is set at run time, and each node's seven services are
        # waitables that the one-process executor rebuilds into its wait set at every turn
        super().__init__(name, start_parameter_services=False, **kwargs)
        points_file = declare(self, "points_file", "", "points.yaml with the monitoring points")
        self.rate_hz = declare(self, "rate_hz", 5.0, "overlay images per second (at most)", min_value=0.1, max_value=120.0)
        width = declare(self, "width_px", 640, "width of the overlay image (aspect ratio kept)", min_value=64, max_value=4096)
        quality = declare(self, "jpeg_quality", 80, "JPEG quality of the overlay", min_value=10, max_value=100)
        self.declare_more()
        if not points_file:
            raise InputError(f"{name}: parameter points_file is required")
        self.points = load_points(points_file)
        self.style = OverlayStyle(width_px=width, jpeg_quality=quality)
        self.diag = Diagnostics(self)
        self._images: deque[tuple[int, Image]] = deque(maxlen=IMAGES_KEPT)
        self._mm_per_px = math.nan
        self._image_size: tuple[int, int] | None = None
        self._others: dict[str, DiagnosticStatus] = {}
        self._updates = PointsUpdates(self, lambda text: self.diag.problem("WARN", text, "bad_points_changes"))
        self._pub_overlay = self.create_publisher(CompressedImage, "overlay/compressed", PUBLISHER_DEPTH)
        self._pub_markers = self.create_publisher(ImageMarker, "overlay/markers", PUBLISHER_DEPTH)
        self._pub_disp = self.create_publisher(JointState, "plot/displacement", PUBLISHER_DEPTH)
        self._pub_conf = self.create_publisher(JointState, "plot/confidence", PUBLISHER_DEPTH)
        self._pub_modes = self.create_publisher(JointState, "plot/modes", PUBLISHER_DEPTH)
        # The per-frame topics are taken by a node that is in no executor, and drained at DRAIN_HZ: as
        # callbacks, four more executor turns per frame cost the one-process graph more than the work itself.
        self._tap = LeanNode(f"{name}_tap", context=self.context, start_parameter_services=False, enable_rosout=False)
        self._taps = {topic: self._tap.create_subscription(msg_type, topic, lambda _: None, _qos(depth))
                      for topic, msg_type, depth in TAPPED}
        self._next_overlay_s = 0.0
        self.create_timer(1.0 / DRAIN_HZ, self._drain)
        self.create_subscription(PointCloud2, "modes", self._on_modes, SENSOR_QOS)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, SENSOR_QOS)
        self.diag.state("OK", "waiting for camera/image_rect and tracks")

    def declare_more(self) -> None:
        """A subclass's own parameters, declared with the overlay's (before any file is read or topic made)."""

    def _drain(self) -> None:
        """What the tapped topics delivered since the last turn, oldest first; then the overlay of the newest tracks."""
        for msg in take_delivered(self._taps["drift"]):
            self._on_drift(msg)
        for msg in take_delivered(self._taps["camera/image_rect"]):
            self._on_image(msg)
        newest = None
        for msg in take_delivered(self._taps["tracks"]):
            newest = self._on_tracks(msg) or newest
        for msg in take_delivered(self._taps["displacement"]):
            self._on_displacement(msg)
        if newest is not None and time.monotonic() >= self._next_overlay_s:
            image = next((m for s, m in reversed(self._images) if s == newest.stamp_ns), None)
            if image is not None:
                self._next_overlay_s = time.monotonic() + 1.0 / self.rate_hz
                self._draw(image, newest)

    def destroy_node(self):
        self._tap.destroy_node()
        return super().destroy_node()

    def _on_image(self, msg: Image) -> None:
        self._images.append((stamp_ns_of(msg.header), msg))  # decoded only when drawn
        self._image_size = (int(msg.width), int(msg.height))

    def _on_drift(self, msg: Vector3Stamped) -> None:
        self._mm_per_px = float(msg.vector.z)
        self.on_drift(msg.vector.x, msg.vector.y, msg.vector.z)

    def _on_tracks(self, msg: PointCloud2):
        """The decoded tracks (None if they do not fit the points)."""
        try:
            tracks = msg_to_tracks(msg)
        except ValueError as exc:
            self.diag.problem("WARN", f"tracks ignored: {exc}", "bad_tracks")
            return None
        if (changed := self._updates.take(tracks.stamp_ns)) is not None:
            self.points = changed
        self.on_tracks(tracks, image_size=self._image_size)
        if len(tracks.x) != len(self.points.points):
            self.diag.problem("WARN", f"tracks of {len(tracks.x)} points, points.yaml has {len(self.points.points)}",
                              "bad_tracks")
            return None
        self._pub_conf.publish(JointState(header=msg.header, name=self.points.ids, position=[float(c) for c in tracks.confidence]))
        return tracks

    def _draw(self, image: Image, tracks) -> None:
        t0 = time.perf_counter()
        try:
            grey = to_mono8(image_to_array(image), image.encoding.lower())
        except ImageDecodeError as exc:
            self.diag.problem("WARN", f"image not drawn: {exc}", "bad_images")
            return
        jpeg = encode_jpeg(draw_overlay(grey, self.points, tracks, self._mm_per_px, self.style), self.style.jpeg_quality)
        self._pub_overlay.publish(CompressedImage(header=image.header, format="jpeg", data=jpeg))
        self.on_overlay(jpeg, stamp_ns_of(image.header))
        colours = [confidence_colour(float(c)) for c in tracks.confidence]
        self._pub_markers.publish(ImageMarker(
            header=image.header, ns="bladevib", id=0, type=ImageMarker.POINTS, action=ImageMarker.ADD, scale=6.0,
            points=[Point(x=float(x), y=float(y)) for x, y in zip(tracks.x, tracks.y)],
            outline_colors=[ColorRGBA(r=c[2] / 255, g=c[1] / 255, b=c[0] / 255, a=1.0) for c in colours]))
        self.diag.count("published")  # the graph's health line counts it
        self.diag.set("overlay_ms", 1e3 * (time.perf_counter() - t0))

    def _on_displacement(self, msg: PointCloud2) -> None:
        try:
            frame = msg_to_displacement(msg, self.points.ids)
        except (ValueError, IndexError) as exc:
            self.diag.problem("WARN", f"displacement ignored: {exc}", "bad_displacement")
            return
        self.on_displacement(frame)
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

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name != self.diag.name:
                self._others[status.name] = status
                self.on_status(status)
        alarms = [f"{s.name}: {s.message}" for s in self._others.values()
                  if s.level in (DiagnosticStatus.WARN, DiagnosticStatus.ERROR)]
        worst = max((s.level for s in self._others.values() if s.level != DiagnosticStatus.STALE),
                    default=DiagnosticStatus.OK)
        self.diag.set("alarms", "; ".join(alarms) or "none")
        self.diag.set("alarm_count", len(alarms))
        self.diag.state(LEVEL_NAMES.get(worst, "WARN"), "; ".join(alarms) or f"{len(self._others)} nodes OK")

    # what a subclass (the web console) takes from the same messages; here nothing
    def on_tracks(self, tracks, image_size: tuple[int, int] | None) -> None:
        pass

    def on_displacement(self, frame) -> None:
        pass

    def on_drift(self, drift_x_px: float, drift_y_px: float, mm_per_px: float) -> None:
        pass

    def on_overlay(self, jpeg: bytes, stamp_ns: int) -> None:
        pass

    def on_status(self, status: DiagnosticStatus) -> None:
        pass


def main(args=None) -> int:
    return node_main("overlay", OverlayNode, args)


if __name__ == "__main__":
    sys.exit(main())

"""``console``: the live web console of the graph (docs/nodes/console.md).

Subscribes (sensor-data QoS)
    ``overlay/compressed`` (the frame), ``tracks`` (newest stamp and positions), ``displacement``, ``drift``,
    ``modes/json``, ``camera/camera_info`` (image size), ``/diagnostics`` (alarms, telemetry state),
    ``/bladevib/points`` (changes, applied at their stamp).
Publishes
    ``/bladevib/points`` (std_msgs/String, reliable, transient local): one message per click, the
    whole points.yaml plus ``from_stamp_ns`` = newest tracks stamp + ``lead_s``
    (:mod:`bladevib_ros.nodes.points_topic`), so that a bag recorded with it replays the same.
Parameters: ``points_file``, ``host`` (127.0.0.1), ``port`` (0 = free), ``token`` ('' = one is
made when ``host`` is not 127.0.0.1), ``lead_s``. Prints ``console: http://HOST:PORT/[?token=...]``
on stdout when it serves (interfaces §9).
"""
from __future__ import annotations

import json
import secrets
import sys
import threading

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from sensor_msgs.msg import CameraInfo, CompressedImage, PointCloud2
from std_msgs.msg import String

from bladevib_ros.errors import InputError
from bladevib_ros.io.points import load_points
from bladevib_ros.nodes.common import SENSOR_QOS, Diagnostics, LeanNode, declare
from bladevib_ros.nodes.entry import node_main
from bladevib_ros.nodes.messages import msg_to_displacement, msg_to_tracks, stamp_ns_of
from bladevib_ros.nodes.overlay import LEVEL_NAMES
from bladevib_ros.nodes.points_topic import PointsUpdates, change_text, make_publisher
from bladevib_ros.web.console_server import address_line, make_server
from bladevib_ros.web.console_state import ConsoleState

LOCAL_HOST = "127.0.0.1"


class ConsoleNode(LeanNode):
    """Feeds a :class:`ConsoleState` from the topics and serves it; a click becomes a points change."""

    def __init__(self, **kwargs):
        super().__init__("console", **kwargs)
        points_file = declare(self, "points_file", "", "points.yaml with the monitoring points")
        host = declare(self, "host", LOCAL_HOST, "address to serve on; another than 127.0.0.1 needs the token")
        port = declare(self, "port", 0, "port to serve on (0 = a free one)", min_value=0, max_value=65535)
        token = declare(self, "token", "", "access token ('' = none on 127.0.0.1, a random one elsewhere)")
        self.lead_ns = round(1e9 * declare(self, "lead_s", 0.2, "a click applies from the newest tracked frame + this "
                                           "(the frames already on their way keep the old points)",
                                           min_value=0.0, max_value=10.0))
        if not points_file:
            raise InputError("console: parameter points_file is required")
        self.state = ConsoleState(load_points(points_file))
        self.diag = Diagnostics(self)
        self._click_lock = threading.Lock()
        self._pub_points = make_publisher(self)
        self._updates = PointsUpdates(self, lambda text: self.diag.problem("WARN", text, "bad_points_changes"))
        self.create_subscription(CompressedImage, "overlay/compressed", self._on_overlay, SENSOR_QOS)
        self.create_subscription(PointCloud2, "tracks", self._on_tracks, SENSOR_QOS)
        self.create_subscription(PointCloud2, "displacement", self._on_displacement, SENSOR_QOS)
        self.create_subscription(Vector3Stamped, "drift", lambda m: self.state.set_drift(m.vector.x, m.vector.y, m.vector.z),
                                 SENSOR_QOS)
        self.create_subscription(String, "modes/json", self._on_modes, SENSOR_QOS)
        self.create_subscription(CameraInfo, "camera/camera_info", lambda m: self.state.set_image_size(m.width, m.height),
                                 SENSOR_QOS)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, SENSOR_QOS)
        self.token = token or ("" if host == LOCAL_HOST else secrets.token_urlsafe(16))
        self._stop = threading.Event()
        self._server = make_server(self.state, self._on_click, self._stop, host, port, self.token)
        self._thread = threading.Thread(target=self._server.serve_forever, name="console-http", daemon=True)
        self._thread.start()
        print(address_line(self._server, self.token), flush=True)
        self.diag.state("OK", "serving")

    def _on_overlay(self, msg: CompressedImage) -> None:
        self.state.set_frame(bytes(msg.data), stamp_ns_of(msg.header))

    def _on_tracks(self, msg: PointCloud2) -> None:
        try:
            tracks = msg_to_tracks(msg)
        except ValueError as exc:
            self.diag.problem("WARN", f"tracks ignored: {exc}", "bad_tracks")
            return
        self.state.set_tracks(tracks.stamp_ns, tracks.x, tracks.y, tracks.valid)

    def _on_displacement(self, msg: PointCloud2) -> None:
        stamp_ns = stamp_ns_of(msg.header)
        if (changed := self._updates.take(stamp_ns)) is not None:
            self.state.set_applied(changed)
        try:
            frame = msg_to_displacement(msg, self.state.applied.ids)
        except (ValueError, IndexError) as exc:
            self.diag.problem("WARN", f"displacement ignored: {exc}", "bad_displacement")
            return
        self.state.add_displacement(frame)
        self.diag.count("samples")

    def _on_modes(self, msg: String) -> None:
        try:
            doc = json.loads(msg.data)
        except ValueError as exc:
            self.diag.problem("WARN", f"modes/json ignored: {exc}", "bad_modes")
            return
        if isinstance(doc, dict):
            self.state.set_modes(doc)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            if s.name != self.diag.name:
                self.state.set_status(s.name, LEVEL_NAMES.get(s.level, "WARN"), s.message,
                                      {kv.key: kv.value for kv in s.values})

    def _on_click(self, x, y, role) -> str:
        """From the web server's thread: validate, publish the change, return the new point's id."""
        with self._click_lock:
            points, from_ns = self.state.add_point(x, y, role, self.lead_ns)
            self._pub_points.publish(String(data=change_text(points, from_ns)))
        self.diag.count("points_added")
        self.get_logger().info(f"point {points.points[-1].id} added at ({x:.1f}, {y:.1f}) from stamp {from_ns}")
        return points.points[-1].id

    def close(self) -> None:
        self._stop.set()
        self._server.shutdown()
        self._server.server_close()


def main(args=None) -> int:
    return node_main("console", ConsoleNode, args)


if __name__ == "__main__":
    sys.exit(main())

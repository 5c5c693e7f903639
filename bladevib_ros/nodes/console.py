"""``console``: the overlay node plus the live web console (docs/nodes/console.md).

Everything :class:`~bladevib_ros.nodes.overlay.OverlayNode` subscribes and publishes (one
node, so messages are taken once), plus ``modes/json`` in and ``/bladevib/points`` out
(std_msgs/String, reliable, transient local): per click the whole points.yaml with
``from_stamp_ns`` = newest tracks stamp + ``lead_s`` (:mod:`bladevib_ros.nodes.points_topic`).
Parameters besides the overlay's: ``host`` (127.0.0.1), ``port`` (0 = free), ``token``
('' = one is made when ``host`` is not 127.0.0.1), ``lead_s`` (s). Prints
``console: http://HOST:PORT/[?token=...]`` on stdout when it serves (interfaces §9).
"""
from __future__ import annotations

import json
import secrets
import sys
import threading

from std_msgs.msg import String

from bladevib_ros.nodes.common import SENSOR_QOS, declare
from bladevib_ros.nodes.entry import node_main
from bladevib_ros.nodes.overlay import LEVEL_NAMES, OverlayNode
from bladevib_ros.nodes.points_topic import change_text, make_publisher
from bladevib_ros.web.console_server import address_line, make_server
from bladevib_ros.web.console_state import ConsoleState

LOCAL_HOST = "127.0.0.1"


class ConsoleNode(OverlayNode):
    """The overlay, feeding a :class:`ConsoleState` that it serves; a click becomes a points change."""

    def __init__(self, **kwargs):
        super().__init__("console", **kwargs)
        host, port, token = self._host, self._port, self._token
        self.state = ConsoleState(self.points)
        self._click_lock = threading.Lock()
        self._pub_points = make_publisher(self)
        self.create_subscription(String, "modes/json", self._on_modes_json, SENSOR_QOS)
        self.token = token or ("" if host == LOCAL_HOST else secrets.token_urlsafe(16))
        self._stop = threading.Event()
        self._server = make_server(self.state, self._on_click, self._stop, host, port, self.token)
        self._thread = threading.Thread(target=self._server.serve_forever, name="console-http", daemon=True)
        self._thread.start()
        print(address_line(self._server, self.token), flush=True)

    def declare_more(self) -> None:
        self._host = declare(self, "host", LOCAL_HOST, "address to serve on; another than 127.0.0.1 needs the token")
        self._port = declare(self, "port", 0, "port to serve on (0 = a free one)", min_value=0, max_value=65535)
        self._token = declare(self, "token", "", "access token ('' = none on 127.0.0.1, a random one elsewhere)")
        self.lead_ns = round(1e9 * declare(self, "lead_s", 0.1, "a click applies from the newest tracked frame + this "
                                           "(the frames already on their way keep the old points)",
                                           min_value=0.0, max_value=10.0))

    # ---- from the overlay's messages ----
    def on_tracks(self, tracks, image_size) -> None:
        self.state.set_applied(self.points)
        if image_size is not None:
            self.state.set_image_size(*image_size)
        self.state.set_tracks(tracks.stamp_ns, tracks.x, tracks.y, tracks.valid)

    def on_displacement(self, frame) -> None:
        self.state.add_displacement(frame)

    def on_drift(self, drift_x_px, drift_y_px, mm_per_px) -> None:
        self.state.set_drift(drift_x_px, drift_y_px, mm_per_px)

    def on_overlay(self, jpeg, stamp_ns) -> None:
        self.state.set_frame(jpeg, stamp_ns)

    def on_status(self, status) -> None:
        self.state.set_status(status.name, LEVEL_NAMES.get(status.level, "WARN"), status.message,
                              {kv.key: kv.value for kv in status.values})

    def _on_modes_json(self, msg: String) -> None:
        try:
            doc = json.loads(msg.data)
        except ValueError as exc:
            self.diag.problem("WARN", f"modes/json ignored: {exc}", "bad_modes")
            return
        if isinstance(doc, dict):
            self.state.set_modes(doc)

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

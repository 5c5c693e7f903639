"""``console``: the live web console (docs/nodes/console.md) and the overlay's topics, from one view.

A :class:`~bladevib_ros.nodes.view.GraphView` (what the ``overlay`` node publishes, the
messages taken once) feeding a :class:`~bladevib_ros.web.console_state.ConsoleState` that a
web server shows; a click that adds or moves a point goes out on ``/bladevib/points``
(std_msgs/String, reliable, transient local): the whole points.yaml with ``from_stamp_ns`` =
newest tracks stamp + ``lead_s`` (:mod:`bladevib_ros.nodes.points_topic`). Prints
``console: http://HOST:PORT/[?token=...]`` on stdout when it serves (interfaces §9).
"""
from __future__ import annotations

import secrets
import sys
import threading

from std_msgs.msg import String

from bladevib_ros.nodes.common import LeanNode, declare
from bladevib_ros.nodes.entry import node_main
from bladevib_ros.nodes.points_topic import change_text, make_publisher
from bladevib_ros.nodes.view import GraphView, declare_view
from bladevib_ros.web.console_server import address_line, make_server
from bladevib_ros.web.console_state import ConsoleState

LOCAL_HOST = "127.0.0.1"


class ConsoleNode(LeanNode):
    """A :class:`GraphView` whose listener is the console's state; a click becomes a points change.

    Parameters besides the view's: ``host`` (127.0.0.1), ``port`` (0 = free), ``token`` ('' =
    one is made when ``host`` is not 127.0.0.1), ``lead_s`` (s).
    """

    def __init__(self, **kwargs):
        super().__init__("console", start_parameter_services=False, poll_services=False, **kwargs)
        settings = declare_view(self)
        host = declare(self, "host", LOCAL_HOST, "address to serve on; another than 127.0.0.1 needs the token")
        port = declare(self, "port", 0, "port to serve on (0 = a free one)", min_value=0, max_value=65535)
        token = declare(self, "token", "", "access token ('' = none on 127.0.0.1, a random one elsewhere)")
        self.lead_ns = round(1e9 * declare(self, "lead_s", 0.1, "a click applies from the newest tracked frame + this "
                                           "(the frames already on their way keep the old points)",
                                           min_value=0.0, max_value=10.0))
        self.view = GraphView(self, settings)
        self.diag = self.view.diag
        self.state = ConsoleState(self.view.points)
        self.view.listener = self.state
        self._click_lock = threading.Lock()
        self._pub_points = make_publisher(self)
        self.token = token or ("" if host == LOCAL_HOST else secrets.token_urlsafe(16))
        self._stop = threading.Event()
        self._server = make_server(self.state, self._on_click, self._stop, host, port, self.token)
        self._thread = threading.Thread(target=self._server.serve_forever, name="console-http", daemon=True)
        self._thread.start()
        print(address_line(self._server, self.token), flush=True)

    def _on_click(self, doc: dict) -> dict:
        """From the web server's thread: validate an add or a move, publish the change, say what was done."""
        with self._click_lock:
            change = self.state.apply_click(doc, self.lead_ns)
            self._pub_points.publish(String(data=change_text(change.points, change.from_stamp_ns, change.moved)))
        point = change.points.points[-1] if not change.moved else next(p for p in change.points.points
                                                                       if p.id == change.moved[0])
        verb = "moved" if change.moved else "added"
        self.diag.count(f"points_{verb}")
        self.get_logger().info(f"point {point.id} {verb} to ({point.x:.1f}, {point.y:.1f}) from stamp "
                               f"{change.from_stamp_ns}")
        return {verb: point.id}

    def close(self) -> None:
        self._stop.set()
        self._server.shutdown()
        self._server.server_close()

    def destroy_node(self):
        self.view.close()
        return super().destroy_node()


def main(args=None) -> int:
    return node_main("console", ConsoleNode, args)


if __name__ == "__main__":
    sys.exit(main())

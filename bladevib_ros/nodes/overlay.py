"""``overlay``: what a viewer (Foxglove, PlotJuggler, rqt) shows of the graph.

Takes ``camera/image_rect``, ``tracks``, ``displacement``, ``drift``, ``modes``,
``/diagnostics`` and ``/bladevib/points``; publishes ``overlay/compressed`` (jpeg, at most
``rate_hz``, points drawn by :mod:`bladevib_ros.report.overlay`), ``overlay/markers``,
``plot/displacement``, ``plot/confidence``, ``plot/modes`` and the graph's health summary on
``/diagnostics`` (the component :class:`~bladevib_ros.nodes.view.GraphView`).
"""
from __future__ import annotations

import sys

from bladevib_ros.nodes.common import LeanNode
from bladevib_ros.nodes.entry import node_main
from bladevib_ros.nodes.view import GraphView, declare_view


class OverlayNode(LeanNode):
    """A :class:`GraphView` on a node of its own: the overlay and plot topics, no web server."""

    def __init__(self, **kwargs):
        # no parameter services: nothing here is set at run time (the view's turn answers the others)
        super().__init__("overlay", start_parameter_services=False, poll_services=False, **kwargs)
        self.view = GraphView(self, declare_view(self))
        self.diag = self.view.diag

    def destroy_node(self):
        self.view.close()
        return super().destroy_node()


def main(args=None) -> int:
    return node_main("overlay", OverlayNode, args)


if __name__ == "__main__":
    sys.exit(main())

"""A node's console-script entry point: spin it, and turn bad input at start-up into one line."""
from __future__ import annotations

import sys
from collections.abc import Callable

from rclpy.node import Node

from bladevib_ros.errors import InputError
from bladevib_ros.nodes.common import run_node

EXIT_BAD_INPUT = 2  # as argparse: the command line (here its parameters or files) is wrong


def node_main(name: str, factory: Callable[..., Node], args: list[str] | None = None) -> int:
    """:func:`run_node`, except that an :class:`InputError` (a bad parameter or file) prints
    ``<name>: error: <message>`` on stderr and returns 2 instead of a traceback."""
    try:
        return run_node(factory, args)
    except InputError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT

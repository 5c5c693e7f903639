"""A node's console-script entry point: spin it, and turn bad input at start-up into one line."""
from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from bladevib_ros.errors import InputError
from bladevib_ros.nodes.common import node_diagnostics

EXIT_BAD_INPUT = 2  # as argparse: the command line (here its parameters or files) is wrong
STOP_POLL_S = 0.1  # how soon a SIGINT/SIGTERM that arrived while idle ends the spin


def node_main(name: str, factory: Callable[..., Node], args: list[str] | None = None) -> int:
    """Run the node ``factory(context=...)`` until SIGINT/SIGTERM (after the callback running
    then has finished) or until its context is shut down; return the exit status.

    A private context lets several graphs/tests live in one interpreter. An
    :class:`InputError` (a bad parameter or file) prints ``<name>: error: <message>``
    on stderr and returns 2 instead of a traceback. At the end the node's
    ``close()`` (if it has one) runs, its diagnostics are published once more
    (the final counters, not those of the last periodic report: a monitor such as
    ``bladevib graph --processes`` reads them), and it is destroyed.
    """
    context = Context()
    rclpy.init(args=sys.argv if args is None else args, context=context)
    # rclpy's own SIGINT handler only shuts the default context down, not ours. The signal
    # only asks to stop: shutting the context down from the handler, which Python runs
    # between two bytecodes of whatever callback is executing, would make that callback's
    # next publish fail on an invalid context.
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = None
    try:
        node = factory(context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        while context.ok() and not stop.is_set():
            executor.spin_once(timeout_sec=STOP_POLL_S)
    except ExternalShutdownException:  # the context was shut down while spin_once waited
        pass
    except InputError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            diag = node_diagnostics(node)
            if diag is not None and context.ok():
                diag.publish()
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    return 0

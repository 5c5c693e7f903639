"""``bladevib graph``: start the live node graph without ``ros2 launch`` (docs/graph.md)."""
from __future__ import annotations

import signal
import threading
from pathlib import Path


def configure(parser) -> None:
    from bladevib_ros.graph import DEFAULT_NODES, DEFAULT_RESPAWN, NODES, POINTS_NODES
    from bladevib_ros.paths import config_dir

    parser.add_argument("--params", type=Path, default=config_dir() / "graph.yaml",
                        help="ROS 2 parameter file for all nodes (default: config/graph.yaml)")
    parser.add_argument("--bag", type=Path, help="bag directory for bag_player (overrides its 'bag' parameter)")
    parser.add_argument("--points", type=Path,
                        help=f"points.yaml for {', '.join(POINTS_NODES)} (default: BAG/points.yaml if --bag has one)")
    parser.add_argument("--nodes", default=",".join(DEFAULT_NODES),
                        help=f"comma-separated nodes to start (default: %(default)s; known: {', '.join(NODES)})")
    parser.add_argument("--processes", action="store_true",
                        help="one process per node over Fast DDS shared memory instead of one process")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument("--console", action="store_true",
                        help="also serve the live web console (the console node; docs/nodes/console.md)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="with --console: address to serve on (default 127.0.0.1; another one needs the token)")
    parser.add_argument("--port", type=int, default=0, help="with --console: port (default 0 = a free one)")
    parser.add_argument("--respawn", type=int, default=DEFAULT_RESPAWN, metavar="N",
                        help="with --processes: restart a node process that dies unexpectedly up to N times "
                             "(default %(default)s; 0 = a dying node stops the graph)")


def run(args) -> int:
    from bladevib_ros.graph import POINTS_NODES, GraphError, GraphSpec

    nodes = tuple(n.strip() for n in args.nodes.split(",") if n.strip())
    overrides = {}
    if args.console:
        if not 0 <= args.port <= 65535:
            raise GraphError(f"--port must be 0..65535, not {args.port}")
        nodes += ("console",) if "console" not in nodes else ()
        overrides["console"] = {"host": args.host, "port": args.port}
    if args.bag is not None:
        if "bag_player" not in nodes:
            raise GraphError("--bag needs bag_player among the nodes")
        overrides["bag_player"] = {"bag": str(args.bag.resolve())}
    points = args.points or (args.bag / "points.yaml" if args.bag is not None and (args.bag / "points.yaml").is_file() else None)
    if points is not None:
        if not points.is_file():
            raise GraphError(f"points file not found: {points}")
        for name in set(POINTS_NODES) & set(nodes):
            overrides.setdefault(name, {})["points_file"] = str(points.resolve())
    spec = GraphSpec(params_file=args.params.resolve(), nodes=nodes, overrides=overrides,
                     processes=args.processes, duration_s=args.duration, respawn=args.respawn)
    return run_until_signalled(spec)


def run_until_signalled(spec) -> int:
    """Runs the graph ``spec`` until it ends or SIGINT/SIGTERM; prints its summary; its exit status."""
    from bladevib_ros.graph import run_graph

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    result = run_graph(spec, stop)
    print(result.summary(), flush=True)
    return result.exit_code

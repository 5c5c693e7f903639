"""``bladevib console``: a recorded bag replayed through the node graph with the live web console (docs/nodes/console.md)."""
from __future__ import annotations

from pathlib import Path

CONSOLE_NODES = ("console",)  # the overlay node with the web server


def configure(parser) -> None:
    from bladevib_ros.paths import config_dir

    parser.add_argument("bag", type=Path, metavar="BAG_DIR", help="bag directory to replay")
    parser.add_argument("--rate", type=float, default=1.0,
                        help="playback speed by header stamps (default 1.0 = real time; 0 = lockstep, nothing dropped)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to serve on (default 127.0.0.1; another one needs the token printed at start)")
    parser.add_argument("--port", type=int, default=0, help="port (default 0 = a free one)")
    parser.add_argument("--points", type=Path, help="points.yaml (default BAG_DIR/points.yaml)")
    parser.add_argument("--params", type=Path, default=config_dir() / "graph.yaml",
                        help="ROS 2 parameter file for all nodes (default: config/graph.yaml)")
    parser.add_argument("--record", type=Path, metavar="DIR",
                        help="also record every topic, the points added from the console included, into the bag DIR")
    parser.add_argument("--loop", action="store_true", help="play the bag again and again (until Ctrl-C)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")


def run(args) -> int:
    from bladevib_ros.commands.graph import run_until_signalled
    from bladevib_ros.graph import DEFAULT_NODES, POINTS_NODES, GraphError, GraphSpec

    if not (args.bag / "metadata.yaml").is_file():
        raise GraphError(f"not a bag directory (no metadata.yaml): {args.bag}")
    points = args.points or args.bag / "points.yaml"
    if not points.is_file():
        raise GraphError(f"points file not found: {points} (make one with bladevib points {args.bag})")
    if not (args.rate >= 0 and args.rate < float("inf")):
        raise GraphError(f"--rate must be 0 (lockstep) or positive, not {args.rate}")
    if not 0 <= args.port <= 65535:
        raise GraphError(f"--port must be 0..65535, not {args.port}")
    if args.record is not None and args.record.exists():
        raise GraphError(f"--record {args.record} exists already")
    nodes = DEFAULT_NODES + CONSOLE_NODES + (("bag_recorder",) if args.record is not None else ())
    points_file = str(points.resolve())
    overrides = {name: {"points_file": points_file} for name in POINTS_NODES if name in nodes}
    overrides["bag_player"] = {"bag": str(args.bag.resolve()), "rate": args.rate, "loop": args.loop}
    overrides["console"].update(host=args.host, port=args.port)
    if args.record is not None:
        overrides["bag_recorder"] = {"output": str(args.record.resolve())}
    spec = GraphSpec(params_file=args.params.resolve(), nodes=nodes, overrides=overrides, duration_s=args.duration)
    return run_until_signalled(spec)

"""``bladevib``: the command-line front end.

Each subcommand lives in ``bladevib_ros.commands.<name>`` with
``configure(parser)`` and ``run(args) -> int`` and is imported only when used,
so ``bladevib modal`` does not pay for rclpy or OpenCV start-up.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from bladevib_ros.errors import InputError

COMMANDS = {
    "analyze": "offline analysis of a bag directory: displacement, modes, report",
    "track": "undistort and track the points of a bag or image folder (no drift compensation)",
    "modal": "modal identification of any signals in a CSV",
    "simulate": "render a synthetic inspection session from a scene YAML",
    "calibrate": "calibrate a camera from checkerboard images (Zhang's method)",
    "graph": "start the live node graph without ros2 launch",
    "demo": "replay the bundled bag through the node graph and print what it measured",
    "bench": "run the benchmarks and write docs/benchmarks.md",
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="bladevib", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, help_text in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    if not argv or argv[0] not in COMMANDS:
        parser.print_help() if not argv or argv[0] in ("-h", "--help") else parser.parse_args(argv)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    name = argv[0]
    module = importlib.import_module(f"bladevib_ros.commands.{name}")
    cmd_parser = argparse.ArgumentParser(prog=f"bladevib {name}", description=COMMANDS[name])
    module.configure(cmd_parser)
    args = cmd_parser.parse_args(argv[1:])
    try:
        return int(module.run(args) or 0)
    except InputError as exc:
        print(f"bladevib {name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())

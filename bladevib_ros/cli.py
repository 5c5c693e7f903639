"""``bladevib``: the command-line front end.

Each subcommand lives in ``bladevib_ros.commands.<name>`` with
``configure(parser)`` and ``run(args) -> int`` and is imported only when used,
so ``bladevib --help`` and ``bladevib modal`` do not pay for rclpy or OpenCV
start-up. Whatever goes wrong ends in one line on stderr and a non-zero exit;
``--debug`` (anywhere on the line) shows the traceback instead.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback

from bladevib_ros import __version__
from bladevib_ros.errors import InputError

COMMANDS = {
    "analyze": "offline analysis of a bag directory: displacement, modes, report",
    "track": "undistort and track the points of a bag or image folder (no drift compensation)",
    "modal": "modal identification of any signals in a CSV",
    "points": "propose monitoring points of a bag (points.yaml + points.png), or edit them in a web page",
    "simulate": "render a synthetic inspection session from a scene YAML",
    "calibrate": "calibrate a camera from checkerboard images (Zhang's method)",
    "graph": "start the live node graph without ros2 launch",
    "demo": "replay the bundled bag through the node graph and print what it measured",
    "fleet": "catalogue of inspections: add bags, analyse them on Dask, report alarms (fleet.html, fleet.json)",
    "bench": "run the benchmarks and write docs/benchmarks.md",
    "amplify": "drift-stabilised, motion-magnified video (MP4 + WebP preview) of a bag",
    "console": "replay a bag through the node graph with the live web console (frame, traces, modes, alarms)",
}

EXIT_INPUT = 2  # bad input or arguments (argparse's own code)
EXIT_INTERNAL = 1  # a bug: an exception nobody expected
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, as a shell reports a reader that went away


class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors are the one line ``prog: error: ...`` (no usage block before it)."""

    def error(self, message: str):
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _top_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="bladevib", description="Vibration of wind-turbine blades from drone video: "
                           "offline analysis of bags, tracking, modal identification, the live node graph.",
                           epilog="--debug anywhere on the command line shows the traceback of an error.")
    parser.add_argument("--version", action="version", version=f"bladevib {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, help_text in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def _run(name: str, argv: list[str], debug: bool) -> int:
    module = importlib.import_module(f"bladevib_ros.commands.{name}")
    cmd_parser = OneLineParser(prog=f"bladevib {name}", description=COMMANDS[name])
    module.configure(cmd_parser)
    args = cmd_parser.parse_args(argv)
    try:
        return int(module.run(args) or 0)
    except InputError as exc:
        if debug:
            traceback.print_exc()
        _error(name, str(exc))
        return EXIT_INPUT
    except BrokenPipeError:
        raise
    except OSError as exc:  # a missing folder, a full disk, no permission: the user's to fix
        if debug:
            traceback.print_exc()
        _error(name, f"{exc.strerror or exc}" + (f": {exc.filename}" if exc.filename else ""))
        return EXIT_INPUT


def _error(name: str | None, message: str) -> None:
    text = " ".join(message.split()) or "failed"
    print(f"bladevib{' ' + name if name else ''}: error: {text}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    name = argv[0] if argv and argv[0] in COMMANDS else None
    try:
        if name is None:
            parser = _top_parser()
            parser.parse_args(argv)  # --help, --version, or a wrong command: argparse exits
            parser.print_help()
            return EXIT_INPUT
        return _run(name, argv[1:], debug)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # the reader (``| head``) went away: nothing more can be said on stdout; Python would
        # complain again when it flushes stdout at exit, so point it at /dev/null
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    except SystemExit:
        raise
    except Exception as exc:  # noqa: BLE001 - the last line of defence: one line, not a traceback
        if debug:
            traceback.print_exc()
        _error(name, f"internal error: {type(exc).__name__}: {exc} (run again with --debug for the traceback)")
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())

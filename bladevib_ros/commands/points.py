"""``bladevib points BAG_DIR [--out points.yaml] [--serve [--host H] [--port N]]`` (interfaces §5).

Proposes blade and fixed points from the bag's first seconds
(:mod:`bladevib_ros.core.point_proposal`), writes points.yaml and points.png
(the rectified first frame with the numbered points) beside it. The reference
length is the user's to set: the file says so in a comment and leaves
``reference_length_mm`` out. ``--serve`` opens the proposal as an editable page
(:mod:`bladevib_ros.web.points_server`) instead, which writes the same files on
"save".
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from bladevib_ros.errors import InputError
from bladevib_ros.io.points_preview import preview_path, write_points

class PointsCommandError(InputError):
    """The bag cannot give a proposal."""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=Path, help="bag directory (metadata.yaml + mcap/sqlite3)")
    parser.add_argument("--out", type=Path, default=Path("points.yaml"),
                        help="points file to write (default ./points.yaml); points.png goes beside it")
    parser.add_argument("--seconds", type=float, default=3.0, help="length of the start of the record looked at (default 3 s)")
    parser.add_argument("--serve", action="store_true", help="edit the proposal in a local web page instead")
    parser.add_argument("--host", default="127.0.0.1", help="address of the page (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=0, help="port of the page (default 0: a free one)")


def run(args: argparse.Namespace) -> int:
    from bladevib_ros.core.point_proposal import propose_points

    if args.seconds <= 0:
        raise PointsCommandError(f"--seconds must be positive, got {args.seconds}")
    if not 0 <= args.port <= 65535:
        raise PointsCommandError(f"--port must be 0 to 65535, got {args.port}")
    if not args.out.parent.is_dir():
        raise PointsCommandError(f"folder not found for --out: {args.out.parent}")
    stamps_ns, frames = first_frames(args.bag, args.seconds)
    try:
        proposal = propose_points(frames)
    except ValueError as exc:
        raise PointsCommandError(f"{args.bag}: no points proposed: {exc}") from None
    if args.serve:
        from bladevib_ros.web.points_server import serve

        return serve(frames, stamps_ns, proposal.points, args.out, str(args.bag), args.host, args.port)
    write_points(args.out, proposal.points, frames[0], str(args.bag))
    blade = ", ".join(f"{p.id} {m:.2f}" for p, m in zip(proposal.points.blade, proposal.blade_motion_px))
    print(f"points: {len(proposal.points.blade)} blade, {len(proposal.points.fixed)} fixed, measure_axis "
          f"{proposal.points.measure_axis}; blade motion px RMS: {blade} -> {args.out}, {preview_path(args.out)}")
    print("points: set reference_length_mm (F1-F2 in mm) in the file before trusting millimetres", file=sys.stderr)
    return 0


def first_frames(bag: Path, seconds: float, max_frames: int = 90) -> tuple[list[int], list[np.ndarray]]:
    """Stamps and rectified mono8 frames of the bag's first ``seconds``, at most ``max_frames`` evenly taken."""
    from bladevib_ros.io.bag import SessionBag
    from bladevib_ros.io.rectified import bag_frames

    if not (bag / "metadata.yaml").is_file():
        raise PointsCommandError(f"not a bag directory (no metadata.yaml): {bag}")
    stamps, frames = [], []
    with SessionBag(bag) as session:
        for stamp_ns, grey in bag_frames(session):
            if stamps and stamp_ns - stamps[0] > seconds * 1e9:
                break
            stamps.append(stamp_ns)
            frames.append(grey)
    if len(frames) < 8:
        raise PointsCommandError(f"{bag}: {len(frames)} frames in the first {seconds:g} s, need at least 8")
    keep = np.unique(np.linspace(0, len(frames) - 1, min(max_frames, len(frames))).round().astype(int))
    return [stamps[i] for i in keep], [frames[i] for i in keep]

"""``bladevib simulate SCENE.yaml OUT_DIR``: render a synthetic inspection session.

SCENE is a scene file or the name of a bundled scene (config/scenes/). The
output directory must not exist; it becomes a bag directory with
telemetry.tlog, points.yaml, ground_truth.csv, track_truth.csv and scene.yaml.
"""
from __future__ import annotations

import sys


def configure(parser) -> None:
    parser.add_argument("scene", help="scene YAML file or bundled scene name (ideal, far, ...)")
    parser.add_argument("out_dir", help="bag directory to create (must not exist)")
    parser.add_argument("--seed", type=int, help="override the scene's random seed")
    parser.add_argument("--duration", type=float, help="override duration_s (seconds)")
    parser.add_argument("--fps", type=float, help="override the frame rate")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="bag storage plugin (default mcap)")
    parser.add_argument("--quiet", action="store_true", help="no progress output")


def run(args) -> int:
    from bladevib_ros.sim.session import generate_session

    overrides = {k: v for k, v in (("seed", args.seed), ("duration_s", args.duration), ("fps", args.fps)) if v is not None}

    def progress(i: int, n: int) -> None:
        print(f"\rframe {i}/{n}", end="", file=sys.stderr, flush=True)

    summary = generate_session(args.scene, args.out_dir, progress=None if args.quiet else progress,
                               storage=args.storage, **overrides)
    if not args.quiet:
        print(file=sys.stderr)
    print(f"{summary['out_dir']}: {summary['frames']} frames in {summary['total_s']:.1f} s; "
          f"max image drift {summary['max_image_drift_px']:.1f} px, max scale change {100 * summary['max_scale_change']:.2f} %")
    return 0

"""``bladevib track INPUT [--points FILE] [--out FILE.csv] [--fps F]`` (interfaces §3).

INPUT: a bag directory (rectified to camera_info's P; ``t`` = header stamp, s) or a
folder of numbered images with ``--fps`` (OTB-style, ``t`` = index / fps). Points
default to ``INPUT/points.yaml`` (OTB: the first box of ``groundtruth_rect.txt``).
Writes ``t,P1_x,P1_y,P1_scale,P1_valid,P1_conf,...`` (px; ``conf`` in 0..1, valid from
0.5); a point not found has ``valid`` 0 and empty ``x``, ``y``, ``scale`` cells.
"""
from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from bladevib_ros.core.types import PointsConfig, TrackFrame
from bladevib_ros.errors import InputError
from bladevib_ros.io.points import load_points, parse_points

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm"}


class TrackInputError(InputError):
    """The input of ``bladevib track`` cannot be used."""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", type=Path, help="bag directory, or folder of numbered images (with --fps)")
    parser.add_argument("--points", type=Path, help="points.yaml (default: INPUT/points.yaml)")
    parser.add_argument("--out", type=Path, default=Path("tracks.csv"), help="CSV to write (default tracks.csv)")
    parser.add_argument("--fps", type=float, help="frame rate of an image folder (t = index / fps)")
    parser.add_argument("--no-rectify", action="store_true", help="bag without camera_info: track the raw images")
    parser.add_argument("--params", type=Path, help="ROS 2 parameter file of the graph (default: config/graph.yaml)")


def run(args: argparse.Namespace) -> int:
    from bladevib_ros.io.bag import SessionBag
    from bladevib_ros.io.rectified import bag_frames
    from bladevib_ros.pipeline import PipelineParams, PipelineStats, track_frames

    src: Path = args.input
    params = PipelineParams.from_file(args.params).tracker
    stats = PipelineStats()
    trackers = _Kept()
    if (src / "metadata.yaml").is_file():
        points = load_points(args.points or src / "points.yaml")
        with SessionBag(src) as bag:
            rows = list(track_frames(bag_frames(bag, rectify=not args.no_rectify, mono16=True), points, params, stats,
                                     make_tracker=trackers.make))
            if bag.frame_stats.undecodable:
                print(f"bladevib track: {bag.frame_stats.undecodable} undecodable frames skipped", file=sys.stderr)
    elif src.is_dir():
        if not args.fps or args.fps <= 0:
            raise TrackInputError(f"{src} is not a bag: an image folder needs --fps")
        files = _numbered_images(src)
        points = _folder_points(src, args.points)
        rows = list(track_frames(_folder_frames(files, args.fps), points, params, stats, make_tracker=trackers.make))
    else:
        raise TrackInputError(f"input not found: {src}")
    if not rows:
        raise TrackInputError("no images to track")
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_csv(args.out, points, rows)
    except OSError as exc:
        raise TrackInputError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    valid = np.array([f.valid for f in rows])
    conf = np.array([f.confidence for f in rows])
    worst = int(np.argmin(valid.mean(axis=0) + 1e-3 * np.median(conf, axis=0)))
    noise = trackers.last.displacement_sd_px
    noisiest = f"{points.ids[int(np.nanargmax(noise))]} {np.nanmax(noise):.3f} px" if np.isfinite(noise).any() else "–"
    print(f"bladevib track: {len(rows)} frames, {len(points.points)} points, {int((~valid).sum())} invalid "
          f"point-frames (worst {points.ids[worst]}: {100 * valid[:, worst].mean():.1f} % valid, median confidence "
          f"{np.median(conf[:, worst]):.2f}), displacement noise up to {noisiest}, {stats.stamps_backwards} frames "
          f"refused (stamp going backwards or repeated) -> {args.out}", file=sys.stderr)
    return 0


class _Kept:
    """The tracker ``track_frames`` makes, kept for the summary (its per-point noise estimates)."""

    last = None

    def make(self, points: PointsConfig, params):
        from bladevib_ros.core.tracker import MultiPointTracker

        self.last = MultiPointTracker(points, params)
        return self.last


def write_csv(path: Path, points: PointsConfig, rows: list[TrackFrame]) -> None:
    header = ["t"] + [f"{pid}_{k}" for pid in points.ids for k in ("x", "y", "scale", "valid", "conf")]
    with open(path, "w") as fh:
        fh.write(",".join(header) + "\n")
        for f in rows:
            cells = [f"{f.stamp_ns / 1e9:.9f}"]
            for i in range(len(points.ids)):
                where = [f"{f.x[i]:.5f}", f"{f.y[i]:.5f}", f"{f.scale[i]:.6f}"] if f.valid[i] else ["", "", ""]
                cells += where + [str(int(f.valid[i])), f"{f.confidence[i]:.3f}"]
            fh.write(",".join(cells) + "\n")


def _numbered_images(folder: Path) -> list[Path]:
    root = folder / "img" if (folder / "img").is_dir() else folder
    files = [p for p in root.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and re.search(r"\d+", p.stem)]
    if not files:
        raise TrackInputError(f"no numbered images in {root}")
    return sorted(files, key=lambda p: int(re.findall(r"\d+", p.stem)[-1]))


def _folder_frames(files: list[Path], fps: float) -> Iterator[tuple[int, np.ndarray]]:
    for index, path in enumerate(files):
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise TrackInputError(f"cannot read image {path}")
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
        yield int(round(index / fps * 1e9)), img


def _folder_points(folder: Path, points_file: Path | None) -> PointsConfig:
    if points_file is not None or (folder / "points.yaml").is_file():
        return load_points(points_file or folder / "points.yaml")
    gt = folder / "groundtruth_rect.txt"
    if not gt.is_file():
        raise TrackInputError(f"no points: give --points, or put points.yaml or groundtruth_rect.txt in {folder}")
    first = gt.read_text().splitlines()[0]
    try:
        x, y, w, h = (float(v) for v in re.split(r"[,\s]+", first.strip())[:4])
    except ValueError:
        raise TrackInputError(f"{gt}: first line is not 'x,y,w,h': {first!r}") from None
    # OTB boxes are 1-based top-left corners; points.yaml centres are 0-based pixel centres
    return parse_points({"points": [{"id": "P1", "x": x - 1 + (w - 1) / 2, "y": y - 1 + (h - 1) / 2,
                                     "size": [max(4, int(round(w))), max(4, int(round(h)))]}]})

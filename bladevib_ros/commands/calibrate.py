"""``bladevib calibrate SOURCE --board 9x6 --square-mm 25 [--out camera.yaml]``.

SOURCE is a folder of images, a video file, or a bag directory (``--topic``).
Prints the reprojection RMS and per-view errors on stderr and writes the
camera_info_manager YAML to ``--out`` (its folder is created) or to stdout,
so that ``bladevib calibrate ... > camera.yaml`` keeps only the YAML.
"""
from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from bladevib_ros.core.calibration import Board, CalibrationError, Calibrator
from bladevib_ros.io.camera_yaml import dump_camera_yaml
from bladevib_ros.io.images import ImageDecodeError, message_to_mono8, to_mono8

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm"}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", type=Path, help="folder of images, video file, or bag directory")
    parser.add_argument("--board", required=True, help="inner corners, columns x rows, e.g. 9x6")
    parser.add_argument("--square-mm", type=float, required=True, help="side of one square in mm")
    parser.add_argument("--out", type=Path, help="calibration YAML to write (default: print it)")
    parser.add_argument("--topic", help="image topic of a bag (default: the camera topic it has)")
    parser.add_argument("--model", choices=["plumb_bob", "rational_polynomial"], default="plumb_bob")
    parser.add_argument("--k-coefficients", type=int,
                        help="radial coefficients to estimate: 2 or 3 (plumb_bob; default 2 as ROS camera_calibration), "
                             "2, 3 or 6 (rational_polynomial; default 6)")
    parser.add_argument("--alpha", type=float, default=0.0,
                        help="P: 0 keeps only valid pixels, 1 keeps all raw pixels (default 0)")
    parser.add_argument("--every", type=int, default=1, help="use every N-th frame of a video or bag")
    parser.add_argument("--max-views", type=int, default=60,
                        help="calibrate from at most this many views, spread over board positions")
    parser.add_argument("--name", help="camera_name in the YAML (default: a bag's frame_id, else 'camera')")


def _folder_frames(folder: Path) -> Iterator[tuple[str, np.ndarray]]:
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise CalibrationError(f"no images ({', '.join(sorted(IMAGE_SUFFIXES))}) in {folder}")
    for path in files:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise CalibrationError(f"cannot read image {path}")
        yield path.name, to_mono8(img, "bgr8")


def _video_frames(path: Path, every: int) -> Iterator[tuple[str, np.ndarray]]:
    # FFmpeg's own log lines ("moov atom not found") would stand beside our one-line error
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # AV_LOG_QUIET
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise CalibrationError(f"cannot open {path} as a video")
    index = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            if index % every == 0:
                yield f"frame{index:06d}", to_mono8(frame, "bgr8")
            index += 1
    finally:
        cap.release()
    if index == 0:
        raise CalibrationError(f"no frames in video {path}")


class _BagFrames:
    """Frames of one image topic of a bag; remembers the camera's frame_id."""

    def __init__(self, path: Path, topic: str | None, every: int):
        self.path, self.topic, self.every = path, topic, every
        self.frame_id: str | None = None

    def __iter__(self) -> Iterator[tuple[str, np.ndarray]]:
        from bladevib_ros.io.bag import SessionBag
        with SessionBag(self.path) as bag:
            topic = self.topic or bag.image_topic
            if topic is None or topic not in bag.topics:
                raise CalibrationError(f"bag {self.path} has no image topic {topic or ''}; "
                                       f"topics: {', '.join(sorted(bag.topics))}")
            for index, (_, _, raw, conn) in enumerate(bag.messages([topic])):
                if index % self.every:
                    continue
                msg = bag.deserialize(raw, conn.msgtype)
                try:
                    mono = message_to_mono8(msg)
                except ImageDecodeError as exc:
                    print(f"skipping message {index}: {exc}", file=sys.stderr)
                    continue
                self.frame_id = self.frame_id or msg.header.frame_id
                yield f"stamp{msg.header.stamp.sec}.{msg.header.stamp.nanosec:09d}", mono


def run(args: argparse.Namespace) -> int:
    board = Board.parse(args.board, args.square_mm)
    source: Path = args.source
    if args.every < 1 or args.max_views < 3:
        raise CalibrationError("--every must be >= 1 and --max-views >= 3")
    if not source.exists():
        raise CalibrationError(f"source not found: {source}")
    bag_frames = None
    if source.is_dir() and (source / "metadata.yaml").is_file():
        frames = bag_frames = _BagFrames(source, args.topic, args.every)
    elif source.is_dir():
        frames = _folder_frames(source)
    else:
        frames = _video_frames(source, args.every)
    cal = Calibrator(board)
    for name, mono in frames:
        cal.add(name, mono)
    name = args.name or (bag_frames.frame_id if bag_frames and bag_frames.frame_id else "camera")
    k_coefficients = args.k_coefficients or (2 if args.model == "plumb_bob" else 6)
    result = cal.calibrate(max_views=args.max_views, distortion_model=args.model,
                           k_coefficients=k_coefficients, alpha=args.alpha, name=name)
    print(result.summary(), file=sys.stderr)
    if len(cal.views) > result.views_used:
        print(f"({len(cal.views)} views with a board; the {result.views_used} most different were used)", file=sys.stderr)
    if result.views_used < 10:
        print(f"warning: only {result.views_used} views; 10 or more at varied tilts give a reliable calibration",
              file=sys.stderr)
    text = dump_camera_yaml(result.model)
    if args.out is None:
        print(text, end="")
    else:
        from bladevib_ros.io.outputs import OutputDir

        OutputDir(args.out.parent, ()).write_text(args.out.name, text)
        print(f"wrote {args.out}", file=sys.stderr)
    return 0

"""``bladevib amplify BAG_DIR --band FMIN FMAX --factor N [--out FILE.mp4]`` (interfaces §7).

Two passes: :func:`~bladevib_ros.pipeline.track_bag` finds the fixed points, then each
rectified frame is warped onto the first (:mod:`bladevib_ros.core.stabilise`), magnified
in the band (Hz, :mod:`bladevib_ros.core.magnify`) and encoded (H.264,
:mod:`bladevib_ros.io.video`) at the bag's median rate, plus a ``FILE.webp`` preview.
``--mode K --modal modal.json`` picks the band about mode K (:func:`mode_band`). A video
file instead of a bag is magnified without stabilisation (rate from ``--fps`` if wrong).
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bladevib_ros.errors import InputError

PREVIEW_S = 3.0
PREVIEW_WIDTH_PX = 480
PREVIEW_FPS = 15.0
MODE_HALF_BAND = 0.15  # --mode: the band is f (1 -+ this), or f -+ 3 sigma_f if wider


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=Path, metavar="BAG_DIR", help="bag directory (or a video file: no stabilisation)")
    parser.add_argument("--band", type=float, nargs=2, metavar=("FMIN", "FMAX"),
                        help="frequency band to magnify, Hz (its edges are the filter's -3 dB points)")
    parser.add_argument("--mode", type=int, metavar="K", help="instead of --band: mode K (1 = lowest) of --modal")
    parser.add_argument("--modal", type=Path, metavar="FILE", help="modal.json of `bladevib analyze` for --mode")
    parser.add_argument("--factor", type=float, required=True, metavar="N", help="in-band motion is multiplied by N")
    parser.add_argument("--out", type=Path, help="MP4 to write (default: BAG_DIR's name + _amplified.mp4 here)")
    parser.add_argument("--points", type=Path, help="points.yaml (default: BAG_DIR/points.yaml)")
    parser.add_argument("--side-by-side", action="store_true", help="stabilised original | amplified, side by side")
    parser.add_argument("--fps", type=float, help="frame rate of a video file whose container rate is wrong")
    parser.add_argument("--crf", type=int, default=None, help="x264 quality (default 2, tuned for grain: keeps sub-pixel motion, also at faint edges)")
    parser.add_argument("--params", type=Path, help="ROS 2 parameter file of the graph (default: config/graph.yaml)")


@dataclass
class AmplifyResult:
    out: Path
    preview: Path
    frames: int
    fps: float
    stamps_ns: list[int] = field(default_factory=list)  # of the video's frames, in order
    held: int = 0  # frames without a fixed point (previous warp kept)
    notes: list[str] = field(default_factory=list)


def default_out(src: Path) -> Path:
    return Path.cwd() / f"{src.resolve().name.rsplit('.', 1)[0] if src.is_file() else src.resolve().name}_amplified.mp4"


def mode_band(modal: dict, k: int) -> tuple[float, float]:
    """The band about mode ``k`` (1-based, as sorted in modal.json): f (1 -+ 15 %), or f -+ 3 sigma_f if wider."""
    modes = modal.get("modes") or []
    if not 1 <= k <= len(modes):
        raise InputError(f"--mode {k}: the modal file has {len(modes)} mode(s)")
    f = float(modes[k - 1]["frequency_hz"])
    half = max(MODE_HALF_BAND * f, 3.0 * float(modes[k - 1].get("frequency_std_hz") or 0.0))
    return max(f - half, 0.5 * f), f + half


def _band(args: argparse.Namespace) -> tuple[float, float]:
    if (args.band is None) == (args.mode is None):
        raise InputError("give either --band FMIN FMAX or --mode K (with --modal FILE)")
    if args.band is not None:
        return tuple(args.band)
    if args.modal is None:
        raise InputError("--mode needs --modal FILE (the modal.json of bladevib analyze)")
    import json

    try:
        modal = json.loads(args.modal.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{args.modal} is not JSON: {exc}") from None
    try:
        return mode_band(modal, args.mode)
    except (AttributeError, KeyError, TypeError) as exc:
        raise InputError(f"{args.modal} is not a modal.json (interfaces §2): {exc!r}") from None


def run(args: argparse.Namespace) -> int:
    from bladevib_ros.core.magnify import MagnifyParams

    args.band = _band(args)
    if args.factor < 1:
        raise InputError(f"--factor {args.factor:g} must be >= 1")
    out = args.out or default_out(args.bag)
    if out.suffix.lower() != ".mp4":
        raise InputError(f"--out {out} must end in .mp4")
    progress = _progress() if sys.stderr.isatty() else None
    try:
        if args.bag.is_file():
            result = amplify_video(args.bag, out, tuple(args.band), args.factor, args.fps, args.side_by_side,
                                   args.crf, progress)
        else:
            result = amplify_bag(args.bag, out, tuple(args.band), args.factor, args.points, args.side_by_side,
                                 args.crf, args.params, progress)
    finally:
        if progress:
            progress(None, None)
    for note in result.notes:
        print(f"bladevib amplify: warning: {note}", file=sys.stderr)
    params = MagnifyParams(tuple(args.band), args.factor, result.fps)
    print(f"bladevib amplify: {result.frames} frames at {result.fps:.3f} fps, {params.band_hz[0]:g}-{params.band_hz[1]:g} Hz "
          f"x {args.factor:g} -> {result.out} (preview {result.preview.name})", file=sys.stderr)
    return 0


def _progress():
    bars = []

    def update(done, total):
        from tqdm import tqdm

        if done is None:
            for bar in bars:
                bar.close()
            return
        if not bars:
            bars.append(tqdm(total=total, unit="frame", desc="amplify", leave=False))
        bars[0].desc = "amplify" if done >= 0 else "track"
        bars[0].n = abs(done)
        bars[0].refresh()

    return update


def amplify_bag(bag_dir: Path, out: Path, band_hz: tuple[float, float], factor: float, points_path: Path | None = None,
                side_by_side: bool = False, crf: int | None = None, params_path: Path | None = None,
                progress=None) -> AmplifyResult:
    """Stabilise and magnify a bag's rectified frames into ``out`` and its WebP preview."""
    from bladevib_ros.core.magnify import MagnifyParams
    from bladevib_ros.core.stabilise import anchor_windows, stabilise
    from bladevib_ros.io.bag import FrameStats, check_bag_dir
    from bladevib_ros.io.points import load_points
    from bladevib_ros.io.rectified import worker_frames
    from bladevib_ros.pipeline import PipelineParams, track_bag

    bag_dir = check_bag_dir(bag_dir)
    points = load_points(points_path or bag_dir / "points.yaml")
    params = PipelineParams.from_file(params_path)
    tracked = track_bag(bag_dir, points, params.tracker, (lambda d, n: progress(-d, n)) if progress else None)
    stamps = np.array([tr.stamp_ns for tr in tracked.tracks], np.int64)
    if len(stamps) < 2:
        raise InputError(f"bag {bag_dir} has {len(stamps)} usable image(s): a video needs at least 2")
    fps = 1e9 / float(np.median(np.diff(stamps)))
    magnify = MagnifyParams(band_hz, factor, fps)  # bad settings end here, before the second pass
    # rotation and scale below the magnified band's lower edge: beyond, they are the fixed points' tracker noise
    stab = stabilise(tracked.tracks, points, params.drift.outlier_px, (band_hz[0] / magnify.transition, band_hz[0]), fps)
    frames = ((s, grey_scale(g)) for s, g in worker_frames(bag_dir, FrameStats()) if s in stab.warps)
    # the fixed points' motion left after the warp (their tracker's noise, in the warp) is not magnified
    anchors = anchor_windows(points) if stab.fixed_points else []
    result = _encode(frames, len(stamps), out, band_hz, factor, fps, side_by_side, crf, stab.warps, progress, anchors)
    result.held = stab.held
    if stab.fixed_points == 0:
        result.notes.append("points.yaml has no fixed point: the video is not stabilised")
    if stab.held:
        result.notes.append(f"no fixed point found in {stab.held} frames: the previous frame's alignment was kept")
    if tracked.stats.frames_dropped:
        result.notes.append(f"{tracked.stats.frames_dropped} frames missing from the bag: the video runs "
                            "through the gaps at a constant rate")
    return result


def amplify_video(path: Path, out: Path, band_hz: tuple[float, float], factor: float, fps: float | None = None,
                  side_by_side: bool = False, crf: int | None = None, progress=None) -> AmplifyResult:
    """Magnify a video file as it is (no stabilisation); ``fps`` overrides its container's rate."""
    from bladevib_ros.io.video import read_video, video_fps

    if not path.is_file():
        raise InputError(f"video not found: {path}")
    rate = fps or video_fps(path)
    if not rate or rate <= 0:
        raise InputError(f"{path} has no frame rate: give --fps")
    return _encode(read_video(path, rate), 0, out, band_hz, factor, rate, side_by_side, crf, None, progress)


def grey_scale(image: np.ndarray) -> np.ndarray:
    """A rectified 16-bit frame (mono8 x 257) on the 8-bit scale as float32, its resampled values kept until the
    stabilising warp rounds them once; a mono8 frame as it is."""
    return image.astype(np.float32) * np.float32(1 / 257) if image.dtype == np.uint16 else image


def _stabilised(frames, warps: dict[int, np.ndarray] | None):
    """Each frame warped onto the first by the cubic spline (:func:`~bladevib_ros.core.spline_warp.warp`):
    ``cv2.warpAffine`` rounds coordinates to 1/32 px, an error of the size of the blade's in-band motion
    (docs/bench/amplify.md)."""
    from bladevib_ros.core.spline_warp import affine_shift, warp

    for stamp_ns, grey in frames:
        if warps is not None:
            grey = np.clip(warp(grey, *affine_shift(warps[stamp_ns], grey.shape)) + 0.5, 0, 255).astype(np.uint8)
        yield stamp_ns, grey


def _encode(frames, total: int, out: Path, band_hz, factor: float, fps: float, side_by_side: bool, crf: int | None,
            warps: dict[int, np.ndarray] | None, progress, anchors=()) -> AmplifyResult:
    import itertools

    import cv2

    from bladevib_ros.core.magnify import Magnifier, MagnifyParams
    from bladevib_ros.io.video import DEFAULT_CRF, Mp4Writer, write_webp

    params = MagnifyParams(band_hz, factor, fps)
    frames = _stabilised(frames, warps)
    first = next(frames, None)
    if first is None:
        raise InputError("0 frame(s): a video needs at least 2")
    h, w = first[1].shape
    magnifier = Magnifier((h, w), params, anchors)  # its output runs magnifier.delay_frames behind its input
    preview_path = out.with_suffix(".webp")
    preview, every = [], max(1, round(fps / PREVIEW_FPS))
    out.parent.mkdir(parents=True, exist_ok=True)
    n, stamps = 0, []
    with Mp4Writer(out, fps, 2 * w if side_by_side else w, h, DEFAULT_CRF if crf is None else crf) as writer:
        for stamp_ns, grey, magnified in magnifier.run(itertools.chain([first], frames)):
            amplified = np.clip(magnified + 0.5, 0, 255).astype(np.uint8)
            image = np.hstack([grey, amplified]) if side_by_side else amplified
            writer.write(image)
            if n % every == 0 and n / fps < PREVIEW_S:
                scale = min(1.0, PREVIEW_WIDTH_PX / image.shape[1])
                preview.append(cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA))
            n += 1
            stamps.append(stamp_ns)
            if progress:
                progress(n, total)
    if n < 2:
        raise InputError(f"{n} frame(s): a video needs at least 2")
    write_webp(preview_path, [p[: p.shape[0] - p.shape[0] % 2, : p.shape[1] - p.shape[1] % 2] for p in preview],
               fps / every)
    return AmplifyResult(out, preview_path, n, fps, stamps)

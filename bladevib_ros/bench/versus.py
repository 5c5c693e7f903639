"""The tracker's CPU time against an earlier commit's, interleaved frame by frame in one process.

The earlier commit's package (``git archive``, renamed ``bladevib_then``) and this
checkout's track the same frames, taking turns at going first; each block of frames
gives a ratio of ``time.thread_time`` (:func:`block_ratio`), so machine drift cancels.
Positions are compared too (max difference, px). Sessions: bench/tracking.py's
synthetic 7 points, the simulator's 12 s sessions and the dev sessions (``dev_*``, ../shared/data).

Run ``python -m bladevib_ros.bench.versus COMMIT [--sessions synthetic7,ideal,complex_background]``
from a git checkout; prints a Markdown table.
"""
from __future__ import annotations

import argparse
import importlib
import io
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

THEN = "bladevib_then"
DEV_SESSIONS = Path(__file__).resolve().parents[3] / "shared" / "data" / "dev_sessions"  # beside the repository
BLOCK_FRAMES = 8  # twice the tracker's default filter interval (translation_interval_frames, scale_interval_frames)


def export_package(commit: str, into: Path) -> None:
    """``bladevib_ros/`` of ``commit`` as package :data:`THEN` under ``into`` (its own imports renamed)."""
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run(["git", "-C", str(root), "archive", "--format=tar", commit, "bladevib_ros"], capture_output=True)
    if done.returncode != 0:
        raise SystemExit(f"bench.versus: no package at {commit!r}: {done.stderr.decode(errors='replace').strip()}")
    tar = done.stdout
    with tarfile.open(fileobj=io.BytesIO(tar)) as t:
        t.extractall(into, filter="data")
    (into / "bladevib_ros").rename(into / THEN)
    for py in (into / THEN).rglob("*.py"):
        py.write_text(py.read_text().replace("bladevib_ros", THEN))


def session(name: str, n_frames: int, then, now) -> tuple[list, object, object]:
    """(stamp_ns, mono8) frames and the points for both packages."""
    if name == "synthetic7":
        from bladevib_ros.bench.tracking import grid, speed_frames

        doc = {"points": [{"id": f"P{i + 1}", "x": float(x), "y": float(y), "size": 32} for i, (x, y) in enumerate(grid(7))]}
        frames = [(k * 16_666_667, f) for k, f in enumerate(speed_frames(n_frames))]
        return frames, then.io.points.parse_points(doc), now.io.points.parse_points(doc)
    from bladevib_ros.io.bag import SessionBag
    from bladevib_ros.io.rectified import bag_frames
    from bladevib_ros.sim import ensure_session

    bag = DEV_SESSIONS / name if name.startswith("dev_") else ensure_session(name, duration_s=12.0)
    with SessionBag(bag) as s:
        frames = [f for _, f in zip(range(n_frames), bag_frames(s))]
    return frames, then.io.points.load_points(bag / "points.yaml"), now.io.points.load_points(bag / "points.yaml")


def interleaved(frames, trackers) -> tuple[np.ndarray, list[np.ndarray]]:
    """CPU seconds [frames-1, 2] of the two trackers' updates (the first frame, initialisation, left out)
    and their positions [frames, n, 2]; the order alternates from frame to frame."""
    cpu, xy = [], [[], []]
    for k, (stamp_ns, img) in enumerate(frames):
        row = [0.0, 0.0]
        for j in ((0, 1) if k % 2 else (1, 0)):
            t0 = time.thread_time()
            f = trackers[j].update(img, stamp_ns)
            row[j] = time.thread_time() - t0
            xy[j].append(np.stack([f.x, f.y], axis=1))
        if k:
            cpu.append(row)
    return np.array(cpu), [np.array(a) for a in xy]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("commit", help="the earlier commit (anything git understands)")
    ap.add_argument("--sessions", default="synthetic7,ideal,complex_background")
    ap.add_argument("--frames", type=int, default=300)
    args = ap.parse_args(argv)
    import cv2

    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        export_package(args.commit, Path(tmp))
        sys.path.insert(0, tmp)
        then = importlib.import_module(THEN)
        now = importlib.import_module("bladevib_ros")
        for m in (then, now):
            importlib.import_module(f"{m.__name__}.core.tracker")
            importlib.import_module(f"{m.__name__}.io.points")
        print(f"| session | frames | {args.commit} ms/frame | now ms/frame | now / then (median of {BLOCK_FRAMES}-frame "
              "blocks) | "
              "max position difference, px |\n|---|---|---|---|---|---|")
        for name in args.sessions.split(","):
            frames, pts_then, pts_now = session(name, args.frames, then, now)
            cpu, (xy_then, xy_now) = interleaved(frames, (then.core.tracker.MultiPointTracker(pts_then),
                                                          now.core.tracker.MultiPointTracker(pts_now)))
            diff = float(np.nanmax(np.abs(xy_now - xy_then)))
            print(f"| {name} | {len(frames)} | {1e3 * np.mean(cpu[:, 0]):.2f} | {1e3 * np.mean(cpu[:, 1]):.2f} | "
                  f"{block_ratio(cpu):.3f} | {diff:.2g} |", flush=True)
    return 0


def block_ratio(cpu: np.ndarray) -> float:
    """Median over blocks of :data:`BLOCK_FRAMES` consecutive frames of the ratio of the two CPU sums.

    A frame's cost is not one figure (the tracker runs its DSST filters every n-th frame only), so a per-frame
    ratio compares unlike frames; a block holds the same frames for both, and is short enough (~0.1 s) that the
    machine's speed does not change within it.
    """
    n = len(cpu) // BLOCK_FRAMES * BLOCK_FRAMES
    sums = cpu[:n].reshape(-1, BLOCK_FRAMES, 2).sum(axis=1) if n else cpu.sum(axis=0, keepdims=True)
    return float(np.median(sums[:, 1] / sums[:, 0]))


if __name__ == "__main__":
    raise SystemExit(main())

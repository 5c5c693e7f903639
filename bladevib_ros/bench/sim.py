"""Render speed of the simulator: how long a recorded session takes to make.

Every test and benchmark runs on sessions that ``bladevib simulate``
(:func:`~bladevib_ros.sim.session.generate_session`) renders, so its speed sets
how long a fresh machine spends before the first figure. Per scene a session is
rendered into a temporary directory: the frames (scene, blade, clutter,
vignetting, sensor noise), their JPEG encoding and the bag write
(``render_s``), then the truth files and the MAVLink log (the rest of
``total_s``). The target: a 60 s 720p session at 60 fps in under 3 minutes,
i.e. ≥ 20 frames/s end to end.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

from bladevib_ros.bench.machine import standalone

SCENES = ["ideal", "illumination", "complex_background", "hard_mounted"]
TARGET_S_PER_MINUTE = 180.0  # wall time for 60 s of 60 fps 720p video


def render_row(scene: str, duration_s: float) -> str:
    """One table row: ``scene`` rendered for ``duration_s`` into a temporary directory, timed."""
    from bladevib_ros.sim.session import generate_session

    with tempfile.TemporaryDirectory() as tmp:
        s = generate_session(scene, Path(tmp) / scene, duration_s=duration_s)
    fps = s["frames"] / s["total_s"]
    minute_s = 60.0 * s["fps"] / fps
    verdict = "meets" if minute_s <= TARGET_S_PER_MINUTE else "MISSES"
    return (f"| {scene} | {s['frames']} | {1e3 * s['render_s'] / s['frames']:.1f} | "
            f"{s['total_s'] - s['render_s']:.2f} | {fps:.1f} | {minute_s:.0f} ({verdict}) |")


def run(quick: bool = False) -> str:
    duration_s = 5.0 if quick else 30.0
    rows = [render_row(scene, duration_s) for scene in SCENES]
    return ("## Simulator render speed\n\n"
            f"`generate_session` of each scene, {duration_s:.0f} s at 60 fps, 1280x720, one OpenCV thread. "
            "Frames: render + JPEG + bag write per frame; rest: truth files and telemetry.tlog. "
            f"Target: 60 s of video in ≤ {TARGET_S_PER_MINUTE:.0f} s.\n\n"
            "| scene | frames | frames, ms each | rest, s | frames/s end to end | s per 60 s of video |\n"
            "|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n")


def main(argv: list[str] | None = None) -> int:
    return standalone("sim", "Simulator render speed", run, argv)


if __name__ == "__main__":
    raise SystemExit(main())

"""``bladevib amplify`` as a user runs it (interfaces §7), on a small simulated session."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bladevib_ros.sim import ensure_session

BLADEVIB = str(Path(sys.executable).with_name("bladevib"))
SESSION = {"duration_s": 3.0, "fps": 30.0, "width": 480, "height": 270}


@pytest.fixture(scope="module")
def bag():
    return Path(ensure_session("ideal", **SESSION))


def run(*args, cwd=None):
    return subprocess.run([BLADEVIB, "amplify", *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=300)


@pytest.fixture(scope="module")
def amplified(bag, tmp_path_factory):
    cwd = tmp_path_factory.mktemp("amplify")
    proc = run(bag, "--band", 4, 9, "--factor", 5, cwd=cwd)
    assert proc.returncode == 0, proc.stderr
    return cwd / f"{bag.name}_amplified.mp4", proc


def test_default_out_one_frame_per_image_at_the_bags_rate_and_a_webp_preview(bag, amplified):
    from bladevib_ros.io.video import read_video, video_fps
    from bladevib_ros.io.bag import SessionBag

    mp4, proc = amplified
    with SessionBag(bag) as session:
        stamps = np.array([f.stamp_ns for f in session.frames()])
    frames = [g for _, g in read_video(mp4)]
    assert len(frames) == len(stamps)
    assert frames[0].shape == (270, 480)
    assert video_fps(mp4) == pytest.approx(1e9 / np.median(np.diff(stamps)), rel=1e-3)
    assert mp4.with_suffix(".webp").read_bytes()[8:12] == b"WEBP"
    assert "frames at" in proc.stderr.splitlines()[-1]


def test_first_frame_is_the_rectified_first_image(bag, amplified):
    from bladevib_ros.io.bag import SessionBag
    from bladevib_ros.io.rectified import bag_frames
    from bladevib_ros.io.video import read_video

    with SessionBag(bag) as session:
        _, first = next(bag_frames(session))
    _, video_first = next(read_video(amplified[0]))
    assert np.abs(video_first.astype(float) - first).mean() < 1.5  # the encoder's error only


@pytest.mark.parametrize("args, message", [
    (["/no/such/bag", "--band", "1", "2", "--factor", "3"], "not found"),
    (["{bag}", "--band", "1", "20", "--factor", "3"], "half the frame rate"),
    (["{bag}", "--band", "1", "2", "--factor", "0.5"], "must be >= 1"),
    (["{bag}", "--band", "1", "2", "--factor", "3", "--out", "x.avi"], ".mp4"),
])
def test_bad_input_is_one_line_and_exit_2(bag, tmp_path, args, message):
    proc = run(*[a.format(bag=bag) for a in args], cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("bladevib amplify: error:") and message in proc.stderr
    assert not list(tmp_path.iterdir())


def test_help_imports_neither_av_nor_opencv():
    code = ("import sys\nfrom bladevib_ros import cli\ntry:\n    cli.main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print('av' in sys.modules, 'cv2' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={**os.environ}, timeout=60)
    assert out.stdout.strip().splitlines()[-1] == "False False"


def test_a_video_file_is_magnified_at_the_given_rate(amplified, tmp_path):
    from bladevib_ros.io.video import video_fps

    proc = run(amplified[0], "--band", 40, 60, "--factor", 3, "--fps", 500, "--out", tmp_path / "v.mp4")
    assert proc.returncode == 0, proc.stderr
    assert video_fps(tmp_path / "v.mp4") == pytest.approx(500.0)


@pytest.mark.slow  # ~2 min on the loaded 2 cores: the command, then both the bag and the video tracked
def test_side_by_side_left_half_holds_the_fixed_points_still(bag, tmp_path):
    # the stabilised half, tracked back: the residual drift at the fixed points (target 0.1 px rms) against
    # the hover drift the raw frames have there
    from bladevib_ros.bench.amplify import _fixed_rms, tracked_back
    from bladevib_ros.io.bag import SessionBag
    from bladevib_ros.io.points import load_points
    from bladevib_ros.pipeline import PipelineParams, track_bag

    proc = run(bag, "--band", 4, 9, "--factor", 5, "--side-by-side", "--out", tmp_path / "s.mp4")
    assert proc.returncode == 0, proc.stderr
    points = load_points(bag / "points.yaml")
    with SessionBag(bag) as session:
        stamps = [f.stamp_ns for f in session.frames()]
    raw = track_bag(bag, points, PipelineParams.from_file().tracker).tracks
    assert _fixed_rms(raw, points) > 0.5
    assert _fixed_rms(tracked_back(tmp_path / "s.mp4", points, stamps, 0), points) < 0.1

"""Rectified frames for the tracker as 16 bits (analyze, track, the live undistort): the interpolated values kept."""
from pathlib import Path

import numpy as np
import pytest
from faults import tiny_bag

from bladevib_ros.bench.dev_truth import tracking_errors
from bladevib_ros.core.tracker import MultiPointTracker
from bladevib_ros.io.bag import FrameStats, SessionBag
from bladevib_ros.io.points import load_points
from bladevib_ros.io.rectified import as_mono8, bag_frames, worker_frames

CLUTTER = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "dev_sessions" / "dev_illumination_clutter"


def test_mono16_frames_are_the_mono8_ones_before_rounding(tmp_path):
    """Worker and in-process give the same uint16 frames; rounded to 8 bits they are the mono8 rectification
    (OpenCV's 8-bit remap rounds its result), and they hold values between the 8-bit levels."""
    bag = tiny_bag(tmp_path / "bag", n_frames=6)
    with SessionBag(bag) as s:
        wide = list(bag_frames(s, mono16=True))
    with SessionBag(bag) as s:
        narrow = list(bag_frames(s))
    got = list(worker_frames(bag, FrameStats()))
    assert [t for t, _ in got] == [t for t, _ in wide]
    for (_, a), (_, b), (_, c) in zip(got, wide, narrow):
        assert a.dtype == np.uint16 and np.array_equal(a, b)
        assert np.abs(b.astype(int) - 257 * c.astype(int)).max() <= 129  # within half an 8-bit level
    assert any(np.any(b % 257) for _, b in wide)  # the rounding is not there
    for (_, b), (_, c) in zip(wide, narrow):  # rounded back for an 8-bit consumer: the mono8 rectification
        d = np.abs(as_mono8(b).astype(int) - c)
        assert d.max() <= 1 and np.mean(d == 0) > 0.99


@pytest.mark.slow
@pytest.mark.skipif(not CLUTTER.is_dir(), reason="../shared/data/dev_sessions not beside the repo")
def test_a_faint_edge_over_clutter_is_not_biased_by_rounding_the_rectified_frames():
    """dev_illumination_clutter P3 (a blade edge over the photographic backdrop), across the edge against the truth:
    0.064 px RMS (-0.047 px mean) from 8-bit rectified frames, 0.031 (-0.012) from 16-bit ones."""
    points = load_points(CLUTTER / "points.yaml")
    tracker = MultiPointTracker(points)
    with SessionBag(CLUTTER) as session:
        frames = [tracker.update(grey, stamp) for stamp, grey in bag_frames(session, mono16=True)]
    e = tracking_errors(CLUTTER, frames, points.ids, tracker.edge_normal)["P3"][1:]
    assert np.sqrt(np.mean(e ** 2)) < 0.045 and abs(e.mean()) < 0.025

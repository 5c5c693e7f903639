"""The tracker on the independent renderer's hard-mounted session, against the image positions its truth implies."""
from pathlib import Path

import numpy as np
import pytest

from bladevib_ros.bench.dev_truth import tracking_errors
from bladevib_ros.core.tracker import MultiPointTracker
from bladevib_ros.io.bag import SessionBag
from bladevib_ros.io.points import load_points
from bladevib_ros.io.rectified import bag_frames

HARDMOUNT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "dev_sessions" / "dev_hardmount_ambient"
FRAMES = 400  # the camera rolls by up to 0.71 deg within them


@pytest.mark.slow
@pytest.mark.skipif(not HARDMOUNT.is_dir(), reason="../shared/data/dev_sessions not beside the repo")
def test_hard_mounted_session_fixed_points_and_blade_edges():
    points = load_points(HARDMOUNT / "points.yaml")
    tracker = MultiPointTracker(points)
    with SessionBag(HARDMOUNT) as session:
        frames = [tracker.update(grey, stamp) for _, (stamp, grey) in zip(range(FRAMES), bag_frames(session, mono16=True))]
    errors = tracking_errors(HARDMOUNT, frames, points.ids, tracker.edge_normal)
    for i, pid in enumerate(points.ids):
        assert all(f.valid[i] for f in frames), pid
        e = errors[pid]
        if pid.startswith("F"):  # roll-free: 0.07 / 0.06 px RMS with a translation-scale fit
            assert e.ndim == 2 and np.sqrt(np.mean(e ** 2)) < 0.03, pid
        else:  # across the edge, in px along x (the blade bends along x); P3/P4 0.08 / 0.07 px with the edge model
            assert e.ndim == 1 and np.sqrt(np.mean(e ** 2)) < 0.05, pid

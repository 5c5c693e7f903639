"""bench/budget: the track variants replace exactly the error source they name."""
import numpy as np

from bladevib_ros.bench.budget import variant
from bladevib_ros.core.types import PointsConfig, PointSpec, TrackFrame
from bladevib_ros.pipeline import PipelineStats, TrackedSession


def _session(n_frames: int = 6):
    points = PointsConfig((PointSpec("P1", "blade", 10.0, 10.0, 32, 32), PointSpec("F1", "fixed", 50.0, 10.0, 48, 48),
                           PointSpec("F2", "fixed", 50.0, 90.0, 48, 48)), "x", 800.0)
    rng = np.random.default_rng(0)
    true_xy = np.array([[[10.0, 10.0], [50.0, 10.0], [50.0, 90.0]]]) + rng.normal(0, 2, (n_frames, 3, 2))
    true_xy[0] = [[10.0, 10.0], [50.0, 10.0], [50.0, 90.0]]
    offset = np.array([[0.0, 0.0], [0.03, -0.02], [-0.01, 0.04]])  # the first frame's template noise
    noise = rng.normal(0, 0.01, true_xy.shape)
    measured = true_xy + noise + offset
    measured[0] = true_xy[0]  # the first frame is the reference: exactly where points.yaml says
    tracks = [TrackFrame(i, m[:, 0].copy(), m[:, 1].copy(), np.ones(3), np.ones(3), np.ones(3, bool))
              for i, m in enumerate(measured)]
    return TrackedSession(None, points, None, None, tracks, [], PipelineStats()), true_xy, noise, offset


def _xy(session):
    return np.array([np.column_stack([t.x, t.y]) for t in session.tracks])


def test_the_first_frame_offset_of_the_fixed_points_is_removed_and_nothing_else():
    tracked, true_xy, noise, offset = _session()
    got = _xy(variant(tracked, true_xy, "fixed points' first-frame offset removed"))
    np.testing.assert_array_equal(got[0], true_xy[0])
    fixed_err = got[1:, 1:] - true_xy[1:, 1:]
    np.testing.assert_allclose(fixed_err, noise[1:, 1:] - noise[1:, 1:].mean(axis=0), atol=1e-12)
    np.testing.assert_array_equal(got[:, 0], _xy(tracked)[:, 0])  # the blade point is left as measured
    np.testing.assert_allclose(_xy(tracked)[1:, 1:] - true_xy[1:, 1:], noise[1:, 1:] + offset[1:], atol=1e-12)  # input untouched


def test_true_variants_replace_only_their_points():
    tracked, true_xy, _, _ = _session()
    np.testing.assert_array_equal(_xy(variant(tracked, true_xy, "all tracks true")), true_xy)
    fixed_true = _xy(variant(tracked, true_xy, "fixed points true"))
    np.testing.assert_array_equal(fixed_true[:, 1:], true_xy[:, 1:])
    np.testing.assert_array_equal(fixed_true[:, 0], _xy(tracked)[:, 0])
    blade_true = _xy(variant(tracked, true_xy, "blade points true"))
    np.testing.assert_array_equal(blade_true[:, 0], true_xy[:, 0])
    np.testing.assert_array_equal(blade_true[:, 1:], _xy(tracked)[:, 1:])

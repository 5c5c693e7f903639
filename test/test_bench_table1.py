"""Table 1 benchmark: baselines behind the tracker's interface, through the pipeline's own frame loop."""
from pathlib import Path

import numpy as np
import pytest

from bladevib_ros.bench import table1
from bladevib_ros.bench.table1 import BaselineTracker, Row, Timed
from bladevib_ros.core.baselines import NCCMatch
from bladevib_ros.core.tracker import FrameError, TrackerParams
from bladevib_ros.io.points import parse_points
from bladevib_ros.pipeline import PipelineStats, track_frames

from tracker_data import fork_frame, fourier_shift

KNOBS = [(305.0, 110.0), (365.0, 110.0)]
SHIFTS = [(0.0, 0.0), (0.4, -0.3), (1.3, 0.6), (-0.7, 0.9), (2.2, -1.1)]
PERIOD_NS = 20_000_000


def _points():
    return parse_points({"points": [{"id": f"P{i + 1}", "x": x, "y": y, "size": 32} for i, (x, y) in enumerate(KNOBS)]})


def _frames():
    img = fork_frame()
    return [np.clip(fourier_shift(img, *d) * 255, 0, 255).round().astype(np.uint8) for d in SHIFTS]


def test_baseline_through_track_frames_gives_the_tracker_frames():
    frames = _frames()
    stamps = [k * PERIOD_NS for k in range(len(frames))]
    # a stamp going backwards after frame 2: the pipeline's frame clock refuses it for every tracker alike
    stream = list(zip(stamps, frames))
    stream.insert(3, (stamps[1], frames[0]))
    stats, first = PipelineStats(), []
    timed = []

    def make(pts, _params):
        timed.append(Timed(BaselineTracker(NCCMatch(), pts)))
        return timed[-1]

    out = list(track_frames(stream, _points(), TrackerParams(), stats, first, make_tracker=make))
    assert stats.stamps_backwards == 1 and len(first) == 1 and first[0] is frames[0]
    assert [tr.stamp_ns for tr in out] == stamps
    assert len(timed) == 1 and len(timed[0].cpu_s) == len(frames)
    truth = np.array(KNOBS)[None] + np.array(SHIFTS)[:, None, :]
    xy = np.stack([[tr.x, tr.y] for tr in out], axis=0).transpose(0, 2, 1)
    assert np.array_equal(xy[0], np.array(KNOBS))  # the first frame reports the points.yaml positions
    assert np.abs(xy - truth).max() < 0.1  # NCC with a parabolic peak: sub-pixel, not better
    assert np.abs(xy[2:] - xy[1]).max() > 0.5  # and it does follow the motion
    for tr in out:
        assert tr.valid.dtype == bool and tr.valid.all()
        assert tr.x.dtype == np.float64 and np.array_equal(tr.scale, np.ones(2)) and np.isnan(tr.confidence).all()


class _Jumpy:
    """A baseline that loses point 2 (NaN) on every update."""

    def init(self, grey, points):
        self.xy = np.array([[p.x, p.y] for p in points.points], float)

    def update(self, grey):
        xy = self.xy + 1.0
        xy[1] = np.nan
        return xy, np.ones(len(xy), bool)


def test_non_finite_position_is_invalid_and_size_change_refused():
    frames = _frames()
    tr = BaselineTracker(_Jumpy(), _points())
    tr.update(frames[0], 0)
    f = tr.update(frames[1], 1)
    assert f.valid.tolist() == [True, False] and f.x[0] == KNOBS[0][0] + 1
    with pytest.raises(FrameError):
        tr.update(frames[1][:-2], 2)


def test_missing_contrib_trackers_are_marked_not_available(monkeypatch):
    monkeypatch.setattr(table1, "opencv_available", lambda kind: False)
    ms = table1.methods()
    names = [m.name for m in ms]
    assert "OpenCV CSRT" in names and "OpenCV KCF" in names
    absent = [m for m in ms if m.make is None]
    assert [m.name for m in absent] == ["OpenCV CSRT", "OpenCV KCF"]
    rows = [table1.measure(Path("/nonexistent"), "ideal", m, None) for m in absent]  # needs no session
    rows.append(Row("ideal", ms[0].name, True, rmse_mm=1.5, rho=0.99, r2=0.98, frames=10, modes="3/3"))
    text = table1.render(rows, ["ideal"], [ms[0].name] + [m.name for m in absent], "test")
    assert "| OpenCV CSRT | not available |" in text and "| OpenCV KCF | not available |" in text
    assert f"| {ms[0].name} | 1.50 | 0.9900 | 0.9800 |" in text


def test_quick_run_leaves_csrt_to_the_full_run(monkeypatch):
    monkeypatch.setattr(table1, "opencv_available", lambda kind: True)
    quick = {m.name: m for m in table1.methods(quick=True)}
    assert quick["OpenCV CSRT"].make is None and quick["OpenCV KCF"].make is not None
    assert all(m.make is not None for m in table1.methods())
    rows = [table1.measure(Path("/nonexistent"), "ideal", quick["OpenCV CSRT"], None)]
    text = table1.render(rows, ["ideal"], ["OpenCV CSRT"], "test")
    assert "| OpenCV CSRT | full run only |" in text and "left out of the quick run" in text
    assert "not available in this OpenCV build" not in text

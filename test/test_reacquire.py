"""Confidence and re-acquisition of the tracker: a point that is lost comes back; objects that change."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from bladevib_ros.core.confidence import peak_confidence, ramp
from bladevib_ros.core.reacquire import Search, SearchParams, search_centres, searched_this_frame
from bladevib_ros.core.tracker import MultiPointTracker, TrackerParams
from bladevib_ros.io.points import parse_points

from tracker_data import fork_frame, fourier_shift

KNOB = (305.0, 110.0)
TRACKING_DEV = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "tracking_dev"


def _point(x, y, w, h=None):
    return parse_points({"points": [{"id": "P1", "x": x, "y": y, "size": [w, h or w]}]})


def test_ramps_are_half_at_the_threshold_and_clipped():
    assert ramp(0.8, 0.8, 1.0) == 0.5 and ramp(1.0, 0.8, 1.0) == 1.0 and ramp(0.2, 0.8, 1.0) == 0.0
    assert ramp(np.nan, 0.8, 1.0) == 0.0
    # an occluder halves the peak: below 0.5 although the PSR is high in absolute terms
    assert peak_confidence(np.array([15.0]), np.array([40.0]), 8.0, 0.5)[0] < 0.5
    assert peak_confidence(np.array([38.0]), np.array([40.0]), 8.0, 0.5)[0] > 0.9


def test_search_grows_to_the_whole_frame_and_visits_every_window():
    shape, prm = (120, 200), SearchParams(near_windows=4, far_windows=6, growth=1.5, frame_windows=16)
    centres = search_centres(np.array([100.0, 60.0]), 200, (20.0, 20.0), shape)
    d = np.hypot(*(centres - (100, 60)).T)
    assert np.all(np.diff(d) >= 0) and d[0] > 0  # nearest first, not the tracking window itself
    assert centres[:, 0].min() == 0 and centres[:, 0].max() == 200 - 20 and centres[:, 1].max() == 100
    search, seen = Search(20.0), set()
    for _ in range(40):
        part = search.windows(np.array([100.0, 60.0]), (20.0, 20.0), shape, prm)
        assert np.array_equal(part[:4], centres[:4])  # the nearest in every frame
        seen |= {tuple(c) for c in part}
    assert search.radius_px == 200 and seen == {tuple(c) for c in centres}


def test_lost_points_share_a_bounded_number_of_correlations_per_frame():
    """However many points are lost, one frame's search costs at most frame_windows correlations (each
    searched point's windows plus its re-centring), and every lost point takes its turn."""
    prm, shape = SearchParams(frame_windows=8), (720, 1280)
    for n_lost in (1, 2, 5, 9, 20):
        turns = [searched_this_frame(prm, n_lost, t) for t in range(n_lost)]
        cost = [len(Search(32.0).windows(np.array([640.0, 360.0]), (16.0, 16.0), shape, prm, n_lost)) + 1
                for _ in turns[0]]
        assert sum(cost) <= prm.frame_windows or len(turns[0]) == 1
        assert set(np.concatenate(turns)) == set(range(n_lost))


def test_a_covered_point_that_moved_far_is_found_again():
    """Covered for 6 frames while the scene jumps 70 px (beyond the 64 px tracking window): invalid with a
    confidence below 0.5 and never a copy of an old position as valid; found again within a few frames by the
    growing search, to 0.02 px."""
    base = fork_frame()
    tr = MultiPointTracker(_point(*KNOB, 32))
    truth_dx = [0.2 * k if k < 10 else 70.0 + 0.2 * k for k in range(30)]
    out = []
    for k, dx in enumerate(truth_dx):
        im = fourier_shift(base, dx, 0.0)
        if 8 <= k < 14:
            x0 = int(KNOB[0] + dx) - 30
            im[80:140, max(x0, 0):x0 + 60] = 0.4  # a flat occluder over the point
            im[80:140, 240:370] = 0.4  # and over where it was before the jump
        fr = tr.update(np.clip(im * 255, 0, 255).astype(np.uint8), k)
        out.append((bool(fr.valid[0]), float(fr.confidence[0]), float(fr.x[0]) - KNOB[0] - dx))
    valid = np.array([v for v, _, _ in out])
    conf = np.array([c for _, c, _ in out])
    err = np.array([e for _, _, e in out])
    assert np.array_equal(valid, conf >= 0.5)
    assert valid[:8].all() and not valid[9:14].any()
    assert valid[20:].all(), valid
    assert np.abs(err[valid]).max() < 0.02


def test_a_zoom_of_2_5x_is_followed():
    """Real texture zoomed about the point from 1 to 2.5 over 60 frames (1.5 %/frame): valid throughout, scale
    within 2 %, centre within 0.5 px."""
    base = (fork_frame() * 255).astype(np.float32)
    cx, cy = KNOB
    tr = MultiPointTracker(_point(cx, cy, 40))
    for k, z in enumerate(np.geomspace(1.0, 2.5, 61)):
        m = np.float32([[z, 0, cx * (1 - z)], [0, z, cy * (1 - z)]])
        im = cv2.warpAffine(base, m, base.shape[::-1], flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
        fr = tr.update(np.clip(im, 0, 255).astype(np.uint8), k)
        assert fr.valid[0] and abs(fr.scale[0] / z - 1) < 0.02, (k, z, fr.scale[0])
        assert np.hypot(fr.x[0] - cx, fr.y[0] - cy) < 0.5


def test_without_the_fallback_a_changing_object_is_lost():
    """The fallback is what keeps a non-rigid object: switched off, the reference alone loses it at times."""
    seq = TRACKING_DEV / "jogging"
    if not (seq / "groundtruth_xywh.txt").is_file():
        pytest.skip(f"shared data not found: {seq}")
    from bladevib_ros.bench import otb

    s = otb.load_sequence(seq)
    s = otb.Sequence(s.name, s.files[:60], s.truth_xywh[:60])
    frames = otb.grey_frames(s)
    assert otb.run_ours(s, frames, TrackerParams(dsst_fallback=False)).valid_fraction < 0.9
    assert otb.run_ours(s, frames).valid_fraction == 1.0


def test_jogging_occlusion_by_a_lamp_post_is_invalid_then_recovered():
    """OTB Jogging-1: the jogger is hidden by a lamp post around frames 69-77. Invalid there, valid again after,
    success AUC above CSRT's 0.53 on the same frames (docs/bench/tracking.md)."""
    seq = TRACKING_DEV / "jogging"
    if not (seq / "groundtruth_xywh.txt").is_file():
        pytest.skip(f"shared data not found: {seq}")
    from bladevib_ros.bench import otb

    s = otb.load_sequence(seq)
    tr = MultiPointTracker(parse_points(otb.points_yaml(s.truth_xywh[0])))
    valid = np.array([tr.update(img, k).valid[0] for k, img in enumerate(otb.grey_frames(s))])
    assert valid[:68].all() and not valid[70:77].any() and valid[80:].mean() > 0.98
    assert otb.run_ours(s, otb.grey_frames(s)).auc > 0.7


def test_displacement_noise_follows_the_image_noise():
    """The per-point noise estimate (from the refinement's residual) against the RMS error of a static textured
    point under Gaussian noise of 2 and 6 DN (the first frame, the reference, is noisy too): within a factor
    2.5 (the residual holds the interpolation's error as well), and about 3x apart."""
    base = fork_frame()
    est, actual = [], []
    for sigma in (2 / 255, 6 / 255):
        rng = np.random.default_rng(4)
        tr = MultiPointTracker(_point(*KNOB, 32))
        xs = [tr.update(base + rng.normal(0, sigma, base.shape).astype(np.float32), k).x[0] for k in range(60)]
        actual.append(np.sqrt(np.mean(np.square(np.array(xs[20:]) - KNOB[0]))))
        est.append(tr.displacement_sd_px[0])
    assert all(0.5 < e / a < 2.5 for e, a in zip(est, actual)), (est, actual)
    assert 2.0 < est[1] / est[0] < 4.5

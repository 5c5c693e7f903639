"""MultiPointTracker on real texture with known motion: sub-pixel, illumination, occlusion, edges."""
import numpy as np
import pytest

from bladevib_ros.core import subpixel
from bladevib_ros.core.subpixel import ReferenceTemplate
from bladevib_ros.core.tracker import FrameError, MultiPointTracker, TrackerParams
from bladevib_ros.io.points import parse_points

from tracker_data import clutter, fork_frame, fourier_shift

KNOBS = [(305.0, 110.0), (365.0, 110.0)]  # the two textured knobs of the fork


def _points(xy, size=32):
    return parse_points({"points": [{"id": f"P{i}", "x": x, "y": y, "size": size} for i, (x, y) in enumerate(xy)]})


def test_fractional_shifts_of_real_texture():
    img = fork_frame()
    tr = MultiPointTracker(_points(KNOBS))
    tr.update(img, 0)
    rng = np.random.default_rng(0)
    err = []
    for k in range(1, 13):
        d = rng.uniform(-2, 2, 2)
        fr = tr.update(fourier_shift(img, *d), k)
        assert fr.valid.all()
        err.append(np.stack([fr.x - np.array(KNOBS)[:, 0] - d[0], fr.y - np.array(KNOBS)[:, 1] - d[1]]))
    rms = np.sqrt(np.mean(np.square(err)))
    assert rms < 0.005, rms


def test_dsst_alone_is_not_sub_pixel_but_refinement_is():
    img = fork_frame()
    d = (0.37, -0.21)
    moved = fourier_shift(img, *d)
    coarse = MultiPointTracker(_points(KNOBS), TrackerParams(refine=False))
    fine = MultiPointTracker(_points(KNOBS))
    for tr in (coarse, fine):
        tr.update(img, 0)
    e_coarse = np.abs(coarse.update(moved, 1).x - np.array(KNOBS)[:, 0] - d[0]).max()
    e_fine = np.abs(fine.update(moved, 1).x - np.array(KNOBS)[:, 0] - d[0]).max()
    assert e_fine < 0.01 < e_coarse


def test_dsst_scale_jump_corrected_by_lk_keeps_the_point_valid(monkeypatch):
    """The DSST's scale filter, trained on one frame, can jump by 2-3 steps (2 % each); LK against the first-frame
    reference brings the scale back. The look-alike check must compare LK's scale with the point's last valid
    scale, not with the DSST's jumped one (the old check lost ideal/illumination F1 in frames 6/9)."""
    from bladevib_ros.core.dsst import DSSTBank

    img = fork_frame()
    tr = MultiPointTracker(_points(KNOBS))
    tr.update(img, 0)
    detect_scale = DSSTBank.detect_scale

    def jumped(self, *args, **kwargs):
        factor, spectra = detect_scale(self, *args, **kwargs)
        return factor * 1.02 ** 3, spectra  # three steps up while the true scale is 1

    monkeypatch.setattr(DSSTBank, "detect_scale", jumped)
    d = (0.31, -0.17)
    fr = tr.update(fourier_shift(img, *d), 1)
    assert fr.valid.all()
    np.testing.assert_allclose(fr.scale, 1.0, atol=0.005)
    np.testing.assert_allclose(fr.x - np.array(KNOBS)[:, 0], d[0], atol=0.01)


def test_a_fast_approach_is_tracked_with_the_scale_filter_every_4th_frame_as_with_every_frame():
    """Zoom 0.8 % per frame about the image centre (1.6x in 60 frames; a UAV closing in at 5 m/s from 10 m at
    60 fps): the default (scale filter every 4th frame, LK refining the scale each frame) stays within 0.05 px
    and 0.3 % of scale, as the filter every frame does."""
    import cv2

    img = np.clip(fork_frame() * 255, 0, 255).astype(np.uint8)
    c = np.array([img.shape[1] / 2, img.shape[0] / 2])
    assert TrackerParams().scale_interval_frames == 4
    errors = {}
    for n in (1, 4):
        tr = MultiPointTracker(_points(KNOBS), TrackerParams(scale_interval_frames=n))
        err = []
        for k in range(60):
            z = 1.008 ** k
            fr = tr.update(cv2.warpAffine(img, np.array([[z, 0, (1 - z) * c[0]], [0, z, (1 - z) * c[1]]]),
                                          img.shape[::-1], flags=cv2.INTER_CUBIC), k)
            truth = c + z * (np.array(KNOBS) - c)
            assert fr.valid.all() and np.all(np.abs(fr.scale / z - 1) < 0.003), (n, k, fr.scale / z)
            err.append(np.hypot(fr.x - truth[:, 0], fr.y - truth[:, 1]))
        errors[n] = np.array(err)
    assert errors[4].max() < 0.05 and abs(errors[4].max() - errors[1].max()) < 0.005, errors


def _filtered_frames(monkeypatch) -> list[int]:
    """The frame indices in which a tracker runs the DSST translation filter (filled as it tracks)."""
    ran: list[int] = []
    with_filter = MultiPointTracker._track_with_filter

    def counted(self, f):
        ran.append(self.frames)
        with_filter(self, f)

    monkeypatch.setattr(MultiPointTracker, "_track_with_filter", counted)
    return ran


def _knobs_moving(n_frames: int, seed: int = 2):
    """The fork's knobs moving on a 0.6 px-amplitude sine (7 px/s at 60 fps) with 1/255 sensor noise."""
    img = fork_frame()
    rng = np.random.default_rng(seed)
    for k in range(n_frames):
        d = (0.6 * np.sin(k / 3), 0.4 * np.cos(k / 4))
        yield fourier_shift(img, *d) + rng.normal(0, 1 / 255, img.shape).astype(np.float32), d


def test_between_every_4th_frame_lk_alone_gives_the_tracks_of_the_filter_every_frame(monkeypatch):
    assert TrackerParams().translation_interval_frames == 4
    ran = _filtered_frames(monkeypatch)
    tracks = {}
    for n in (1, 4):
        ran.clear()
        tr = MultiPointTracker(_points(KNOBS), TrackerParams(translation_interval_frames=n))
        tracks[n] = np.array([(fr.x, fr.y) for fr in (tr.update(im, k) for k, (im, _) in enumerate(_knobs_moving(40)))])
        if n == 4:  # frame 1 has no steady photometry yet
            assert ran == [1] + list(range(4, 40, 4)), ran
        else:
            assert ran == list(range(1, 40))
    assert np.abs(tracks[4] - tracks[1]).max() < 0.002
    ran.clear()
    dsst_alone = MultiPointTracker(_points(KNOBS), TrackerParams(refine=False))
    for k, (im, _) in enumerate(_knobs_moving(9)):
        dsst_alone.update(im, k)
    assert ran == list(range(1, 9))  # without LK the filter is the measurement


def test_a_flash_sends_a_frame_between_to_the_filter(monkeypatch):
    """The NCC is blind to a gain; the grey level under the template is not. The frame after the flash steps back
    and runs the filter too; then LK alone again."""
    ran = _filtered_frames(monkeypatch)
    tr = MultiPointTracker(_points(KNOBS))
    for k, (im, _) in enumerate(_knobs_moving(16)):
        assert tr.update(im * (1.3 if k == 10 else 1.0), k).valid.all()
    assert 9 not in ran and {10, 11} <= set(ran) and not {13, 14, 15} & set(ran), ran


def test_nan_pixels_on_a_frame_between_send_it_to_the_filter_and_lose_nothing(monkeypatch):
    """NaN over point 0 in frame 10 (a frame between), a NaN frame 13: those points are invalid there and keep
    their last position; the tracking goes on as before."""
    ran = _filtered_frames(monkeypatch)
    tr = MultiPointTracker(_points(KNOBS))
    out = []
    for k, (im, d) in enumerate(_knobs_moving(16)):
        if k == 10:
            im[90:130, 290:320] = np.nan
        if k == 13:
            im[:] = np.nan
        with np.errstate(invalid="ignore"):
            fr = tr.update(im, k)
        out.append((fr.valid.copy(), fr.x - np.array(KNOBS)[:, 0] - d[0], fr.x.copy()))
    assert {10, 13} <= set(ran)
    assert list(out[10][0]) == [False, True] and not out[13][0].any()
    assert out[10][2][0] == out[9][2][0] and np.array_equal(out[13][2], out[12][2])  # the last good position
    assert all(v.all() and np.abs(e).max() < 0.02 for v, e, _ in out[:10] + out[11:13] + out[14:])


def test_illumination_ramp_and_occlusion():
    base = fork_frame() * 0.45
    tr = MultiPointTracker(_points(KNOBS))
    rng = np.random.default_rng(1)
    valid, err = [], []
    for k in range(40):
        dx = 0.5 * np.sin(k / 5)
        im = fourier_shift(base, dx, 0) * (1 + min(k, 30) / 30) + rng.normal(0, 1 / 255, base.shape)  # x2 in 30 frames
        if 20 <= k < 26:
            im[80:140, 280:330] = 0.4  # a flat occluder over point 0
        fr = tr.update(np.clip(im * 255, 0, 255).astype(np.uint8), k)
        valid.append(fr.valid.copy())
        err.append(fr.x - np.array(KNOBS)[:, 0] - dx)
    valid, err = np.array(valid), np.array(err)
    assert valid[:, 1].all() and valid[:20, 0].all() and valid[26:, 0].all()
    assert not valid[21:26, 0].any()  # lost while covered
    ok = valid
    assert np.sqrt(np.mean(err[ok] ** 2)) < 0.02  # 8-bit quantised, noisy, x2 brighter


def test_edge_point_measures_across_the_edge():
    # a vertical step edge: only x is observable
    x = np.arange(200, dtype=np.float32)
    img = np.tile(1 / (1 + np.exp(-(x - 100.3) / 1.2)), (160, 1)).astype(np.float32) * 0.6 + 0.2
    tr = MultiPointTracker(_points([(100.0, 80.0)]))
    tr.update(img, 0)
    assert abs(abs(tr.edge_normal[0, 0]) - 1) < 1e-3
    for k, (dx, dy) in enumerate([(0.3, 1.0), (-0.45, -2.0), (0.12, 0.5)], start=1):
        fr = tr.update(fourier_shift(img, dx, dy), k)
        assert fr.valid[0]
        assert abs(fr.x[0] - 100.0 - dx) < 0.01
        assert fr.y[0] == pytest.approx(80.0, abs=1e-6)  # held: not observable along the edge


def _fork_with_tilted_edge(tilt: float = 0.1) -> tuple[np.ndarray, tuple[float, float]]:
    """The fork frame with a smooth edge x = 520 + tilt (y - 210) pasted on its right (a blade's leading edge)."""
    img = fork_frame()
    yy, xx = np.mgrid[0:img.shape[0], 400:img.shape[1]]
    img[:, 400:] = 0.2 + 0.6 / (1 + np.exp(-(xx - 520 - tilt * (yy - 210)) / 1.5))
    return img, (520.0, 210.0)


def test_edge_point_along_edge_predicted_from_textured_points():
    # drift along a tilted edge: holding the along-edge coordinate would read tilt * dy (1 px) across it
    img, edge = _fork_with_tilted_edge()
    for with_textured in (True, False):
        tr = MultiPointTracker(_points(([edge] + KNOBS) if with_textured else [edge]))
        tr.update(img, 0)
        assert np.isnan(tr.edge_normal[0]).any() == False and np.isnan(tr.edge_normal[1:]).all()  # noqa: E712
        err = []
        for k, (dx, dy) in enumerate([(0.3, 4.0), (-0.4, 8.0), (0.2, 10.5), (0.1, 12.0)], start=1):
            fr = tr.update(fourier_shift(img, dx, dy), k)
            assert fr.valid.all()
            err.append((fr.x[0] - edge[0] - dx, fr.y[0] - edge[1] - dy))
        err = np.abs(np.array(err))
        if with_textured:
            assert err.max() < 0.02, err  # along the edge: the knobs' motion; across: measured
        else:  # fallback, no well-conditioned point: along-edge held, the tilt leaks into x
            assert err[-1, 1] > 11 and err[-1, 0] > 0.5


def test_edge_point_not_redetected_on_an_occluder_border():
    # an occluder with a straight vertical border ~ a template size from the edge covers the point, then leaves
    img, edge = _fork_with_tilted_edge(tilt=0.0)
    tr = MultiPointTracker(_points([edge] + KNOBS))
    tr.update(img, 0)
    valid, err = [], []
    for k in range(1, 16):
        dx = 0.5 * np.sin(k / 3)
        im = fourier_shift(img, dx, 0.0)
        if 4 <= k < 10:
            im[150:270, 490:545] = 0.2  # flat dark blob: its right border is an edge like the point's, 25 px right
        fr = tr.update(im, k)
        valid.append(fr.valid[0])
        err.append(np.hypot(fr.x[0] - edge[0] - dx, fr.y[0] - edge[1]))
    valid, err = np.array(valid), np.array(err)
    assert not valid[3:9].any()  # covered: lost, never valid on the blob's border
    assert valid[:3].all() and valid[10:].all() and err[valid].max() < 0.02


def test_reference_template_flags_edges_only():
    img = fork_frame()
    assert ReferenceTemplate(img, *KNOBS[0], 32, 32).edge_normal is None


def test_size_change_and_reset():
    img = fork_frame()
    tr = MultiPointTracker(_points(KNOBS))
    tr.update(img, 0)
    with pytest.raises(FrameError):
        tr.update(img[:400], 1)
    tr.reset_points(_points([(KNOBS[0][0] + 1.0, KNOBS[0][1])]))
    fr = tr.update(img[:400], 2)  # re-initialised on the new size
    assert fr.x.shape == (1,) and fr.x[0] == KNOBS[0][0] + 1.0 and fr.valid[0]
    with pytest.raises(FrameError):
        tr.update(np.zeros((4, 4, 3), np.uint8), 3)


def test_static_point_does_not_drift():
    img = fork_frame() * 0.8
    tr = MultiPointTracker(_points(KNOBS, size=48))
    rng = np.random.default_rng(2)
    pos = []
    for k in range(200):
        fr = tr.update(img + rng.normal(0, 1 / 255, img.shape).astype(np.float32), k)  # 1 DN sensor noise
        assert fr.valid.all()
        pos.append(np.stack([fr.x, fr.y], axis=1) - np.array(KNOBS))
    pos = np.array(pos)
    assert np.abs(pos).max() < 0.02  # jitter from the noise (template and frame), no walk
    np.testing.assert_allclose(pos[-50:].mean(axis=0), pos[1:51].mean(axis=0), atol=0.003)


def _blade_over_clutter(n_frames: int = 30, swing_px: float = 1.2):
    """A uniform blade (Φ-blurred edge x = 400 + 0.08 (y − 210), as the simulator composites it) swinging
    ``swing_px`` across a cluttered background that drifts on its own; a bright patch beside the edge makes the
    template 2-D.

    Yields (frame, blade dx, background (bx, by)); the blade point's truth is (400 + dx, 210 + by)."""
    from scipy.special import ndtr

    img = clutter(seed=0)
    img[200:214, 380:394] = 0.8
    yy, xx = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    for k in range(n_frames):
        bx, by = 1.5 * np.sin(k / 4), 0.8 * np.cos(k / 5) - 0.8
        dx = swing_px * np.sin(k / 4) + bx
        alpha = ndtr((xx - 400.0 - dx - 0.08 * (yy - 210.0 - by)) / 0.7)
        yield fourier_shift(img, bx, by) * (1 - alpha) + 0.6 * alpha, dx, (bx, by)


BLADE_POINTS = parse_points({"points": [{"id": "P1", "role": "blade", "x": 400.0, "y": 210.0, "size": 32},
                                        {"id": "F1", "role": "fixed", "x": 150.0, "y": 120.0, "size": 32},
                                        {"id": "F2", "role": "fixed", "x": 250.0, "y": 320.0, "size": 32}]})


def test_blade_edge_with_one_uniform_side_is_an_edge():
    frame, _, _ = next(_blade_over_clutter(1))
    ref = ReferenceTemplate(frame, 400.0, 210.0, 32, 32, one_sided=True)
    assert ReferenceTemplate(frame, 400.0, 210.0, 32, 32).edge_normal is None  # the Hessian test: textured
    assert ref.side is not None and ref.side.normal[0] > 0  # towards the blade
    true_normal = np.array([1.0, -0.08]) / np.hypot(1.0, 0.08)
    assert np.degrees(np.arccos(ref.edge_normal @ true_normal)) < 3.0
    assert ReferenceTemplate(frame, 150.0, 120.0, 32, 32, one_sided=True).side is None  # clutter: no uniform side
    assert ReferenceTemplate(fork_frame(), *KNOBS[0], 32, 32, one_sided=True).side is None


def test_a_side_mask_over_the_whole_template_leaves_no_far_side_to_watch():
    """A band beyond the edge as wide as the template: no far side is left (this divided by zero)."""
    frame, _, _ = next(_blade_over_clutter(1))
    ref = ReferenceTemplate(frame, 400.0, 210.0, 32, 32, one_sided=True, side_band_px=40.0)
    assert ref.edge_model is not None and ref._far_wsum == 0 and not ref._far_watch
    assert ref.refine(frame, 400.3, 210.0).converged


def _sky_over_dirty_blade(lean_deg: float) -> np.ndarray:
    """A uniform sky left of a blade edge leaning ``lean_deg`` from the image's y axis (x = 160 + tan(lean)(y - 120),
    Φ-blurred, σ 0.8), the blade darker, with dirt spots a few px inside it (as the simulator's hard_mounted P4)."""
    from scipy.special import ndtr

    yy, xx = np.mgrid[0:240, 0:320].astype(float)
    t = np.tan(np.radians(lean_deg))
    alpha = ndtr((xx - 160.0 - t * (yy - 120.0)) * np.cos(np.radians(lean_deg)) / 0.8)
    img = 0.85 * (1 - alpha) + 0.6 * alpha
    for dx, dy, r, depth in ((3, 10, 1.5, 0.2), (7, -4, 1.5, 0.1), (10, -12, 1.5, 0.15)):
        img -= depth * np.exp(-((xx - 160 - dx) ** 2 + (yy - 120 - dy) ** 2) / (2 * r * r)) * alpha
    return (img + np.random.default_rng(0).normal(0, 0.003, img.shape)).astype(np.float32)


def test_one_sided_edge_normal_is_turned_onto_the_edge(monkeypatch):
    """The uniform-side search lands 5.3 deg off where dirt lies near the edge; the per-strip shifts of the fitted
    step turn the line onto the edge (an error along the edge leaks into the measure axis by this angle)."""
    true_normal = np.array([1.0, -np.tan(np.radians(2.3))])
    true_normal /= np.linalg.norm(true_normal)
    frame = _sky_over_dirty_blade(2.3)

    def angle_error_deg():
        ref = ReferenceTemplate(frame, 160.0, 120.0, 32, 32, one_sided=True)
        assert ref.edge_model is not None
        return np.degrees(np.arccos(min(1.0, abs(ref.edge_normal @ true_normal))))

    turned = angle_error_deg()
    monkeypatch.setattr(subpixel, "EDGE_FIT_PASSES", 1)  # the search's line, not turned
    assert turned < 1.0 < 3.0 < angle_error_deg(), turned


def test_blade_edge_over_moving_clutter_measured_across_the_edge():
    true_normal = np.array([1.0, -0.08]) / np.hypot(1.0, 0.08)
    rms = {}
    for one_sided in (False, True):
        tr = MultiPointTracker(BLADE_POINTS, TrackerParams(blade_edge_side=one_sided))
        err = []
        for k, (im, dx, (bx, by)) in enumerate(_blade_over_clutter()):
            fr = tr.update(im, k)
            assert fr.valid.all()
            err.append(true_normal @ (fr.x[0] - 400.0 - dx, fr.y[0] - 210.0 - by))
        rms[one_sided] = np.sqrt(np.mean(np.square(err)))
    assert rms[True] < 0.08 < 0.2 < rms[False], rms  # the background in the template biased the old LK (0.47)


def test_edge_template_is_longer_along_the_edge_where_the_edge_goes_on():
    """edge_length_factor: the blade edge's reference is 1.5 x 32 px along it, which averages more of the sensor
    noise and the clutter's pull; where the blade ends inside the longer window, the point keeps its 32 px."""
    true_normal = np.array([1.0, -0.08]) / np.hypot(1.0, 0.08)
    rng = np.random.default_rng(4)
    frames = [(im + rng.normal(0, 0.01, im.shape), dx, b) for im, dx, b in _blade_over_clutter()]
    rms = {}
    for factor in (1.0, 1.5):
        tr = MultiPointTracker(BLADE_POINTS, TrackerParams(edge_length_factor=factor))
        err = []
        for k, (im, dx, (bx, by)) in enumerate(frames):
            fr = tr.update(im.astype(np.float32), k)
            assert fr.valid.all()
            err.append(true_normal @ (fr.x[0] - 400.0 - dx, fr.y[0] - 210.0 - by))
        rms[factor] = np.sqrt(np.mean(np.square(err)))
        assert (tr._refs[0].w, tr._refs[0].h) == ((32, 48) if factor > 1 else (32, 32))
        assert (tr._refs[1].w, tr._refs[1].h) == (32, 32)  # a fixed point keeps its size
    assert rms[1.5] < 0.9 * rms[1.0], rms
    tip, _, _ = next(_blade_over_clutter(1))
    clean = clutter(seed=0)
    clean[200:214, 380:394] = 0.8
    tip[224:] = clean[224:]  # the blade ends 14 px below the point
    tr = MultiPointTracker(BLADE_POINTS, TrackerParams(edge_length_factor=1.5))
    tr.update(tip.astype(np.float32), 0)
    assert tr._refs[0].edge_normal is not None and (tr._refs[0].w, tr._refs[0].h) == (32, 32)


def test_blade_edge_over_clutter_lost_while_covered_then_found():
    true_normal = np.array([1.0, -0.08]) / np.hypot(1.0, 0.08)
    tr = MultiPointTracker(BLADE_POINTS)
    valid, err = [], []
    for k, (im, dx, (bx, by)) in enumerate(_blade_over_clutter(24)):
        if 10 <= k < 16:
            im[180:240, 370:430] = 0.3  # a flat occluder over the point; its border is a one-sided edge too
        fr = tr.update(im, k)
        valid.append(fr.valid[0])
        err.append(true_normal @ (fr.x[0] - 400.0 - dx, fr.y[0] - 210.0 - by))
    valid, err = np.array(valid), np.abs(err)
    assert valid[:10].all() and not valid[10:16].any() and valid[16:].all()
    assert err[:10].max() < 0.05 and err[16:].max() < 0.2, err


def test_a_weak_dsst_peak_leaves_a_one_sided_edge_in_view_to_its_edge_model(monkeypatch):
    """The DSST of a one-sided edge learns the clutter beyond it, and its peak weakens as that clutter changes
    while the edge is in plain view; the template search that would end a loss compares the template's plain blade
    side (near_complex P5: 0.3-0.45, lost for 112 frames). Here the peak is below ``psr_valid`` for six frames
    and the search finds nothing: the edge model still measures the point (before: lost from the first weak
    frame on, for good). An occluder in those frames (a one-sided edge over another level) is still refused."""
    from bladevib_ros.core.dsst import DSSTBank

    detect = DSSTBank.detect
    frame_no = {"k": 0}

    def weak_peak(self, img, pos, scale):  # the blade point's only (the fixed points are at x 150 and 250)
        det = detect(self, img, pos, scale)
        if 10 <= frame_no["k"] < 16:
            det.psr[:] = np.where(np.abs(pos[:, 0] - 400.0) < 30.0, np.minimum(det.psr, 2.0), det.psr)
        return det

    match = ReferenceTemplate.match
    monkeypatch.setattr(DSSTBank, "detect", weak_peak)
    monkeypatch.setattr(ReferenceTemplate, "match", lambda self, img, x, y, radius_px: (
        (x, y, 0.4) if self.edge_model is not None else match(self, img, x, y, radius_px)))
    true_normal = np.array([1.0, -0.08]) / np.hypot(1.0, 0.08)
    for occluded in (False, True):
        tr = MultiPointTracker(BLADE_POINTS, TrackerParams(translation_interval_frames=1))
        valid, err = [], []
        for k, (im, dx, (bx, by)) in enumerate(_blade_over_clutter(20)):
            frame_no["k"] = k
            if occluded and 10 <= k < 16:
                im[180:240, 370:430] = 0.3
            fr = tr.update(im, k)
            valid.append(fr.valid[0])
            err.append(true_normal @ (fr.x[0] - 400.0 - dx, fr.y[0] - 210.0 - by))
        valid = np.array(valid)
        if occluded:
            assert valid[:10].all() and not valid[10:16].any()
        else:
            assert valid.all() and np.abs(err).max() < 0.05, (valid, err)


def _blade_over_sliding_background(moving: bool, n_frames: int = 12):
    """A uniform blade edge at x = 400 (Φ, σ 0.7) over a background that is faint clutter (0.2 x) in x 384-400 in
    the first frame and strong clutter left of x = 376; ``moving``: the background slides 1.5 px per frame towards
    the blade (parallax), so the strong clutter reaches the band beyond the edge; else it moves with the blade
    (the edge's own object). Yields (frame, blade dx)."""
    from scipy.special import ndtr

    base = clutter(seed=3)
    yy, xx = np.mgrid[0:base.shape[0], 0:base.shape[1]]
    strength = np.clip((384.0 - xx) / 8.0, 0.0, 1.0)  # 0.2 x the clutter near the edge, full from x < 376
    back = 0.35 + (base - 0.35) * (0.2 + 0.8 * strength)
    for k in range(n_frames):
        dx = 0.6 * np.sin(k / 2)
        shift = dx + (1.5 * k if moving else 0.0)
        alpha = ndtr((xx - 400.0 - dx) / 0.7)
        yield fourier_shift(back, shift, 0.0) * (1 - alpha) + 0.6 * alpha, dx


@pytest.mark.parametrize("moving", [True, False])
def test_one_sided_edge_fits_the_background_slope_once_the_far_side_moves(moving):
    """A far side too uniform for the slope in the first frame gets it once clutter slides in behind the edge
    (before: never, and the clutter entering the band biased the edge up to 0.35 px); a far side moving with the
    edge keeps the plain model."""
    frames = list(_blade_over_sliding_background(moving))
    ref = ReferenceTemplate(frames[0][0], 400.0, 210.0, 32, 32, one_sided=True)
    assert ref.edge_model is not None and not ref.edge_model.ramp  # faint far side: no slope at first
    n = ref.edge_normal
    err = []
    for im, dx in frames[1:]:
        r = ref.refine(im, 400.0 + dx, 210.0)
        assert r.converged
        err.append(n @ (r.x - 400.0 - dx, r.y - 210.0))
    assert ref.edge_model.ramp == moving
    # moving: 0.057 px rms, 0.08 max (before: the slope never switched on, 0.15 rms growing to 0.35); else 0.001
    assert np.sqrt(np.mean(np.square(err))) < 0.07 and np.abs(err).max() < 0.1, err

"""ClutterMemory: the background of a blade edge remembered while it slides behind the edge (known truth)."""
import numpy as np
import pytest
from scipy.special import ndtr

from bladevib_ros.core import clutter as clutter_module
from bladevib_ros.core.clutter import ClutterMemory
from bladevib_ros.core.subpixel import ReferenceTemplate

from tracker_data import clutter, fourier_shift

NORMAL = np.array([1.0, -0.08]) / np.hypot(1.0, 0.08)  # the blade edge's normal, towards the blade (+x)


def _edge_over_sliding_clutter(n_frames: int, swing_px: float = 7.0, gain=lambda k: 1.0, seed: int = 1):
    """A uniform blade (0.6) right of an edge through (400, 210) with normal NORMAL (Φ, σ 0.7), vibrating
    4 px, over clutter that swings ``swing_px`` (7: enough to reveal the first frame's clutter under the edge)
    and drifts 0.1 px per frame towards the blade; brightness ``gain(k)``, sensor noise 0.004. Yields (frame,
    true edge shift along the normal)."""
    img = clutter(seed=0)
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    u = NORMAL[0] * (xx - 400.0) + NORMAL[1] * (yy - 210.0)
    for k in range(n_frames):
        bx = 0.1 * k - swing_px * np.sin(k / 15)
        shift = 4.0 * np.sin(2 * np.pi * k / 23)
        alpha = ndtr((u - shift) / 0.7)
        frame = gain(k) * (fourier_shift(img, bx, 0.05 * k) * (1 - alpha) + 0.6 * alpha)
        yield (frame + rng.normal(0.0, 0.004, frame.shape)).astype(np.float32), shift


def _track_edge(frames, memory: bool):
    """Errors across the edge (px) of the reference template's refinement, learning the clutter or not."""
    first, shift0 = frames[0]
    ref = ReferenceTemplate(first, 400.0, 210.0, 32, 48, one_sided=True, clutter_memory=memory)
    assert ref.edge_model is not None and (ref.clutter is not None) == memory
    x, y = 400.0, 210.0
    err = []
    for frame, shift in frames[1:]:
        r = ref.refine(frame, x, y, 1.0, False, 8, 1e-3)
        x, y = r.x, r.y
        ref.remember(frame, x, y)
        err.append(NORMAL @ (x - 400.0, y - 210.0) - (shift - shift0))
    return ref, np.array(err), (x, y)


def test_remembered_clutter_measures_the_edge_where_the_model_alone_is_biased():
    """Clutter sliding behind the edge has been seen in the open: over it the shift is unbiased. Measured over
    frames 100-200: 0.015 px RMS about the truth (mean -0.006), against the edge model's 0.035 px about a bias
    of 0.063 px (its per-strip background; the first frame's fit, hence the displacement, is biased too)."""
    frames = list(_edge_over_sliding_clutter(200))
    ref, err, _ = _track_edge(frames, memory=True)
    _, err_model, _ = _track_edge(frames, memory=False)
    assert ref.clutter.first_shift_px is not None
    late = slice(100, None)
    rms, rms_model = (np.sqrt(np.mean(e[late] ** 2)) for e in (err, err_model))
    assert rms < 0.025 and rms < 0.4 * rms_model, (rms, rms_model)


def test_where_the_first_frames_clutter_stays_covered_the_memory_takes_the_models_mean_bias():
    """Without the swing the clutter under the first frame's edge stays covered, and its fit cannot be redone
    over the memory: the memory's shift then takes the model's median over PROVISIONAL_FRAMES frames. Measured
    over frames 140-300: 0.017 px RMS about the mean against the model's 0.053; the means 0.062 and 0.069 px."""
    frames = list(_edge_over_sliding_clutter(300, swing_px=0.0))
    ref, err, _ = _track_edge(frames, memory=True)
    _, err_model, _ = _track_edge(frames, memory=False)
    assert ref.clutter._first is not None and ref.clutter.first_shift_px is not None  # provisional, not the first
    late = slice(clutter_module.PROVISIONAL_FRAMES + 20, None)
    spread, spread_model = (np.std(e[late]) for e in (err, err_model))
    assert spread < 0.7 * spread_model, (spread, spread_model)
    assert abs(err[late].mean() - err_model[late].mean()) < 0.03, (err[late].mean(), err_model[late].mean())


def test_the_memory_follows_an_illumination_ramp():
    """Brightness x1.5 over 2 s (60 fps): the clutter is found with its gain, and the edge stays unbiased."""
    frames = list(_edge_over_sliding_clutter(200, gain=lambda k: 1.0 + 0.5 * min(k / 120.0, 1.0)))
    ref, err, last = _track_edge(frames, memory=True)
    assert ref.clutter.first_shift_px is not None
    assert ref.clutter.locate(frames[-1][0], *last).gain == pytest.approx(1.5, abs=0.02)  # the first frame's units
    assert np.sqrt(np.mean(err[100:] ** 2)) < 0.02, err


@pytest.mark.parametrize("shift, tol_px", [((1.0, -0.5), 0.005), ((0.37, -0.21), 0.05)])
def test_locate_finds_a_sub_pixel_translation_and_the_gain(shift, tol_px):
    """Exact at whole and half pixels; between them OpenCV's cubic (a = -0.75) pulls towards them (0.03-0.05 px
    here: a clutter offset error that moves the background under the edge by as little)."""
    img = clutter(seed=2)
    memory = ClutterMemory(img, 300.0, 200.0, NORMAL, 0.0, 0.7, 32, 32)
    fix = memory.locate(1.2 * fourier_shift(img, *shift), 300.0, 200.0)
    assert fix is not None
    assert np.allclose(fix.offset_px - memory._last.offset_px, shift, atol=tol_px)
    assert fix.gain == pytest.approx(1.2, abs=0.01)


def test_a_few_frames_without_the_clutter_cost_nothing_more_start_afresh(monkeypatch):
    img = clutter(seed=2)
    memory = ClutterMemory(img, 300.0, 200.0, NORMAL, 0.0, 0.7, 32, 32)
    known = np.isfinite(memory._mean).sum()
    for _ in range(clutter_module.MAX_MISSES):
        memory.learn(img, 300.0, 200.0, 1.0, None)
    assert memory._first is not None and np.isfinite(memory._mean).sum() == known
    memory.learn(img, 320.0, 200.0, 1.0, None)  # one more: the memory starts afresh here, the first frame gone
    assert memory._first is None and memory.locate(img, 320.0, 200.0) is not None


def test_nan_pixels_in_the_clutter_cost_those_cells_one_frame_only():
    """A frame with NaN pixels beyond the edge (a corrupt transfer): the memory learns nothing there, keeps what
    it knew, and the cells are learnt again from the next good frame."""
    img = clutter(seed=2)
    memory = ClutterMemory(img, 300.0, 200.0, NORMAL, 0.0, 0.7, 32, 32)
    known = np.isfinite(memory._mean)
    corrupt = img.copy()
    corrupt[190:210, 280:292] = np.nan  # beyond the edge (the blade is at +x)
    memory.learn(corrupt, 300.0, 200.0, 1.0, memory.locate(img, 300.0, 200.0))
    assert (np.isfinite(memory._mean) == known).all()
    memory.learn(img, 300.0, 200.0, 1.0, memory.locate(img, 300.0, 200.0))
    assert (np.isfinite(memory._mean) == known).all()
    assert memory.locate(corrupt, 300.0, 200.0) is None  # the clutter is not "found" in NaN pixels


def test_while_the_provisional_reference_is_collected_the_memory_measures_already():
    """The covered case again: from PROVISIONAL_MIN_FRAMES frames on, the running median of the model's positions
    over the memory is the reference, and the memory measures (each frame adds the model's position from there),
    so the frames up to PROVISIONAL_FRAMES lose the model's frame-to-frame bias. Measured over frames 40-119:
    0.0239 px about the mean against the model's 0.0253 (with the model measuring until PROVISIONAL_FRAMES: equal)."""
    frames = list(_edge_over_sliding_clutter(300, swing_px=0.0))
    ref, err, _ = _track_edge(frames, memory=True)
    _, err_model, _ = _track_edge(frames, memory=False)
    memory = ref.clutter
    assert len(memory._model_offsets) == clutter_module.PROVISIONAL_FRAMES
    assert memory.first_shift_px == np.median(memory._model_offsets) == memory.reference_px
    collecting = slice(clutter_module.PROVISIONAL_MIN_FRAMES + 10, clutter_module.PROVISIONAL_FRAMES - 1)
    assert np.std(err[collecting]) < 0.97 * np.std(err_model[collecting]), (np.std(err[collecting]), np.std(err_model[collecting]))


def _tip_over_sliding_clutter(n_frames: int, seed: int = 3):
    """A blade tip (level 0.75, 14 px wide, a dark mark on it; edges Φ σ 0.7) hanging into a 32 px template whose
    centre is its lower right corner, vibrating 3 px along x over clutter (half the contrast of :func:`clutter`)
    that drifts 0.04 px per frame in x and y (parallax); sensor noise 0.004. Yields (frame, true corner (x, y))."""
    back = 0.35 + 0.5 * (clutter((128, 128), seed=seed, patches=12) - 0.35)
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:128, 0:128].astype(np.float64)
    for k in range(n_frames):
        s = 3.0 * np.sin(2 * np.pi * k / 35)
        alpha = ndtr((7.0 - np.abs(xx - 57.0 - s)) / 0.7) * ndtr((64.0 - yy) / 0.7)
        blade = 0.75 - 0.45 * np.exp(-((xx - 57.0 - s) ** 2 + (yy - 56.0) ** 2) / 4.0)
        frame = alpha * blade + (1 - alpha) * fourier_shift(back, 0.04 * k, 0.04 * k)
        yield (frame + rng.normal(0.0, 0.004, frame.shape)).astype(np.float32), np.array([64.0 + s, 64.0])


def _track_tip(frames, layer: bool):
    ref = ReferenceTemplate(frames[0][0], *frames[0][1], 32, 32, one_sided=True, blade_layer=layer)
    xy, err = frames[0][1], []
    for frame, truth in frames[1:]:
        r = ref.refine(frame, *xy, 1.0, False, 8, 1e-3)
        xy = np.array([r.x, r.y])
        ref.remember(frame, *xy)
        err.append(xy - truth)
    return ref, np.array(err)


def test_a_blade_tip_over_sliding_clutter_is_fitted_on_the_blade_region_alone():
    """Both layers in one 2-D template: over the whole of it the fit follows the clutter part of the way; once
    the blade's region is found (frame 136: 8 + 60 scored frames, every 2nd) it follows the blade. Measured over
    frames 140-200: RMS 2-D error 0.084 px against the whole template's 0.21 px (of the regions that fit as well,
    a background one moves as one too, but away from the point)."""
    frames = list(_tip_over_sliding_clutter(200))
    ref, err = _track_tip(frames, layer=True)
    whole, err_whole = _track_tip(frames, layer=False)
    assert ref.layer is None and np.count_nonzero(ref.weight) < 0.8 * ref.weight.size  # a region was chosen
    assert whole.layer is None and np.count_nonzero(whole.weight) == whole.weight.size
    late = slice(140, None)
    rms, rms_whole = (np.sqrt(np.mean(np.sum(e[late] ** 2, axis=1))) for e in (err, err_whole))
    assert rms < 0.15 and rms < 0.6 * rms_whole, (rms, rms_whole)


def test_a_template_that_moves_as_one_keeps_its_weights():
    """Clutter alone (no blade in front): every candidate region fits no better than the whole template, which
    keeps its Hann weights; the search ends after LAYER_EARLY_FRAMES frames scored at the tracked position."""
    back = clutter((128, 128), seed=4, patches=12)
    ref = ReferenceTemplate(back, 64.0, 64.0, 32, 32, one_sided=True)
    assert ref.layer is not None
    rng = np.random.default_rng(4)
    for k in range(1, 2 * clutter_module.LAYER_EARLY_FRAMES + 1):
        frame = fourier_shift(back, 0.05 * k, -0.03 * k) + rng.normal(0.0, 0.004, back.shape).astype(np.float32)
        r = ref.refine(frame, 64.0 + 0.05 * k, 64.0 - 0.03 * k, 1.0, False, 8, 1e-3)
        ref.remember(frame, r.x, r.y)
    assert ref.layer is None and np.count_nonzero(ref.weight) == ref.weight.size

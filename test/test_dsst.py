"""DSST pieces against direct definitions and known shifts/scales."""
import numpy as np
import pytest

from bladevib_ros.core import features
from bladevib_ros.core.dsst import DSSTBank, extract
from bladevib_ros.core.dsst import newton_peak

from tracker_data import fourier_shift, fork_frame


def _fhog_by_loops(stack):
    """fHOG written out pixel by pixel from Felzenszwalb et al. 2010 §6."""
    gx, gy = features.gradient(stack)
    mag = np.hypot(gx, gy)
    b = np.rint(np.arctan2(gy, gx) * 18 / (2 * np.pi)).astype(int) % 18
    n, h, w = stack.shape
    ny, nx = h // 4, w // 4
    hist = np.zeros((n, ny, nx, 18))
    for k in range(n):
        for i in range(h):
            for j in range(w):
                for cy in range(ny):
                    for cx in range(nx):
                        wgt = max(0, 1 - abs(i - (4 * cy + 1.5)) / 4) * max(0, 1 - abs(j - (4 * cx + 1.5)) / 4)
                        hist[k, cy, cx, b[k, i, j]] += wgt * mag[k, i, j]
    ins = hist[..., :9] + hist[..., 9:]
    e = np.pad((ins ** 2).sum(-1), ((0, 0), (1, 1), (1, 1)), mode="edge")
    out = np.zeros((n, ny, nx, 31))
    for k in range(n):
        for i in range(ny):
            for j in range(nx):
                for q, (dy, dx) in enumerate([(-1, -1), (-1, 1), (1, -1), (1, 1)]):
                    nrm = 1 / np.sqrt(e[k, i + 1, j + 1] + e[k, i + 1 + dy, j + 1] + e[k, i + 1, j + 1 + dx]
                                      + e[k, i + 1 + dy, j + 1 + dx] + 1e-6)
                    s = np.minimum(hist[k, i, j] * nrm, 0.2)
                    out[k, i, j, :18] += 0.5 * s
                    out[k, i, j, 18:27] += 0.5 * np.minimum(ins[k, i, j] * nrm, 0.2)
                    out[k, i, j, 27 + q] = 0.2357 * s.sum()
    return out


def test_fhog_matches_the_definition():
    rng = np.random.default_rng(3)
    stack = rng.random((2, 12, 16)).astype(np.float32)
    np.testing.assert_allclose(features.fhog(stack), _fhog_by_loops(stack), atol=1e-5)
    assert features.fhog(stack[0]).shape == (3, 4, 31)
    assert features.dsst_features(stack).shape == (2, 3, 4, 32)


def test_fhog_of_a_stack_is_each_patch_alone():
    """Stacks of any length share one vote layout per patch size; patch k's votes stay in patch k."""
    rng = np.random.default_rng(4)
    stack = rng.random((5, 20, 24)).astype(np.float32)
    whole = features.fhog(stack)
    for k in range(len(stack)):
        np.testing.assert_allclose(whole[k], features.fhog(stack[k]), atol=1e-6)
    np.testing.assert_allclose(features.fhog(stack[1:4]), whole[1:4], atol=1e-6)


def test_newton_peak_finds_a_fractional_maximum():
    n = 32
    y, x = np.mgrid[0:n, 0:n]
    true = np.array([13.37, 18.62])
    # a periodic, band-limited bump: its continuous maximum is exactly at `true`
    resp = np.exp(2 * (np.cos(2 * np.pi * (y - true[0]) / n) + np.cos(2 * np.pi * (x - true[1]) / n)))
    spec = np.fft.rfft2(resp)
    herm = np.full(spec.shape[1], 2.0)
    herm[0] = herm[-1] = 1.0
    u = newton_peak(spec[None] * herm / n ** 2, np.fft.fftfreq(n), np.fft.rfftfreq(n), np.array([[13.0, 19.0]]))
    np.testing.assert_allclose(u[0], true, atol=1e-3)


# the cosine window pulls large shifts towards the centre: the DSST only has to land
# inside the reference LK's basin (a few px); with 4-px HOG cells it is biased by up to
# ~0.2 px below a cell, which is why the position comes from the LK stage
@pytest.mark.parametrize("shift,tol", [((0.4, -0.3), 0.2), ((3.4, -2.7), 0.2), ((-6.25, 1.5), 0.6)])
def test_translation_filter_recovers_shift(shift, tol):
    img = fork_frame()
    moved = fourier_shift(img, *shift)
    bank = DSSTBank(32, 32, 2)
    pos = np.array([[305.0, 110.0], [365.0, 110.0]])
    bank.train(img, pos, np.ones(2), first=True)
    det = bank.detect(moved, pos, np.ones(2))
    np.testing.assert_allclose(det.dx_px, shift[0], atol=tol)
    np.testing.assert_allclose(det.dy_px, shift[1], atol=tol)
    assert np.all(det.psr > 10)


def test_scale_filter_finds_zoom():
    img = fork_frame()
    c = np.array([335.0, 110.0])
    zoom = 1.06  # three scale steps of 1.02
    import cv2
    m = np.array([[zoom, 0, (1 - zoom) * c[0]], [0, zoom, (1 - zoom) * c[1]]])
    zoomed = cv2.warpAffine(img, m, img.shape[::-1], flags=cv2.INTER_CUBIC)
    bank = DSSTBank(64, 48, 1)
    bank.train(img, c[None], np.ones(1), first=True)
    factor, _ = bank.detect_scale(zoomed, c[None], np.ones(1))
    assert abs(factor[0] / zoom - 1) < 0.021


def test_scale_samples_are_the_target_window_at_each_scale():
    """Each of the 33 samples is the target window × s a_k resized to the scale model (as extract() samples it),
    also where the window leaves the image."""
    img = fork_frame().astype(np.float32)
    bank = DSSTBank(48, 48, 2)
    pos = np.array([[335.3, 110.7], [3.0, 2.0]])
    scale = np.array([1.0, 1.13])
    mw, mh = bank.scale_model_w, bank.scale_model_h
    samples = bank._scale_samples(img, pos, scale).reshape(2, bank.p.n_scales, mh, mw)
    for p, ((x, y), s) in enumerate(zip(pos, scale)):
        for k, a in enumerate(bank.scale_factors):
            np.testing.assert_allclose(samples[p, k], extract(img, x, y, mw, mh, 48 * s * a / mw), atol=1e-3)


def test_extract_is_centred_and_guards_borders():
    img = np.arange(100, dtype=np.float32).reshape(10, 10)
    patch = extract(img, 4.5, 4.5, 4, 4, 1.0)
    np.testing.assert_allclose(patch, img[3:7, 3:7])
    edge = extract(img, 0.0, 0.0, 8, 8, 1.0)  # mostly outside: replicated, finite
    assert edge.shape == (8, 8) and np.isfinite(edge).all()


def _trained_on_moved(shift, use_detection):
    """A bank trained on the fork's knobs, then re-trained (learning rate 1) at their moved positions."""
    img = fork_frame()
    pos = np.array([[305.0, 110.0], [365.0, 110.0]])
    moved = fourier_shift(img, *shift)
    bank = DSSTBank(32, 32, 2)
    bank.train(img, pos, np.ones(2), first=True)
    det = bank.detect(moved, pos, np.ones(2))
    new = pos + np.array(shift)
    bank.train(moved, new, np.ones(2), first=True, detection=det if use_detection else None)
    return bank, new, img


@pytest.mark.parametrize("shift", [(2.6, -1.3), (1.0, 3.0), (-3.5, 0.4)])
def test_training_on_the_shifted_test_sample_learns_what_a_new_sample_would(shift):
    """C-COT/ECO's sample shift: the test sample moved in the Fourier domain to the new position (up to
    0.9 cell here) trains a filter that finds the next move as well as one from a freshly extracted sample,
    within the DSST's own bias below a cell (measured 0.1-0.4 px either way; a wrong shift is off by 2x the move)."""
    shifted, new, img = _trained_on_moved(shift, use_detection=True)
    fresh, _, _ = _trained_on_moved(shift, use_detection=False)
    assert not np.allclose(shifted.num, fresh.num)  # it really is the shifted test sample
    move = np.array([0.8, 0.7])
    again = fourier_shift(img, shift[0] + move[0], shift[1] + move[1])
    err = {}
    for name, bank in (("shifted", shifted), ("fresh", fresh)):
        det = bank.detect(again, new, np.ones(2))
        err[name] = np.hypot(det.dx_px - move[0], det.dy_px - move[1])
        assert np.all(det.psr > 30)
    assert np.all(err["shifted"] < 0.4)
    assert np.all(err["shifted"] < err["fresh"] + 0.25)


def test_a_move_beyond_one_cell_extracts_a_new_training_sample():
    shifted, _, _ = _trained_on_moved((9.0, 0.5), use_detection=True)
    fresh, _, _ = _trained_on_moved((9.0, 0.5), use_detection=False)
    np.testing.assert_array_equal(shifted.num, fresh.num)
    np.testing.assert_array_equal(shifted.den, fresh.den)


def test_orientation_bins_at_bin_boundaries_are_arctan2s():
    """cv2.phase decides the bin only away from a boundary: gradients a hair either side of every boundary,
    on it, and along the axes (a signed zero component) get np.arctan2's bins."""
    edges = (np.arange(18) + 0.5) * (2 * np.pi / 18)
    theta = np.concatenate([edges - 1e-6, edges + 1e-6, edges, np.arange(4) * np.pi / 2])
    gx = np.concatenate([np.cos(theta), [0.0, -1.0, 1.0, -1.0]]).astype(np.float32)[None, :]
    gy = np.concatenate([np.sin(theta), [1.0, 0.0, -0.0, -0.0]]).astype(np.float32)[None, :]
    want = (np.arctan2(gy, gx) * np.float32(18 / (2 * np.pi)) + np.float32(18.5)).astype(np.int32) % 18
    np.testing.assert_array_equal(features._orientation_bins(gx, gy), want)

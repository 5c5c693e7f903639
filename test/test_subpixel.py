"""Sub-pixel stage pieces: the B-spline sampler and the window of a plain edge."""
import cv2
import numpy as np
import pytest
from scipy.special import erf

from bladevib_ros.core.subpixel import ReferenceTemplate, edge_window, sample_patch

from tracker_data import fork_frame, fourier_shift


def test_sample_patch_reproduces_an_exact_translation():
    """Quintic B-spline samples of (blurred, so band-limited) real texture at a fractional offset and scale match the exact
    (Fourier) translation, in float32 and float64 alike."""
    img = cv2.GaussianBlur(fork_frame(), (0, 0), 1.5)  # band-limited: the spline's interpolant is the image
    moved = fourier_shift(img, 0.37, -0.21)
    want = sample_patch(moved, 305.0, 110.0, 32, 24)
    got = sample_patch(img, 305.0 - 0.37, 110.0 + 0.21, 32, 24, dtype=np.float64)
    assert got.dtype == np.float64 and want.dtype == np.float32
    assert np.max(np.abs(got - want)) < 2e-3 * np.ptp(want)
    # a scale samples the grid spread about the centre: the centre pixel of an odd patch does not move
    a = sample_patch(img, 305.0, 110.0, 31, 31, 1.05)
    b = sample_patch(img, 305.0, 110.0, 31, 31, 1.0)
    assert a[15, 15] == pytest.approx(b[15, 15], abs=1e-6)


def test_edge_window_is_flat_along_the_edge_and_hann_across():
    vertical = edge_window(32, 24, np.array([1.0, 0.0]))  # normal along x: the edge runs down the rows
    assert vertical.shape == (32, 24) and np.all(vertical > 0)
    np.testing.assert_allclose(vertical[8:24, 12] / vertical[16, 12], 1.0, atol=1e-6)  # flat along
    np.testing.assert_allclose(vertical[16], vertical[16, 12] * np.hanning(26)[1:-1] / np.hanning(26)[12:13],
                               rtol=1e-5)  # Hann across
    horizontal = edge_window(24, 32, np.array([0.1, -0.99]))
    np.testing.assert_allclose(horizontal, vertical.T, atol=1e-7)


def _blurred_edge(shape, x_edge, sigma_px=1.2, low=0.3, high=0.7):
    x = np.arange(shape[1])[None, :].repeat(shape[0], axis=0)
    return (low + (high - low) * 0.5 * (1 + erf((x - x_edge) / (np.sqrt(2) * sigma_px)))).astype(np.float32)


def test_the_edge_window_measures_a_noisy_edge_more_precisely_than_hann():
    """Across-edge RMS error on a blurred vertical edge with 1 % noise, known sub-pixel positions (up to 1 px, the start 0.3 px across and 1 px along off): the window
    flat along the edge uses all rows (the Hann window, ``edge_along_taper=1``, about 0.6 of them)."""
    rng = np.random.default_rng(7)
    shape = (96, 96)
    first = _blurred_edge(shape, 48.0) + rng.normal(0, 0.01, shape).astype(np.float32)
    moves = rng.uniform(-1.0, 1.0, 150)
    frames = [_blurred_edge(shape, 48.0 + d) + rng.normal(0, 0.01, shape).astype(np.float32) for d in moves]
    err = {}
    for taper in (0.25, 1.0):
        ref = ReferenceTemplate(first, 48.0, 48.0, 32, 32, edge_along_taper=taper)
        assert ref.edge_normal is not None and abs(ref.edge_normal[0]) > 0.99
        e = [ref.refine(img, 48.3, 47.0, estimate_scale=False, max_iter=20, tol_px=1e-6).x - 48.0 - d
             for img, d in zip(frames, moves)]
        err[taper] = float(np.std(e))  # the noisy first frame's constant offset aside
    assert err[0.25] < 0.92 * err[1.0]  # weighted LS: std ratio (Σw²/(Σw)²)^½ = 0.86 in theory
    assert err[0.25] < 0.013


def test_joint_translation_and_scale_converge_in_a_few_iterations():
    """Zoom 1.5 % and a (0.4, -0.25) px shift of band-limited real texture, made exactly (B-spline zoom, Fourier
    shift): LK with scale reaches 1e-4 px in 4 steps.

    Before the Jacobian was projected onto the normalised residual's space (``_normalised_jacobian``) the scale
    converged linearly, at ~0.6 per step: 7 steps here, the tracker's cap of 8 in 3 of 4 refinements."""
    img = cv2.GaussianBlur(fork_frame(), (0, 0), 1.5)
    base = sample_patch(img, 305.0, 110.0, 200, 200, 1.0, np.float64).astype(np.float32)
    zoomed = sample_patch(img, 305.0, 110.0, 200, 200, 1 / 1.015, np.float64).astype(np.float32)
    ref = ReferenceTemplate(base, 99.5, 99.5, 40, 40)
    assert ref.edge_normal is None
    r = ref.refine(fourier_shift(zoomed, 0.4, -0.25), 99.5, 99.5, 1.0, estimate_scale=True, max_iter=8, tol_px=1e-4)
    assert r.converged and r.iterations <= 5
    assert r.scale == pytest.approx(1.015, abs=1e-5)
    assert (r.x, r.y) == (pytest.approx(99.9, abs=1e-4), pytest.approx(99.25, abs=1e-4))

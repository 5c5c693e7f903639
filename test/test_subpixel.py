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


def _tilted_edge(shape, angle_deg, x0, y0, sigma_px):
    """A blurred straight edge through (x0, y0), its normal ``angle_deg`` from +x (towards +y)."""
    a = np.radians(angle_deg)
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64)
    u = np.cos(a) * (xx - x0) + np.sin(a) * (yy - y0)
    return (0.25 + 0.5 * 0.5 * (1 + erf(u / (np.sqrt(2) * sigma_px)))).astype(np.float32)


@pytest.mark.parametrize("angle_deg", [-2.0, -5.3, 10.0, -22.5, 40.0, 95.0])
@pytest.mark.parametrize("sigma_px", [0.5, 0.6, 1.2])
def test_edge_normal_of_a_sharp_tilted_edge(angle_deg, sigma_px):
    """A plain edge's normal within 0.02 deg of the truth, however sharp. The LK Hessian's eigenvector (centred
    differences) was 0.9 deg off at 5.3 deg and sigma 0.6 px, 2.7-3.3 deg at 22.5 deg: on the simulator's near
    scene, 0.5-0.9 deg off each blade point's edge."""
    img = _tilted_edge((160, 160), angle_deg, 80.3, 79.6, sigma_px)
    vertical = abs(np.cos(np.radians(angle_deg))) >= abs(np.sin(np.radians(angle_deg)))
    ref = ReferenceTemplate(img, 80.3, 79.6, 32 if vertical else 48, 48 if vertical else 32)
    truth = np.array([np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))])
    assert ref.edge_normal is not None
    assert np.degrees(np.arccos(min(1.0, abs(float(ref.edge_normal @ truth))))) < 0.02


def test_an_edge_slid_along_itself_reads_no_motion_across():
    """The blade's motion along its edge relative to the fixed points' prediction (parallax, up to 16 px on the
    near scene; the lean of its bending from the edge normal) is not motion across the edge. Refined from a start
    6 px along it, an edge moved 0.3 px across reports a displacement along its ``edge_normal`` of 0.3 px within
    2e-3 px; with the Hessian's normal, 0.93 deg off, it reported 6 px x 0.016 = 0.097 px more."""
    angle = np.radians(-5.3)
    n, t = np.array([np.cos(angle), np.sin(angle)]), np.array([-np.sin(angle), np.cos(angle)])
    first = _tilted_edge((200, 200), -5.3, 100.0, 100.0, 0.6)
    ref = ReferenceTemplate(first, 100.0, 100.0, 32, 48)
    moved = _tilted_edge((200, 200), -5.3, 100.0 + 0.3 * n[0], 100.0 + 0.3 * n[1], 0.6)
    start = np.array([100.0, 100.0]) + 6.0 * t
    r = ref.refine(moved, *start, estimate_scale=False, max_iter=30, tol_px=1e-6)
    assert r.converged
    across = float(ref.edge_normal @ (np.array([r.x, r.y]) - 100.0))
    assert abs(across) == pytest.approx(0.3, abs=2e-3)

"""Robust 2-D similarity from fixed points (core.similarity)."""
import numpy as np
import pytest

from bladevib_ros.core.similarity import Similarity, fit_similarity


def _truth():
    return Similarity(1.037, np.radians(1.3), 12.5, -7.25, (300.0, 200.0))


def test_two_points_recover_the_similarity_exactly():
    true = _truth()
    src = np.array([[100.0, 150.0], [120.0, 420.0]])
    fit = fit_similarity(src, true.apply(src), pivot=(300.0, 200.0))
    assert fit.dof == "similarity" and fit.inliers.all()
    assert fit.transform.scale == pytest.approx(true.scale, abs=1e-12)
    assert fit.transform.angle_rad == pytest.approx(true.angle_rad, abs=1e-12)
    assert (fit.transform.tx_px, fit.transform.ty_px) == pytest.approx((true.tx_px, true.ty_px), abs=1e-9)
    other = np.array([[640.0, 360.0]])
    np.testing.assert_allclose(fit.transform.apply(other), true.apply(other), atol=1e-9)


def test_one_point_is_eq1_translation():
    fit = fit_similarity(np.array([[10.0, 20.0]]), np.array([[13.0, 18.5]]))
    assert fit.dof == "translation" and fit.transform.scale == 1.0 and fit.transform.angle_rad == 0.0
    np.testing.assert_allclose(fit.transform.apply([[500.0, 500.0]]), [[503.0, 498.5]])


def test_outlier_is_rejected_and_noise_averaged():
    rng = np.random.default_rng(3)
    true = _truth()
    src = rng.uniform(0, 600, (6, 2))
    dst = true.apply(src) + rng.normal(0, 0.02, (6, 2))
    dst[4] += [6.0, -3.0]  # a fixed point that slipped onto another feature
    fit = fit_similarity(src, dst, outlier_px=0.5)
    assert list(np.flatnonzero(~fit.inliers)) == [4]
    assert fit.rms_px < 0.05
    probe = np.array([[800.0, 100.0]])
    assert np.hypot(*(fit.transform.apply(probe) - true.apply(probe))[0]) < 0.1


def test_pivot_does_not_change_the_mapping():
    src = np.array([[0.0, 0.0], [50.0, 10.0], [20.0, 80.0]])
    dst = _truth().apply(src)
    a = fit_similarity(src, dst, pivot=(0.0, 0.0)).transform
    b = fit_similarity(src, dst, pivot=(900.0, -300.0)).transform
    probe = np.array([[333.0, 444.0]])
    np.testing.assert_allclose(a.apply(probe), b.apply(probe), atol=1e-9)


def test_mismatched_input_raises():
    with pytest.raises(ValueError):
        fit_similarity(np.zeros((2, 2)), np.zeros((3, 2)))

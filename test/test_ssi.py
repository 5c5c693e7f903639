"""SSI-cov: exact on noise-free data, automatic selection keeps physical poles only."""
import numpy as np
import pytest

from bladevib_ros.core import clustering, ssi
from bladevib_ros.sim.modal_records import ambient, cantilever, stamps


def _decay(freq_hz, damping, shapes, fs_hz, n):
    t = np.arange(n) / fs_hz
    Y = np.zeros((n, shapes.shape[1]))
    for f, z, phi, ph in zip(freq_hz, damping, shapes, (0.3, 1.9, 4.0)):
        w = 2 * np.pi * f
        Y += np.outer(np.exp(-z * w * t) * np.cos(w * np.sqrt(1 - z * z) * t + ph), phi)
    return Y


def test_block_toeplitz_layout():
    R = np.random.default_rng(0).normal(size=(8, 2, 2))
    T = ssi.block_toeplitz(R, 4)
    assert np.array_equal(T[:2, :2], R[4]) and np.array_equal(T[:2, -2:], R[1])
    assert np.array_equal(T[-2:, :2], R[7]) and np.array_equal(T[2:4, 2:4], R[4])


def test_correlations_skip_missing_cells_without_bias():
    rng = np.random.default_rng(1)
    Y = rng.normal(0, 2.0, (20000, 2))
    Yn = Y.copy()
    Yn[rng.random(Y.shape) < 0.2] = np.nan
    R = ssi.correlations(Yn, 3)
    assert R[0, 0, 0] == pytest.approx(4.0, rel=0.05)  # zero-filling would give 0.8 x 4
    assert abs(R[1, 0, 0]) < 0.1


def test_noise_free_free_decay_gives_exact_poles():
    # Fixed-range correlations keep T = O Gamma exact for a free decay (not only for ambient data).
    freq, zeta = np.array([1.3, 4.1]), np.array([0.02, 0.01])
    shapes = np.array([[1.0, 0.6, 0.2], [0.5, -0.4, 1.0]])
    Y = _decay(freq, zeta, shapes, 50.0, 1500)
    poles, skipped = ssi.poles_by_order(Y, 50.0, 10, ssi.SsiParams(order_min=4, order_max=4))
    assert skipped == 0
    P = poles[0]
    order = np.argsort(P.freq_hz)
    assert np.allclose(P.freq_hz[order], freq, rtol=1e-7)
    assert np.allclose(P.damping[order], zeta, rtol=1e-4)  # the mean removal (a pole at 1) is not modelled at order 4
    for k, j in enumerate(order):
        assert ssi.mac(P.shapes[j], shapes[k]) > 1 - 1e-9


def test_stabilisation_selects_the_physical_modes_only():
    rng = np.random.default_rng(3)
    truth = cantilever(5, 0.8, (0.01, 0.01, 0.01))
    t = stamps(60, 60, rng)
    Y = ambient(truth, t, 0.05, rng)
    p = ssi.SsiParams()
    poles, _ = ssi.poles_by_order(Y, 60.0, 40, p)
    ssi.stabilise(poles, p, 60.0)
    modes, _ = clustering.cluster_modes(poles, 0.2, 28.0, p)
    found = np.array([m.freq_hz for m in modes])
    for f in truth.freq_hz:
        assert np.min(np.abs(found / f - 1)) < 0.02
    # Every selected cluster is near a true mode: noise poles never stabilise into a mode.
    assert all(np.min(np.abs(truth.freq_hz / f - 1)) < 0.3 for f in found)
    assert sum(P.stable.sum() for P in poles) < sum(P.freq_hz.size for P in poles)


def test_mac():
    a = np.array([1.0, 2.0, 3.0])
    assert ssi.mac(a, -2 * a) == pytest.approx(1.0)
    assert ssi.mac(a, np.array([3.0, 0.0, -1.0])) == pytest.approx(0.0)


def test_orders_beyond_the_rank_of_the_data_are_skipped_and_counted():
    """One noise-free sinusoid in two identical channels: T has rank 2, so every order above 2 has no
    determined state matrix (a LinAlgError before); they are skipped and counted, order 2 gives the pole."""
    t = np.arange(600) / 50.0
    y = np.cos(2 * np.pi * 3.0 * t)
    poles, skipped = ssi.poles_by_order(np.column_stack([y, y]), 50.0, 20, ssi.SsiParams(order_max=20))
    assert skipped == 9 and [P.order for P in poles] == [2]
    assert poles[0].freq_hz == pytest.approx([3.0], rel=1e-9)
    assert ssi.poles_by_order(np.zeros((600, 2)), 50.0, 20, ssi.SsiParams())[0] == []

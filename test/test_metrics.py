"""The error figures against ground truth (core/metrics.py)."""
from __future__ import annotations

import numpy as np
import pytest

from bladevib_ros.core.metrics import agreement, match_frequencies, match_stamps


def test_every_image_finds_its_truth_row_through_float_rounding():
    """Stamps from nanoseconds and the same instants parsed from CSV text differ by an ulp either way."""
    rng = np.random.default_rng(1)
    stamps_ns = 1_700_000_000_000_000_000 + np.cumsum(rng.integers(16_000_000, 17_500_000, 600))
    t_s = stamps_ns * 1e-9
    truth_t_s = np.array([float(f"{s // 10**9}.{s % 10**9:09d}") + rng.choice([-2.4e-7, 0.0, 2.4e-7])
                          for s in stamps_ns.tolist()])
    idx, matched = match_stamps(truth_t_s, t_s)
    assert matched.all()
    np.testing.assert_array_equal(idx, np.arange(600))


def test_an_image_without_a_truth_row_is_unmatched():
    truth_t_s = np.array([0.0, 1.0, 3.0])
    idx, matched = match_stamps(truth_t_s, np.array([1.0, 2.0, 3.0, 4.0]))
    assert matched.tolist() == [True, False, True, False]
    assert idx[matched].tolist() == [1, 2]


def test_truth_rows_out_of_time_order_are_still_found():
    truth_t_s = np.array([3.0, 1.0, 2.0])
    idx, matched = match_stamps(truth_t_s, np.array([1.0, 2.0, 3.0]))
    assert matched.all()
    assert idx.tolist() == [1, 2, 0]


def test_an_empty_truth_matches_nothing():
    idx, matched = match_stamps(np.array([]), np.array([1.0, 2.0]))
    assert not matched.any() and idx.shape == (2,)


def test_agreement_of_a_scaled_noisy_copy():
    t = np.linspace(0, 10, 2001)
    truth = np.sin(2 * np.pi * t)
    noise = 0.01 * np.random.default_rng(0).standard_normal(t.size)
    measured = 1.02 * truth + noise
    measured[::10] = np.nan
    a = agreement(measured, truth)
    keep = np.isfinite(measured)
    assert a.n == keep.sum()
    assert a.rmse == pytest.approx(np.sqrt(np.mean((measured[keep] - truth[keep]) ** 2)))
    assert a.rho == pytest.approx(np.corrcoef(measured[keep], truth[keep])[0, 1])
    assert 0.99 < a.rho < 1 and 0.99 < a.r2 < 1


def test_frequencies_pair_with_the_nearest_within_ten_percent():
    pairs = match_frequencies([2.6, 11.3], [2.58, 11.36, 22.3])
    assert [p[1] for p in pairs] == [2.6, 11.3, None]
    assert pairs[0][2] == pytest.approx(0.02 / 2.58)

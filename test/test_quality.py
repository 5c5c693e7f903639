"""The noise figure of run.json: white measurement noise read above the structure's modes."""
import numpy as np
import pytest

from bladevib_ros.core.quality import noise_floor_rms


@pytest.mark.parametrize("sigma", [0.05, 0.5])
def test_noise_floor_recovers_white_noise_under_modes(sigma):
    fs, t = 60.0, np.arange(0, 18, 1 / 60.0)
    rng = np.random.default_rng(1)
    modes = 20 * np.sin(2 * np.pi * 1.63 * t) + 5 * np.sin(2 * np.pi * 4.72 * t + 1) + 2 * np.sin(2 * np.pi * 10.3 * t)
    y = modes + rng.normal(0, sigma, t.size)
    y[[100, 101, 400, 700, 701, 702]] = np.nan  # untracked frames
    assert noise_floor_rms(y, fs, 10.3) == pytest.approx(sigma, rel=0.15)


def test_no_noise_figure_without_band_above_the_modes():
    t = np.arange(0, 20, 1 / 30.0)
    y = np.sin(2 * np.pi * 11.36 * t) + np.random.default_rng(0).normal(0, 0.1, t.size)
    assert noise_floor_rms(y, 30.0, 11.36) is None  # 1.5 x 11.36 Hz is above Nyquist
    assert noise_floor_rms(y[:200], 30.0, 2.0) is None  # too short
    y[::100] = np.nan
    assert noise_floor_rms(y, 30.0, 2.0) is None  # no run of tracked frames long enough


def test_a_component_that_follows_the_drift_is_told_from_a_compensated_one():
    from bladevib_ros.core.quality import DRIFT_CORRELATION_LIMIT, drift_correlation

    rng = np.random.default_rng(3)
    t = np.arange(1200) / 60
    drift = np.column_stack([40 * np.sin(2 * np.pi * 0.07 * t + 1), 25 * np.sin(2 * np.pi * 0.11 * t)])
    blade = 10 * np.sin(2 * np.pi * 1.7 * t) + rng.normal(0, 0.3, t.size)
    assert drift_correlation(blade, drift) < 0.1
    background = 0.6 * drift[:, 1] + 5 * np.sin(2 * np.pi * 1.7 * t)  # a template mostly on the scenery
    assert drift_correlation(background, drift) > DRIFT_CORRELATION_LIMIT
    blade[::7] = np.nan  # untracked frames are left out, not spliced
    assert drift_correlation(blade, drift) < 0.1
    assert drift_correlation(blade[:50], drift[:50]) is None  # too short to tell

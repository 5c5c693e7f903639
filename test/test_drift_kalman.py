"""The scale filter's measurement noise learned from its third differences (CVKalman's learn_noise)."""
import numpy as np

from bladevib_ros.core.drift.kalman import CVKalman

FPS = 60.0


def _run(kf: CVKalman, z: np.ndarray, r: float) -> np.ndarray:
    out = []
    for v in z:
        kf.predict(1 / FPS, hold_trend=False)
        kf.update(v, r, 1 / FPS, gate=8.0, min_jump=np.inf)
        out.append(kf.x[0])
    return np.array(out)


def _jitter(n: int, sd: float, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """A log-scale with in-band jitter (1.3 Hz, as a hard-mounted camera's range) and white measurement noise."""
    t = np.arange(n) / FPS
    true = 2e-3 * np.sin(2 * np.pi * 1.3 * t) + 1e-3 * np.sin(2 * np.pi * 0.4 * t + 1.0)
    return true, true + np.random.default_rng(seed).normal(0.0, sd, n)


def test_learned_noise_is_the_measurements_own_not_the_bound_given():
    sd = 2e-5
    true, z = _jitter(1200, sd)
    kf = CVKalman(1e-16, learn_noise=True)
    _run(kf, z, r=(5 * sd) ** 2)  # the given bound: 5 times the noise's sd
    assert 0.4 < kf.noise((5 * sd) ** 2) / sd ** 2 < 2.5  # a ~50-frame mean: within tens of per cent, not 25x
    assert kf.noise((0.5 * sd) ** 2) == (0.5 * sd) ** 2  # never above what is given
    assert CVKalman(1e-16).noise((5 * sd) ** 2) == (5 * sd) ** 2  # without learn_noise: as given


def test_learned_noise_keeps_the_in_band_jitter_a_too_large_bound_smooths_away():
    sd = 2e-5
    true, z = _jitter(1200, sd)
    r = (5 * sd) ** 2
    err_given = _run(CVKalman(1e-16), z, r)[300:] - true[300:]
    err_learned = _run(CVKalman(1e-16, learn_noise=True), z, r)[300:] - true[300:]
    assert np.std(err_learned) < 0.7 * np.std(err_given)

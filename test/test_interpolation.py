"""The B-spline sampler's per-image reuse of crop coefficients changes no sample."""
import numpy as np

from bladevib_ros.core.interpolation import reusing_coefficients, sample_patch


def _texture(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.random((120, 160)).astype(np.float32)


def test_reused_coefficients_give_the_same_samples_and_only_for_that_image():
    img, other = _texture(1), _texture(2)
    args = [(80.3, 60.7, 32, 24, 1.0), (80.31, 60.69, 32, 24, 1.002), (5.2, 3.9, 16, 16, 0.98),  # 2nd: same crop
            (150.5, 110.5, 32, 32, 1.0)]  # beyond the border: replicated
    want = [sample_patch(img, *a, dtype=np.float64) for a in args]
    want_other = sample_patch(other, *args[0], dtype=np.float64)
    with reusing_coefficients(img):
        for _ in range(2):  # the second pass is served from the reused coefficients
            for a, w in zip(args, want):
                assert np.array_equal(sample_patch(img, *a, dtype=np.float64), w)
        assert np.array_equal(sample_patch(other, *args[0], dtype=np.float64), want_other)  # another array: its own
        copy = img.copy()
        copy[50:70, 70:90] = 0.0
        assert not np.array_equal(sample_patch(copy, *args[0], dtype=np.float64), want[0])
    img[50:70, 70:90] = 0.0  # outside the context nothing is kept
    assert not np.array_equal(sample_patch(img, *args[0], dtype=np.float64), want[0])

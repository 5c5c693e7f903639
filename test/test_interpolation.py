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


def test_samples_are_the_images_quintic_spline_at_any_scale_and_centre():
    # the band of coefficients each patch weights is found from its end samples: whole-pixel and sub-pixel centres,
    # odd and even sizes, scales either side of 1 must all weight the right ones (a band off by one coefficient is
    # off by ~1e-2 here); the crop's own prefilter margin leaves ~1e-4 of the whole image's spline
    from scipy import ndimage

    rng = np.random.default_rng(3)
    img = ndimage.gaussian_filter(rng.random((200, 240)), 1.0)
    for k in range(80):
        w, h = [(32, 24), (17, 40), (64, 64), (9, 9)][k % 4]
        s = rng.uniform(0.7, 1.4) if k % 3 else 1.0
        x, y = rng.uniform(70, 170), rng.uniform(70, 130)
        if k % 5 == 0:
            x, y = float(round(x)), float(round(y))
        yy, xx = np.meshgrid((np.arange(h) - (h - 1) / 2) * s + y, (np.arange(w) - (w - 1) / 2) * s + x, indexing="ij")
        spline = ndimage.map_coordinates(img, [yy, xx], order=5, mode="mirror")
        got = sample_patch(img, x, y, w, h, s, np.float64)
        assert got.shape == (h, w)
        assert np.abs(got - spline).max() < 2e-4, (w, h, s, x, y)

"""Real texture with known motion for the tracker tests (tuning-fork video, shared data)."""
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import pytest

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"  # shared/ beside the checkout (CI too)
FORK_VIDEO = SHARED_DATA / "tuning_fork_64hz_500fps" / "tuning_hz64_fps500_50-1_640x420.mp4"
SUBPIXEL = SHARED_DATA / "subpixel_synthetic"


@lru_cache(maxsize=1)
def _fork_grey() -> np.ndarray:
    if not FORK_VIDEO.is_file():
        pytest.skip(f"shared data not found: {FORK_VIDEO}")
    ok, frame = cv2.VideoCapture(str(FORK_VIDEO)).read()
    assert ok
    return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY).astype(np.float32) / 255


def fork_frame() -> np.ndarray:
    """First frame of the real tuning-fork video, float32 grey in [0, 1], 420 x 640."""
    return _fork_grey().copy()


def fourier_shift(img: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """``img`` translated by (dx, dy) px exactly (band-limited, periodic): new(x) = img(x - d)."""
    f = np.fft.fft2(img.astype(np.float64))
    fy = np.fft.fftfreq(img.shape[0])[:, None]
    fx = np.fft.fftfreq(img.shape[1])[None, :]
    return np.real(np.fft.ifft2(f * np.exp(-2j * np.pi * (fx * dx + fy * dy)))).astype(np.float32)


def clutter(shape: tuple[int, int] = (420, 640), seed: int = 0, patches: int = 40) -> np.ndarray:
    """Cluttered background, float32 in [0, 1]: smooth noise (σ 3 px) with bright blurred rectangles (as the
    simulator's complex_background terrain); band-limited, so :func:`fourier_shift` moves it exactly."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.normal(0.0, 1.0, shape), (0, 0), 3.0)
    img = 0.35 + 0.12 * noise / noise.std()
    for _ in range(patches):
        y, x = rng.integers(0, shape[0] - 20), rng.integers(0, shape[1] - 20)
        h, w = rng.integers(6, 20, 2)
        img[y:y + h, x:x + w] = 0.8
    return np.clip(cv2.GaussianBlur(img, (0, 0), 0.8), 0, 1).astype(np.float32)

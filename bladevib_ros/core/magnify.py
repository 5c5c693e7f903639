"""Phase-based motion magnification with a Riesz pyramid, streaming.

Wadhwa, Rubinstein, Durand, Freeman (2014), "Riesz pyramids for fast
phase-based video magnification", ICCP: a faster equivalent of the complex
steerable pyramid of Wadhwa et al. (2013). Each band I of a Laplacian pyramid
and its Riesz transform (R1, R2), the multiplier (i w_x, i w_y) / |w| applied in
the Fourier domain, form a quaternion

    I + i R1 + j R2 = A (cos phi + n sin phi),  n = i cos theta + j sin theta,

whose local phase phi along the local orientation theta moves with the image:
a shift delta along theta changes phi by omega delta (omega: the band's spatial
frequency). Per pixel the quaternion phase (phi cos theta, phi sin theta) is
accumulated from frame-to-frame differences (q_t q_{t-1}^*, so that theta's sign
flips do not wrap it), band-passed in time, smoothed spatially weighted by the
amplitude A (a Gaussian of ``sigma_px``), and the band is shifted by
(N - 1) x that phase: its in-band motion becomes N x, the rest stays. The
low-pass residual of the pyramid is left as it is. The paper's 3-tap spatial approximation of the Riesz
transform is not used: it under-estimates the quadrature part away from a period of
4 px and magnified a period of 16 px by 4.1 instead of 5 (test_amplify_core); the
exact transform costs one forward and one inverse DFT per level.

The temporal band-pass is a causal Butterworth filter run per pixel (its
state: two arrays per second-order section and phase component), so memory
does not grow with the video. Its phase is zero and its gain one at the band's
centre sqrt(f_lo f_hi); elsewhere the motion at f is multiplied by
|1 + (N - 1) H(f)| (:func:`magnification_at`): at the band edges, for the default
order 3, |1 + (N - 1) e^{+-3i pi/4} / sqrt 2|; far outside, 1 + (N - 1) |H|, |H| of
the order-3 skirts (0.1 % two octaves away).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import signal

from bladevib_ros.errors import InputError

MIN_LEVEL_PX = 4  # the low-pass residual is below this many pixels on its short side (it is not magnified)
EPS = 1e-6


@dataclass(frozen=True)
class MagnifyParams:
    band_hz: tuple[float, float]
    factor: float  # in-band motion is multiplied by this
    fps: float
    order: int = 3  # Butterworth order of the band-pass' sides: order 1 passed 11 % at 2.58 Hz for 9-14 Hz, x N
    sigma_px: float = 2.0  # amplitude-weighted phase smoothing
    levels: int = 0  # Laplacian band-pass levels; 0: as many as fit (MIN_LEVEL_PX)

    def __post_init__(self):
        lo, hi = self.band_hz
        if not (0 < lo < hi < 0.5 * self.fps):
            raise InputError(f"band {lo:g}-{hi:g} Hz must satisfy 0 < FMIN < FMAX < {0.5 * self.fps:g} Hz "
                             f"(half the frame rate {self.fps:g} fps)")
        if not self.factor >= 1.0:
            raise InputError(f"factor {self.factor:g} must be >= 1")

    def sos(self) -> np.ndarray:
        return signal.butter(self.order, self.band_hz, btype="bandpass", fs=self.fps, output="sos").astype(np.float64)


def magnification_at(params: MagnifyParams, freq_hz) -> np.ndarray:
    """The factor by which motion at ``freq_hz`` is multiplied: |1 + (N - 1) H(f)|."""
    _, h = signal.sosfreqz(params.sos(), worN=np.atleast_1d(np.asarray(freq_hz, float)), fs=params.fps)
    return np.abs(1.0 + (params.factor - 1.0) * h)


def band_pass_levels(shape: tuple[int, int], levels: int = 0) -> int:
    n, short = 0, min(shape)
    while short // 2 >= MIN_LEVEL_PX and (levels == 0 or n < levels):
        short //= 2
        n += 1
    return max(n, 1)


def laplacian_pyramid(image: np.ndarray, levels: int) -> list[np.ndarray]:
    """[band 0 (finest), ..., band levels-1, low-pass residual], float32; :func:`collapse` inverts it exactly."""
    out, g = [], image
    for _ in range(levels):
        down = cv2.pyrDown(g)
        out.append(g - cv2.pyrUp(down, dstsize=(g.shape[1], g.shape[0])))
        g = down
    return out + [g]


def collapse(pyramid: list[np.ndarray]) -> np.ndarray:
    g = pyramid[-1]
    for band in reversed(pyramid[:-1]):
        g = band + cv2.pyrUp(g, dstsize=(band.shape[1], band.shape[0]))
    return g


def riesz_multiplier(shape: tuple[int, int]) -> np.ndarray:
    """(h, w, 2) float32 (real, imaginary) of (-w_y + i w_x) / |w|: the DFT of R1 + i R2 is it times the band's."""
    wy = np.fft.fftfreq(shape[0])[:, None]
    wx = np.fft.fftfreq(shape[1])[None, :]
    r = np.hypot(wx, wy)
    r[0, 0] = 1.0  # the band has no DC to speak of: its transform there is 0
    return np.dstack([-wy / r + 0 * wx, wx / r + 0 * wy]).astype(np.float32)


def riesz(band: np.ndarray, multiplier: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Riesz transform (R1, R2) of a real band, both real, with one forward and one inverse DFT."""
    spectrum = cv2.dft(band, flags=cv2.DFT_COMPLEX_OUTPUT)
    r = cv2.idft(cv2.mulSpectrums(spectrum, multiplier, 0), flags=cv2.DFT_SCALE | cv2.DFT_COMPLEX_OUTPUT)
    return r[..., 0], r[..., 1]


class _SosState:
    """A second-order-section cascade run on whole arrays (direct form II transposed), one state per pixel."""

    def __init__(self, sos: np.ndarray, shape: tuple[int, ...]):
        self.sos = sos.astype(np.float32)
        self.z = np.zeros((len(sos), 2) + shape, np.float32)

    def step(self, x: np.ndarray) -> np.ndarray:
        # cv2.scaleAdd (a * src1 + src2) makes no temporaries and runs on all cores: 3x numpy's time
        for k, (b0, b1, b2, _, a1, a2) in enumerate(self.sos):
            z = self.z[k]
            y = np.empty_like(x)
            for c in range(len(x)):
                y[c] = cv2.scaleAdd(x[c], float(b0), z[0, c])
                z[0, c] = cv2.scaleAdd(x[c], float(b1), cv2.scaleAdd(y[c], float(-a1), z[1, c]))
                z[1, c] = cv2.scaleAdd(x[c], float(b2), y[c] * float(-a2))
            x = y
        return x


class _Level:
    """One pyramid band's state: the previous quaternion, the accumulated phase and its filters."""

    def __init__(self, shape: tuple[int, int], sos: np.ndarray):
        self.prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.phase = np.zeros((2,) + shape, np.float32)  # (phi cos theta, phi sin theta)
        self.filt = _SosState(sos, (2,) + shape)
        self.multiplier = riesz_multiplier(shape)

    def magnify(self, band: np.ndarray, gain: float, sigma_px: float) -> np.ndarray:
        r1, r2 = riesz(band, self.multiplier)
        if self.prev is None:
            self.prev = (band, r1, r2)
        p0, p1, p2 = self.prev
        # q_t q_{t-1}^*: real part and the (i, j) part of the phase difference
        real = band * p0
        real += r1 * p1
        real += r2 * p2
        qx = p0 * r1
        qx -= band * p1
        qy = p0 * r2
        qy -= band * p2
        vec = cv2.magnitude(qx, qy) + EPS
        dphi = np.arctan2(vec, real)
        dphi /= vec
        self.phase[0] += dphi * qx
        self.phase[1] += dphi * qy
        self.prev = (band, r1, r2)
        bp = self.filt.step(self.phase)
        amp = cv2.magnitude(band, cv2.magnitude(r1, r2))
        ksize = (0, 0)
        g = gain / (cv2.GaussianBlur(amp, ksize, sigma_px) + EPS)
        pc = cv2.GaussianBlur(bp[0] * amp, ksize, sigma_px) * g
        ps = cv2.GaussianBlur(bp[1] * amp, ksize, sigma_px) * g
        # real part of exp(n psi) (I + i R1 + j R2): the band shifted by psi along n
        psi = cv2.magnitude(pc, ps) + EPS
        shifted = pc * r1
        shifted += ps * r2
        shifted *= np.sin(psi) / psi
        return np.cos(psi) * band - shifted


class Magnifier:
    """Streaming magnifier: :meth:`process` one grey frame (any dtype) at a time, get the magnified float32 frame."""

    def __init__(self, shape: tuple[int, int], params: MagnifyParams):
        self.params = params
        self.n_levels = band_pass_levels(shape, params.levels)
        sos = params.sos()
        sizes, h, w = [], shape[0], shape[1]
        for _ in range(self.n_levels):
            sizes.append((h, w))
            h, w = (h + 1) // 2, (w + 1) // 2
        self.levels = [_Level(s, sos) for s in sizes]
        self.shape = tuple(shape)

    def process(self, frame: np.ndarray) -> np.ndarray:
        if frame.shape != self.shape:
            raise InputError(f"frame of {frame.shape} in a video of {self.shape}")
        pyr = laplacian_pyramid(frame.astype(np.float32), self.n_levels)
        gain = self.params.factor - 1.0
        out = [lvl.magnify(band, gain, self.params.sigma_px) for lvl, band in zip(self.levels, pyr[:-1])]
        return collapse(out + [pyr[-1]])

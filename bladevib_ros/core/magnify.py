"""Phase-based motion magnification with a Riesz pyramid, streaming.

Wadhwa, Rubinstein, Durand, Freeman (2014), "Riesz pyramids for fast phase-based video
magnification", ICCP: each Laplacian band and its Riesz transform form a quaternion whose
local phase moves with the image; the phase, temporally band-passed in [FMIN, FMAX] Hz,
shifts the band by (N - 1) x that phase, so in-band motion becomes N x (:class:`Magnifier`,
:func:`magnification_at`). The Riesz transform is exact (one DFT pair per level), not the
paper's 3-tap approximation. The band-pass is zero-phase (:mod:`bladevib_ros.core.zero_phase`),
so the magnified motion is in phase with the motion; memory does not grow with the video.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import signal

from bladevib_ros.core.zero_phase import BlockFiltFilt
from bladevib_ros.errors import InputError

MIN_LEVEL_PX = 4  # the low-pass residual is below this many pixels on its short side (it is not magnified)
EPS = 1e-6
# per pass of the forward-backward filter: |H|^2 within 0.46 % of 1 in the band, below 0.5 % beyond the transitions
PASS_DB = 0.02
STOP_DB = 23.0


@dataclass(frozen=True)
class MagnifyParams:
    band_hz: tuple[float, float]
    factor: float  # in-band motion is multiplied by this
    fps: float
    transition: float = 1.6  # the gain is 1 again below FMIN / this and above FMAX x this
    sigma_px: float = 2.0  # amplitude-weighted phase smoothing
    levels: int = 0  # Laplacian band-pass levels; 0: as many as fit (MIN_LEVEL_PX)

    def __post_init__(self):
        lo, hi = self.band_hz
        if not (0 < lo < hi < 0.5 * self.fps):
            raise InputError(f"band {lo:g}-{hi:g} Hz must satisfy 0 < FMIN < FMAX < {0.5 * self.fps:g} Hz "
                             f"(half the frame rate {self.fps:g} fps)")
        if not self.factor >= 1.0:
            raise InputError(f"factor {self.factor:g} must be >= 1")
        if not self.transition > 1.0:
            raise InputError(f"transition {self.transition:g} must be > 1")

    def sos(self) -> np.ndarray:
        """The lowest-order Butterworth H with |H|^2 within PASS_DB of 1 in the band, below STOP_DB beyond
        the transitions (a high-pass when FMAX x transition passes 0.95 x Nyquist)."""
        lo, hi = self.band_hz
        nyquist = 0.5 * self.fps
        if hi * self.transition < 0.95 * nyquist:
            wp, ws, kind = [lo, hi], [lo / self.transition, hi * self.transition], "bandpass"
        else:
            wp, ws, kind = lo, lo / self.transition, "highpass"
        order, wn = signal.buttord(wp, ws, PASS_DB, STOP_DB, fs=self.fps)
        return signal.butter(order, wn, btype=kind, fs=self.fps, output="sos").astype(np.float64)


def magnification_at(params: MagnifyParams, freq_hz) -> np.ndarray:
    """The factor by which motion at ``freq_hz`` is multiplied: 1 + (N - 1) |H(f)|^2."""
    _, h = signal.sosfreqz(params.sos(), worN=np.atleast_1d(np.asarray(freq_hz, float)), fs=params.fps)
    return 1.0 + (params.factor - 1.0) * np.abs(h) ** 2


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


class _Level:
    """One pyramid band's state: the previous quaternion and the accumulated phase."""

    def __init__(self, shape: tuple[int, int]):
        self.prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.phase = np.zeros((2,) + shape, np.float32)  # (phi cos theta, phi sin theta)
        self.amp0 = self.inv_weight = None  # the first frame's amplitude, 1 / its smoothed half-resolution
        self.multiplier = riesz_multiplier(shape)
        self.shape = shape
        self.half = ((shape[0] + 1) // 2, (shape[1] + 1) // 2)

    @property
    def size(self) -> int:
        """Elements of :meth:`weighted_phase`."""
        return 2 * self.half[0] * self.half[1]

    def weighted_phase(self, band: np.ndarray, sigma_px: float) -> np.ndarray:
        """Accumulate the band's phase; G * (A_0 phase) (G: the Gaussian, A_0: the first frame's amplitude)
        at half resolution, flat."""
        r1, r2 = riesz(band, self.multiplier)
        if self.prev is None:
            self.prev = (band, r1, r2)
            self.amp0 = cv2.magnitude(band, cv2.magnitude(r1, r2))
            self.inv_weight = 1.0 / (self._half(cv2.GaussianBlur(self.amp0, (0, 0), sigma_px)) + EPS)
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
        return np.concatenate([self._half(cv2.GaussianBlur(p * self.amp0, (0, 0), sigma_px)).ravel()
                               for p in self.phase])

    def shift(self, band: np.ndarray, filtered: np.ndarray, gain: float) -> np.ndarray:
        """The band moved by ``gain`` x its band-passed phase (``filtered``: :meth:`weighted_phase`, filtered)."""
        r1, r2 = riesz(band, self.multiplier)
        size = (self.shape[1], self.shape[0])
        # divided by the weight at the phase's resolution: the weighted mean it is meant to be (an edge's
        # amplitude is a few pixels wide; resampled once more than its weight, a moving edge's phase came out
        # 4 % short)
        pc, ps = (cv2.resize(f * self.inv_weight, size, interpolation=cv2.INTER_LINEAR) * gain
                  for f in filtered.reshape((2,) + self.half))
        # real part of exp(n psi) (I + i R1 + j R2): the band shifted by psi along n
        psi = cv2.magnitude(pc, ps) + EPS
        shifted = pc * r1
        shifted += ps * r2
        shifted *= np.sin(psi) / psi
        return np.cos(psi) * band - shifted

    def _half(self, image: np.ndarray) -> np.ndarray:
        return cv2.resize(image, (self.half[1], self.half[0]), interpolation=cv2.INTER_AREA)


class Magnifier:
    """Streaming magnifier of grey frames (any dtype): :meth:`push` a frame, get the frames now magnified.

    Each output is ``(tag, frame, magnified float32)``, in input order, ``delay_frames`` at most behind;
    :meth:`flush` at the end gives the rest, :meth:`run` does both over an iterable of ``(tag, frame)``.

    Each band I and its Riesz transform (R1, R2), the multiplier (i w_x, i w_y) / |w| in the
    Fourier domain, form a quaternion::

        I + i R1 + j R2 = A (cos phi + n sin phi),  n = i cos theta + j sin theta,

    whose phase phi along the local orientation theta changes by omega delta for a shift
    delta along theta (omega: the band's spatial frequency). Per pixel the quaternion phase
    (phi cos theta, phi sin theta) is accumulated from frame-to-frame differences
    (q_t q_{t-1}^*, so theta's sign flips do not wrap it), smoothed spatially weighted by
    the first frame's amplitude A_0 (a Gaussian of ``sigma_px``; a fixed weight keeps the
    filtered quantity linear in the phase, so light flicker does not become motion),
    band-passed in time, and the band shifted by (N - 1) x that phase. The pyramid's
    low-pass residual is left as it is. The paper's 3-tap Riesz approximation
    under-estimates the quadrature part away from a period of 4 px, hence the exact one.

    The band-pass gain |H|^2 is within ``PASS_DB`` of 1 over [FMIN, FMAX] and below
    ``STOP_DB`` outside [FMIN / r, FMAX r] (r = ``transition``). The phase is filtered at
    half each level's resolution, so the frames waiting for their backward pass hold a
    quarter of the phase's pixels: memory depends on the band, frame rate and size, not on
    the video's length. A frame is output once the filter's impulse response past it has
    decayed (:attr:`delay_frames`), its pyramid computed again from the frame.
    """

    def __init__(self, shape: tuple[int, int], params: MagnifyParams):
        self.params = params
        self.n_levels = band_pass_levels(shape, params.levels)
        sizes, h, w = [], shape[0], shape[1]
        for _ in range(self.n_levels):
            sizes.append((h, w))
            h, w = (h + 1) // 2, (w + 1) // 2
        self.levels = [_Level(s) for s in sizes]
        self._ends = np.cumsum([lvl.size for lvl in self.levels])
        self._filter = BlockFiltFilt(params.sos(), (1, int(self._ends[-1])))
        self._waiting: deque = deque()  # (tag, frame) without their filtered phase yet
        self.shape = tuple(shape)

    @property
    def delay_frames(self) -> int:
        return self._filter.block + self._filter.pad

    def push(self, frame: np.ndarray, tag=None) -> list[tuple[object, np.ndarray, np.ndarray]]:
        if frame.shape != self.shape:
            raise InputError(f"frame of {frame.shape} in a video of {self.shape}")
        pyr = laplacian_pyramid(frame.astype(np.float32), self.n_levels)
        sigma = self.params.sigma_px
        phase = np.concatenate([lvl.weighted_phase(band, sigma) for lvl, band in zip(self.levels, pyr[:-1])])
        self._waiting.append((tag, frame))
        return self._shift(self._filter.push(phase[None, :]))

    def flush(self) -> list[tuple[object, np.ndarray, np.ndarray]]:
        return self._shift(self._filter.flush())

    def run(self, frames: Iterable[tuple[object, np.ndarray]]) -> Iterator[tuple[object, np.ndarray, np.ndarray]]:
        for tag, frame in frames:
            yield from self.push(frame, tag)
        yield from self.flush()

    def _shift(self, filtered: list[np.ndarray]) -> list[tuple[object, np.ndarray, np.ndarray]]:
        out, gain = [], self.params.factor - 1.0
        for phase in filtered:
            tag, frame = self._waiting.popleft()
            pyr = laplacian_pyramid(frame.astype(np.float32), self.n_levels)
            parts = np.split(phase[0], self._ends[:-1])
            bands = [lvl.shift(band, part, gain) for lvl, band, part in zip(self.levels, pyr[:-1], parts)]
            out.append((tag, frame, collapse(bands + [pyr[-1]])))
        return out

"""Phase-based motion magnification, streaming: the Riesz pyramid's phase measures the motion, a warp magnifies it.

Wadhwa, Rubinstein, Durand, Freeman (2014), "Riesz pyramids for fast phase-based video
magnification", ICCP, measure the local phase of each Laplacian band; here that phase is
turned into a displacement field (phase-based optical flow, Fleet & Jepson 1990), the field
is band-passed in time by a zero-phase filter (:mod:`bladevib_ros.core.zero_phase`) and each
frame is warped by (N - 1) x the band-passed field (:class:`Magnifier`, :func:`magnification_at`).
Memory does not grow with the video.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import signal

from bladevib_ros.core.spline_warp import warp
from bladevib_ros.core.zero_phase import BlockFiltFilt, decay_samples
from bladevib_ros.errors import InputError

MIN_LEVEL_PX = 4  # the coarsest band is at least this many pixels on its short side
GRID_SCALE = 4  # the displacement field is held at 1 / this of the frame's resolution
WRAP_RAD = 0.5 * np.pi  # a band's frame-to-frame phase change beyond this is not used (the coarser bands measure it)
REG_REL = 1e-3  # Tikhonov term of the per-cell least squares, relative to the first frame's mean structure
EPS = 1e-9
BLOCK_DIVISOR = 4  # the zero-phase filter's backward blocks are its impulse response's length / this
# per pass of the forward-backward filter: |H|^2 within 0.46 % of 1 in the band, below 0.5 % beyond the transitions
PASS_DB = 0.02
STOP_DB = 23.0


@dataclass(frozen=True)
class MagnifyParams:
    band_hz: tuple[float, float]
    factor: float  # in-band motion is multiplied by this
    fps: float
    transition: float = 1.6  # the gain is 1 again below FMIN / this and above FMAX x this
    sigma_px: float = 8.0  # Gaussian window of the displacement's least squares (frame pixels)
    levels: int = 0  # pyramid levels; 0: as many as fit (MIN_LEVEL_PX)
    # levels finer than this do not measure the motion (the warp moves them all): the sensor's noise in a band's
    # gradient biases the least squares low (errors in variables), most in the finest band, where 2 DN of noise
    # on a real blade crop took 18 % off the motion (without it: 0.5 %)
    first_level: int = 1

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


# [1 4 6 4 1] / 16 twice: the low-pass of a band's complement and the anti-alias before each halving
LOW_PASS = np.convolve([1, 4, 6, 4, 1], [1, 4, 6, 4, 1]).astype(np.float32) / 256


def band_pyramid(image: np.ndarray, levels: int, first: int = 0) -> list[np.ndarray]:
    """High-pass bands G_k - L G_k, k = ``first`` .. ``levels`` - 1, of the Gaussian levels G_{k+1} = (L G_k)
    halved, finest first, float32.

    Unlike a Laplacian pyramid's bands (G_k - up(down(G_k))), each is shift-invariant at its own
    sampling: a sub-pixel motion moves its phase in proportion, also near a quarter of its
    sampling frequency, where the Laplacian band's aliased term moved the phase 14 % further.
    The bands overlap (they are not summed back).
    """
    out, g = [], image
    for k in range(levels):
        low = cv2.sepFilter2D(g, -1, LOW_PASS, LOW_PASS, borderType=cv2.BORDER_REFLECT)
        if k >= first:
            out.append(g - low)
        g = np.ascontiguousarray(low[::2, ::2])
    return out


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


def _spectral(shape: tuple[int, int]) -> dict[str, np.ndarray]:
    """Multipliers (h, w, 2) of the DFT: the Riesz pair and the exact derivatives d/dx, d/dy of it and of the band."""
    fy, fx = np.fft.fftfreq(shape[0]), np.fft.fftfreq(shape[1])
    fy[fy == -0.5], fx[fx == -0.5] = 0.0, 0.0  # an even size's Nyquist bin: a real derivative has none there
    wy = 2 * np.pi * fy[:, None] + 0 * fx[None, :]
    wx = 2 * np.pi * fx[None, :] + 0 * wy
    riesz_c = riesz_multiplier(shape)[..., 0] + 1j * riesz_multiplier(shape)[..., 1]  # R1 + i R2
    # m = a + i b with a, b each giving a real image (i wx, i wx / |w| ...): IDFT(m F) = IDFT(a F) + i IDFT(b F),
    # two real images for one inverse DFT
    mults = {"riesz": riesz_c, "dx_riesz": 1j * wx * riesz_c, "dy_riesz": 1j * wy * riesz_c,
             "grad": 1j * wx - wy}  # d/dx + i d/dy of the band
    return {k: np.dstack([v.real, v.imag]).astype(np.float32) for k, v in mults.items()}


class _Level:
    """One pyramid band: its previous monogenic signal, and the per-cell normal equations of the displacement."""

    def __init__(self, shape: tuple[int, int], scale_px: float):
        self.shape = shape
        self.scale_px = scale_px  # frame pixels per pixel of this band
        self.mult = _spectral(shape)
        self.prev: tuple[np.ndarray, ...] | None = None

    def normal_equations(self, band: np.ndarray) -> list[np.ndarray] | None:
        """(M11, M12, M22, b1, b2) at this band's resolution for the displacement (frame px) since the previous
        frame: M d = b, the weighted least squares of J d = delta phi at each pixel; None for the first frame.

        The band I and its Riesz transform R = (R1, R2) form the monogenic signal; its phase vector changes by
        delta phi = (I' R - R' I) / A^2 (the vector part of q_t q_{t-1}^*, with its angle: ``arctan2``) between
        frames. Content moved by d gives delta phi = J d with J = (R grad I - I grad R)^T / A^2 (2 x 2; rows:
        R1, R2; columns: x, y), evaluated midway between the frames. Each pixel's equation is weighted by A^2
        (what the phase's noise scales with), none where |delta phi| > WRAP_RAD (it may have wrapped).
        """
        spectrum = cv2.dft(band, flags=cv2.DFT_COMPLEX_OUTPUT)

        def inverse(name):
            out = cv2.idft(cv2.mulSpectrums(spectrum, self.mult[name], 0), flags=cv2.DFT_SCALE | cv2.DFT_COMPLEX_OUTPUT)
            return out[..., 0], out[..., 1]

        r1, r2 = inverse("riesz")
        r1x, r2x = inverse("dx_riesz")
        r1y, r2y = inverse("dy_riesz")
        ix, iy = inverse("grad")
        # C = A^2 J (not yet divided), with A^2 = I^2 + |R|^2
        cur = (band, r1, r2, r1 * ix - band * r1x, r1 * iy - band * r1y, r2 * ix - band * r2x, r2 * iy - band * r2y)
        prev, self.prev = self.prev, cur
        if prev is None:
            return None
        p0, p1, p2 = prev[:3]
        real = band * p0 + r1 * p1 + r2 * p2
        qx = p0 * r1 - band * p1
        qy = p0 * r2 - band * p2
        vec = cv2.magnitude(qx, qy) + EPS
        dphi = np.arctan2(vec, real)
        a2 = 0.5 * (band * band + r1 * r1 + r2 * r2 + p0 * p0 + p1 * p1 + p2 * p2) + EPS
        weight = (dphi < WRAP_RAD) / a2  # A^2 x (1 / A^2)^2: the equations are in C, not J
        dphi *= 1.0 / vec
        px, py = dphi * qx, dphi * qy  # delta phi (rad)
        c11, c12, c21, c22 = (0.5 * (c + q) / self.scale_px for c, q in zip(cur[3:], prev[3:]))
        # M = J^T W J, b = J^T W delta phi (W = A^2), J = C / A^2: b in C times A^2 / A^2
        w_b = (dphi < WRAP_RAD).astype(np.float32)
        return [weight * (c11 * c11 + c21 * c21), weight * (c11 * c12 + c21 * c22), weight * (c12 * c12 + c22 * c22),
                w_b * (c11 * px + c21 * py), w_b * (c12 * px + c22 * py)]


class Magnifier:
    """Streaming magnifier of grey frames (any dtype): :meth:`push` a frame, get the frames now magnified.

    Each output is ``(tag, frame, magnified float32)``, in input order, ``delay_frames`` at most behind;
    :meth:`flush` at the end gives the rest, :meth:`run` does both over an iterable of ``(tag, frame)``.

    Per frame, each band's (:func:`band_pyramid`) monogenic signal gives equations J d = delta phi for the
    displacement d since the previous frame (:meth:`_Level.normal_equations`); their normal
    equations, summed over the bands and over a Gaussian window of ``sigma_px`` (Lucas-Kanade
    on phase), give d on a grid of 1 / ``GRID_SCALE`` the resolution, regularised by
    ``REG_REL`` x the first frame's mean trace so that a cell without structure stays still.
    With ``anchors`` (windows (x_px, y_px, half_px): the fixed points), the translation their cells
    moved by (:class:`AnchorMotion`) is taken out of d: motion shared with them is not magnified.
    The displacement D_t = sum of d is band-passed in time (zero-phase, |H|^2 within
    ``PASS_DB`` of 1 over [FMIN, FMAX], below ``STOP_DB`` outside [FMIN / r, FMAX r], r =
    ``transition``) and the frame warped by (N - 1) BP(D_t): out(p) = frame(p - (N - 1) BP(D_t)(p)).

    Warping moves every spatial frequency of the content by the same displacement; shifting each
    band's phase instead (Wadhwa et al.) moves a band's frequency w by (N - 1) phi / w, which, for
    a band an octave or more wide, falls short of (N - 1) d by E[w]^2 / E[w^2] (10-20 % on real
    texture). The phase is frame-to-frame and brightness-invariant: flicker is not motion. Memory:
    the frames and displacement fields waiting for the backward pass (``delay_frames``: the
    filter's impulse response, 1 + 1 / ``BLOCK_DIVISOR`` times), whatever the video's length.
    """

    def __init__(self, shape: tuple[int, int], params: MagnifyParams, anchors: Iterable[tuple[float, float, float]] = ()):
        self.params = params
        self.shape = tuple(shape)
        self.n_levels = max(band_pass_levels(shape, params.levels), params.first_level + 1)
        sizes, h, w = [], shape[0], shape[1]
        for _ in range(self.n_levels):
            sizes.append((h, w))
            h, w = (h + 1) // 2, (w + 1) // 2
        self.levels = [_Level(s, 2.0 ** k) for k, s in enumerate(sizes) if k >= params.first_level]
        self.grid = (max(1, -(-shape[0] // GRID_SCALE)), max(1, -(-shape[1] // GRID_SCALE)))
        sos = params.sos()
        # short blocks: frames wait block + pad; the backward pass, on the small field, is cheap to repeat
        pad = decay_samples(sos)
        self._filter = BlockFiltFilt(sos, (1, 2 * self.grid[0] * self.grid[1]), pad, max(1, pad // BLOCK_DIVISOR))
        self._waiting: deque = deque()  # (tag, frame) without their filtered displacement yet
        self._displacement = np.zeros((2,) + self.grid, np.float32)  # D_t, frame px
        self._reg: float | None = None
        anchors = list(anchors)
        self._anchors = AnchorMotion(self.grid, anchors) if anchors else None

    @property
    def delay_frames(self) -> int:
        return self._filter.block + self._filter.pad

    def push(self, frame: np.ndarray, tag=None) -> list[tuple[object, np.ndarray, np.ndarray]]:
        return list(self._warped(self._filtered(tag, frame, self._measure(frame))))

    def flush(self) -> list[tuple[object, np.ndarray, np.ndarray]]:
        return list(self._warped(self._filter.flush()))

    def run(self, frames: Iterable[tuple[object, np.ndarray]]) -> Iterator[tuple[object, np.ndarray, np.ndarray]]:
        """Lazily: a block's (or the end's) frames are warped one at a time, as they are asked for.

        A frame's motion is measured in a thread of its own while the frames before it are
        warped (and, in the caller, encoded): the bands' DFTs and OpenCV's filters release the GIL.
        """
        pending: deque = deque()
        with ThreadPoolExecutor(1, thread_name_prefix="measure") as measure:
            try:
                for tag, frame in frames:
                    pending.append((tag, frame, measure.submit(self._measure, frame)))
                    if len(pending) > 1:
                        tag, frame, step = pending.popleft()
                        yield from self._warped(self._filtered(tag, frame, step.result()))
                for tag, frame, step in pending:
                    yield from self._warped(self._filtered(tag, frame, step.result()))
            finally:
                for *_, step in pending:
                    step.cancel()
        yield from self._warped(self._filter.flush())

    def _measure(self, frame: np.ndarray) -> np.ndarray | None:
        """The displacement (2, grid) since the previous frame (None for the first); frames in order."""
        if frame.shape != self.shape:
            raise InputError(f"frame of {frame.shape} in a video of {self.shape}")
        pyr = band_pyramid(frame.astype(np.float32), self.n_levels, self.params.first_level)
        eqs = [lvl.normal_equations(band) for lvl, band in zip(self.levels, pyr)]
        return None if eqs[0] is None else self._solve(eqs)

    def _filtered(self, tag, frame: np.ndarray, step: np.ndarray | None) -> list[np.ndarray]:
        """The frame's displacement in, the band-passed displacements now final out."""
        if step is not None:
            self._displacement += step
        self._waiting.append((tag, frame))
        return self._filter.push(self._displacement.reshape(1, -1).copy())  # the filter keeps inputs

    def _solve(self, eqs: list[list[np.ndarray]]) -> np.ndarray:
        """The displacement (2, grid) since the previous frame from the bands' normal equations."""
        size = (self.grid[1], self.grid[0])
        total = [np.zeros(self.grid, np.float32) for _ in range(5)]
        for lvl, parts in zip(self.levels, eqs):
            interp = cv2.INTER_AREA if parts[0].shape[0] > self.grid[0] else cv2.INTER_LINEAR
            pixels_per_cell = (GRID_SCALE / lvl.scale_px) ** 2  # a sum over the cell's pixels, not their mean
            for acc, part in zip(total, parts):
                acc += pixels_per_cell * cv2.resize(part, size, interpolation=interp)
        sigma = self.params.sigma_px / GRID_SCALE
        m11, m12, m22, b1, b2 = (cv2.GaussianBlur(t, (0, 0), sigma) for t in total)
        if self._reg is None:  # the first equations set the scale of "no structure"
            self._reg = REG_REL * float(np.mean(m11 + m22)) + EPS
        m11 += self._reg
        m22 += self._reg
        det = m11 * m22 - m12 * m12
        d = np.stack([(m22 * b1 - m12 * b2) / det, (m11 * b2 - m12 * b1) / det])
        return d if self._anchors is None else d - self._anchors.field(d, (m11, m12, m22))

    def _warped(self, filtered: list[np.ndarray]) -> Iterator[tuple[object, np.ndarray, np.ndarray]]:
        gain, size = self.params.factor - 1.0, (self.shape[1], self.shape[0])
        for d in filtered:
            tag, frame = self._waiting.popleft()
            dx, dy = (gain * cv2.resize(c, size, interpolation=cv2.INTER_CUBIC) for c in d.reshape((2,) + self.grid))
            yield tag, frame, warp(frame, dx, dy)


class AnchorMotion:
    """The translation that a displacement moved the anchors' cells by (the fixed points': what is left of the
    drift in a stabilised video), to be taken out of the motion that is magnified.

    Anchors are windows (x_px, y_px, half_px) of the frame. The translation t minimises the sum
    over their cells of (d - t)^T M (d - t) (M: the cell's normal matrix), so that an anchor on
    an edge constrains only the motion across it: t = (sum M)^-1 sum M d. A translation only: a
    rotation and scale fitted on windows a few hundred pixels from the blade put their noise on
    it by the lever arm (on the ``ideal`` scene, 15-25 % of its in-band motion).
    """

    def __init__(self, grid: tuple[int, int], anchors: list[tuple[float, float, float]]):
        ys, xs = (np.mgrid[0:grid[0], 0:grid[1]] + 0.5) * GRID_SCALE - 0.5
        inside = np.zeros(grid, bool)
        for x, y, half in anchors:
            inside |= (np.abs(xs - x) <= half) & (np.abs(ys - y) <= half)
        self.cells = np.nonzero(inside)

    def field(self, d: np.ndarray, normal: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
        """(2, 1, 1): the anchors' translation (``d``: (2, grid); ``normal``: M11, M12, M22 on the grid)."""
        m11, m12, m22 = (float(m[self.cells].sum()) for m in normal)
        u, v = d[0][self.cells], d[1][self.cells]
        b = np.array([float((normal[0][self.cells] * u + normal[1][self.cells] * v).sum()),
                      float((normal[1][self.cells] * u + normal[2][self.cells] * v).sum())])
        t = np.linalg.lstsq(np.array([[m11, m12], [m12, m22]]), b, rcond=None)[0]
        return t.astype(np.float32).reshape(2, 1, 1)

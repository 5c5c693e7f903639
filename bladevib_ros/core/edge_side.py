"""A blade edge with one uniform side in front of clutter: finding it (:func:`uniform_side`) and fitting it
(:class:`OneSidedEdge`), for :class:`~bladevib_ros.core.subpixel.ReferenceTemplate`."""
from __future__ import annotations

from dataclasses import dataclass, replace
import math

import numpy as np
from scipy.special import erf as _erf

MAX_EDGE_TURN_DEG = 5.0  # a one-sided edge's line is turned by at most this per fit pass (the search's coarse step)


@dataclass(frozen=True)
class EdgeSide:
    """A straight edge through a template with one uniform side: ``u = n·x − offset`` > 0 on that side."""

    normal: np.ndarray  # unit (x, y) towards the uniform side
    offset_px: float
    contrast: float  # |mean(uniform side) − mean(near other side)|
    sd_uniform: float
    sd_other: float


def uniform_side(raw: np.ndarray, weight: np.ndarray, band_px: float = 2.5, max_offset_px: int = 6,
                 max_sd_ratio: float = 0.15, min_texture_ratio: float = 3.0,
                 min_texture_contrast: float = 0.05) -> EdgeSide | None:
    """The straight edge with one uniform side in ``raw`` (a blade in front of a textured background), or None.

    Search over lines ``u = n(θ)·x − c`` (θ over the circle, ``c`` within
    ``max_offset_px`` of the centre; 5° × 1 px, then 0.5° × 0.25 px around the
    best): the side ``u > band_px`` should be uniform (weighted sd ``σ_A``) and
    differ from the near other side ``−band_px − 4 < u < −band_px`` (mean step
    ``Δ``); the line minimising ``σ_A / Δ`` wins. None unless
    ``σ_A / Δ <= max_sd_ratio`` and the far side ``u < −band_px − 4`` is textured
    (``σ_B >= min_texture_ratio σ_A`` and ``σ_B >= min_texture_contrast Δ``):
    with both sides uniform the full template is a clean edge already.
    """
    h, w = raw.shape
    gy, gx = np.mgrid[0:h, 0:w]
    gx = (gx - (w - 1) / 2.0).ravel()
    gy = (gy - (h - 1) / 2.0).ravel()
    wv = weight.ravel().astype(np.float64)
    t = raw.ravel().astype(np.float64)
    q = 0.25  # px: offsets, band and bins are multiples of it, so half-plane sums are cumulative bin sums

    def search(th, c):
        k = np.ceil((np.cos(th)[:, None] * gx + np.sin(th)[:, None] * gy) / q).astype(np.int64) - 1  # (θ, pixels)
        k0 = int(k.min())
        nb = int(k.max()) - k0 + 1
        flat = (k - k0 + nb * np.arange(len(th))[:, None]).ravel()
        # prefix[:, θ, j]: sums of w, w t, w t² over the bins below j, i.e. over u <= (j + k0) q
        prefix = np.zeros((3, len(th), nb + 1))
        for row, v in enumerate((wv, wv * t, wv * t * t)):
            prefix[row, :, 1:] = np.cumsum(np.bincount(flat, np.tile(v, len(th)), len(th) * nb).reshape(len(th), nb),
                                           axis=1)

        def below(thr):  # sums over u <= thr for every (θ, c)
            return prefix[:, :, np.clip(np.round(thr / q).astype(np.int64) - k0, 0, nb)]

        def stats(sums):
            s0 = np.maximum(sums[0], 1e-12)
            mean = sums[1] / s0
            return sums[0], mean, np.sqrt(np.maximum(sums[2] / s0 - mean * mean, 0.0))

        total = prefix[:, :, -1:]
        s_a, m_a, sd_a = stats(total - below(c + band_px))
        _, m_n, _ = stats(below(c - band_px) - below(c - band_px - 4))
        _, _, sd_b = stats(below(c - band_px - 4))  # beyond the edge's own profile
        step = np.abs(m_a - m_n)
        score = sd_a / np.maximum(step, 1e-12)
        score[s_a < 0.25 * wv.sum()] = np.inf  # a sliver is uniform by chance
        ia, ic = np.unravel_index(int(np.argmin(score)), score.shape)
        return th[ia], c[ic], score[ia, ic], step[ia, ic], sd_a[ia, ic], sd_b[ia, ic]

    th, c, *_ = search(np.radians(np.arange(0.0, 360.0, 5.0)), np.arange(-max_offset_px, max_offset_px + 1.0))
    th, c, score, step, sd_a, sd_b = search(th + np.radians(np.arange(-5.0, 5.1, 0.5)), c + np.arange(-1.0, 1.1, 0.25))
    if not (score <= max_sd_ratio and sd_b >= max(min_texture_ratio * sd_a, min_texture_contrast * step)):
        return None
    return EdgeSide(np.array([np.cos(th), np.sin(th)]), float(c), float(step), float(sd_a), float(sd_b))


def side_mask(side: EdgeSide, h: int, w: int, band_px: float) -> np.ndarray:
    """1 on the uniform side and ``band_px`` beyond the edge, falling linearly to 0 one pixel further."""
    gy, gx = np.mgrid[0:h, 0:w]
    u = side.normal[0] * (gx - (w - 1) / 2.0) + side.normal[1] * (gy - (h - 1) / 2.0) - side.offset_px
    return np.clip(u + band_px + 1.0, 0.0, 1.0).astype(np.float32)


class OneSidedEdge:
    """Across-edge position of a blurred straight edge whose far side changes (a blade over moving clutter).

    The image of a blade edge is the blade ``B`` composited over the
    background ``b`` with a blurred coverage ``Φ((u − c − e)/σ)`` (``Φ`` the
    normal CDF, ``u = n·x`` across the edge in template coordinates ``x``).
    Per strip ``r`` (image rows for a near-vertical edge, else columns) the
    background next to the edge is a level plus a slope, both unknown and
    changing from strip to strip and frame to frame (it may be brighter or
    darker than the blade, which flips the polarity):

        P_r(u) ≈ a_r + g_r M − h_r D + k_r (u − c)(1 − M),
        M = Φ((u − c)/σ),  D = Φ'((u − c)/σ)/σ,  h_r = g_r e,

    a weighted linear least-squares fit per strip (the background slope
    ``k_r``, with ``ramp``, removes the bias ``~ b′σ²/(B − b)`` that a
    constant background leaves, at ~0.4 of the information on ``e``); the shared shift is the information-weighted combination
    ``e = −Σ g_r h_r q_r / Σ g_r² q_r`` (``q_r = 1/(A_r⁻¹)_{33}``, the
    information of ``h_r``). Weights: the side mask (uniform side plus a band
    beyond the edge) times the Hann window, so the clutter farther out is
    ignored. ``σ`` and ``c`` are fitted on the first frame, whose fit the
    later ones reproduce; ``quality`` is the correlation of the patch with
    the fitted model (√R² after the strip means). Its free per-strip terms
    fit clutter too (~0.9 on a wrong structure, > 0.98 on the edge), so its
    validity threshold is higher than a template NCC's.
    """

    SIGMAS_PX = (0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0)  # blur candidates of the first-frame fit

    def __init__(self, raw: np.ndarray, side: EdgeSide, weight: np.ndarray,
                 sigmas_px: tuple[float, ...] = SIGMAS_PX, ramp: bool = True):
        self.ramp = ramp
        h, w = raw.shape
        self.normal = side.normal
        self.rows = abs(self.normal[0]) >= abs(self.normal[1])
        gy, gx = np.mgrid[0:h, 0:w]
        u = self.normal[0] * (gx - (w - 1) / 2.0) + self.normal[1] * (gy - (h - 1) / 2.0)
        self._u = self._strips(u)
        self._w = self._strips(weight.astype(np.float64))
        best = None
        for sigma in sigmas_px:
            self.sigma_px, self.offset_px = sigma, side.offset_px
            for _ in range(10):
                self._set_basis()
                e, q = self.fit(raw)
                self.offset_px += float(np.clip(e, -sigma, sigma))
                if abs(e) < 1e-4:
                    break
            # the step is near the searched line: a fit that walked away found some other structure
            if abs(self.offset_px - side.offset_px) <= 3.0 and (best is None or q > best[0]):
                best = (q, sigma, self.offset_px)
        _, self.sigma_px, self.offset_px = best or (0.0, 1.0, side.offset_px)
        self._set_basis()

    def _strips(self, a: np.ndarray) -> np.ndarray:
        return a if self.rows else a.T

    def _set_basis(self) -> None:
        v = (self._u - self.offset_px) / self.sigma_px
        m = 0.5 * (1.0 + _erf(v / np.sqrt(2.0)))
        d = np.exp(-0.5 * v * v) / (np.sqrt(2 * np.pi) * self.sigma_px)
        cols = [np.ones_like(m), m, d]  # level, step, its derivative (the shift)
        if self.ramp:
            cols.append((v * self.sigma_px) * (1.0 - m))  # background slope beyond the edge
        self._basis = np.stack(cols, axis=-1)  # (strips, samples, parameters)
        wb = self._basis * self._w[..., None]
        self._wb = wb
        self._ainv = np.linalg.pinv(np.einsum("rki,rkj->rij", wb, self._basis), rcond=1e-9)
        self._info = 1.0 / np.maximum(self._ainv[:, 2, 2], 1e-300)
        self._wsum_r = self._w.sum(axis=1)

    def step(self, patch: np.ndarray) -> float:
        """The edge's step ``|B − b|``: the strips' gains ``g_r``, rms weighted by their information."""
        g = self._coefficients(self._strips(patch.astype(np.float64)))[:, 1]
        return float(np.sqrt(np.sum(g * g * self._info) / max(float(np.sum(self._info)), 1e-300)))

    def blade_level(self, patch: np.ndarray) -> float:
        """The uniform (blade) side's grey level ``a_r + g_r`` (``M`` → 1, ``D`` and the slope term → 0 there),
        averaged over the strips by their weight."""
        return self._level(self._coefficients(self._strips(patch.astype(np.float64))))

    def _level(self, coef: np.ndarray) -> float:
        return float(np.sum((coef[:, 0] + coef[:, 1]) * self._wsum_r) / max(float(np.sum(self._wsum_r)), 1e-300))

    def turned(self, side: EdgeSide, patch: np.ndarray) -> EdgeSide:
        """``side`` with its line turned onto the edge of ``patch``.

        Each strip r (at ``y_r`` along the edge from the centre) has its own shift
        ``e_r = −h_r / g_r`` with information ``g_r² q_r`` (:meth:`fit`); a weighted line
        ``e_r = a + b y_r`` through them says that the edge is ``n·x − c = a + b y``, i.e.
        ``(n − b ∇y)·x = c + a``: the normal turns by ``atan b`` (at most
        :data:`MAX_EDGE_TURN_DEG`) and the offset moves by ``a`` (normalised with it).
        """
        coef = self._coefficients(self._strips(patch.astype(np.float64)))
        g, hh = coef[:, 1], coef[:, 2]
        info = g * g * self._info
        use = info > 1e-9 * max(float(info.max()), 1e-300)
        if use.sum() < 3:
            return side
        y = np.arange(len(g), dtype=np.float64)[use] - (len(g) - 1) / 2.0
        w = np.sqrt(info[use])
        (b, a), *_ = np.linalg.lstsq(np.column_stack([y, np.ones_like(y)]) * w[:, None], -hh[use] / g[use] * w, rcond=None)
        b = float(np.clip(b, -math.tan(math.radians(MAX_EDGE_TURN_DEG)), math.tan(math.radians(MAX_EDGE_TURN_DEG))))
        along = np.array([0.0, 1.0]) if self.rows else np.array([1.0, 0.0])  # ∇ of the strip coordinate
        n = side.normal - b * along
        norm = float(np.hypot(*n))
        return replace(side, normal=n / norm, offset_px=(side.offset_px + float(a)) / norm)

    def _coefficients(self, pr: np.ndarray) -> np.ndarray:
        """Per strip of ``pr`` (the patch as strips): the least-squares (level, step g_r, shift term h_r[, slope])."""
        return np.einsum("rij,rj->ri", self._ainv, np.einsum("rki,rk->ri", self._wb, pr))

    def _shift(self, coef: np.ndarray) -> float:
        """The shared shift ``e = −Σ g_r h_r q_r / Σ g_r² q_r`` from the strips' coefficients."""
        g, hh = coef[:, 1], coef[:, 2]
        den = float(np.sum(g * g * self._info))
        return -float(np.sum(g * hh * self._info)) / den if den > 0 else 0.0

    def shift(self, patch: np.ndarray) -> float:
        """The edge's shift along the normal in template pixels, as :meth:`fit`'s, without the quality (the
        Gauss–Newton steps need the quality only at their result)."""
        return self._shift(self._coefficients(self._strips(patch.astype(np.float64))))

    def fit(self, patch: np.ndarray) -> tuple[float, float]:
        """(e, quality): the edge's shift along the normal in template pixels, and the model correlation."""
        pr = self._strips(patch.astype(np.float64))
        coef = self._coefficients(pr)
        return self._shift(coef), self._quality(pr, coef)

    def quality_and_level(self, patch: np.ndarray) -> tuple[float, float]:
        """:meth:`fit`'s quality and :meth:`blade_level` of one patch, its strips' coefficients computed once."""
        pr = self._strips(patch.astype(np.float64))
        coef = self._coefficients(pr)
        return self._quality(pr, coef), self._level(coef)

    def _quality(self, pr: np.ndarray, coef: np.ndarray) -> float:
        """The model correlation √R² of the strips ``pr`` with their coefficients ``coef``."""
        res = pr - np.einsum("rki,ri->rk", self._basis, coef)
        mean = np.sum(self._w * pr, axis=1) / np.maximum(self._wsum_r, 1e-300)
        tot = float(np.sum(self._w * (pr - mean[:, None]) ** 2))
        r2 = 1.0 - float(np.sum(self._w * res * res)) / tot if tot > 0 else 0.0
        return float(np.sqrt(max(r2, 0.0)))

"""Sub-pixel localisation: reference-template Lucas–Kanade.

The second stage after the DSST's continuous correlation peak
(:func:`bladevib_ros.core.dsst.newton_peak`): :class:`ReferenceTemplate` refines the
position against the first frame's template by inverse-compositional Gauss–Newton
(Baker & Matthews, "Lucas-Kanade 20 years on", IJCV 2004, §3.2), so it cannot drift with
the online model. Edges (aperture problem) are measured across their normal only; a
blade edge in front of clutter by :class:`OneSidedEdge` on its uniform side
(:func:`uniform_side`, :func:`side_mask`).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
import copy
import math

import cv2
import numpy as np
from scipy import ndimage
from scipy.signal import windows

from bladevib_ros.core.clutter import LAYER_MAX_SIZE_PX, BladeLayer, ClutterFix, ClutterMemory
from bladevib_ros.core.edge_side import OneSidedEdge, side_mask, uniform_side
from bladevib_ros.core.features import gradient
from bladevib_ros.core.interpolation import crop_replicate, sample_patch


def hann2d(h: int, w: int) -> np.ndarray:
    """Separable Hann window that is zero just outside the patch (all weights > 0)."""
    return np.outer(np.hanning(h + 2)[1:-1], np.hanning(w + 2)[1:-1]).astype(np.float32)


def edge_window(h: int, w: int, normal: np.ndarray, taper: float = 0.25) -> np.ndarray:
    """Hann across an edge, Tukey (cosine ``taper`` fraction, 1 = Hann) along it; zero just outside the patch.

    Along the edge nothing is measured, so a Hann taper there only discards
    rows: with the Tukey window every row but the ends counts fully. The
    axes are the patch's: rows along the edge where it is nearer vertical.
    """
    along_rows = abs(normal[0]) >= abs(normal[1])
    tukey_1d = (lambda n: windows.tukey(n + 2, taper)[1:-1])
    hann_1d = (lambda n: np.hanning(n + 2)[1:-1])
    wy, wx = (tukey_1d(h), hann_1d(w)) if along_rows else (hann_1d(h), tukey_1d(w))
    return np.outer(wy, wx).astype(np.float32)


EDGE_NORMAL_SIGMA_PX = 1.0  # Gaussian-derivative scale of :func:`edge_normal`


def edge_normal(img: np.ndarray, x: float, y: float, w: int, h: int, weight: np.ndarray,
                sigma_px: float = EDGE_NORMAL_SIGMA_PX) -> np.ndarray:
    """Unit normal of the straight edge in the ``h`` x ``w`` patch of ``img`` at ``(x, y)``.

    The dominant eigenvector of the structure tensor ``Σ w ∇I_σ ∇I_σᵀ`` with
    Gaussian-derivative gradients ``∇I_σ = ∇G_σ * I`` (Förstner & Gülch 1987;
    Bigün & Granlund 1987), computed on the patch plus the kernel's radius so
    that no border enters. Not the LK Hessian's: its centred differences are not
    rotation invariant, and on an edge a few tenths of a pixel sharp they turn
    the eigenvector away from the nearest image axis
    (``test_edge_normal_of_a_sharp_tilted_edge``). Where the true motion has a
    component along the edge (the blade's parallax against the fixed points), a
    normal ε off the edge's reads ε times it across the edge.
    """
    m = int(4.0 * sigma_px + 0.5)  # scipy's kernel radius at its default truncate=4
    big = sample_patch(img, x, y, w + 2 * m, h + 2 * m, dtype=np.float64)
    gx = ndimage.gaussian_filter(big, sigma_px, order=(0, 1))[m:-m, m:-m]
    gy = ndimage.gaussian_filter(big, sigma_px, order=(1, 0))[m:-m, m:-m]
    wx, wy = weight * gx, weight * gy
    tensor = np.array([[np.sum(wx * gx), np.sum(wx * gy)], [np.sum(wx * gy), np.sum(wy * gy)]])
    n = np.linalg.eigh(tensor)[1][:, 1]
    return n / np.linalg.norm(n)


# far side's sd / edge contrast above which the one-sided edge model fits a background slope per strip: it removes
# the clutter's bias but amplifies noise and profile mismatch where the far side is nearly uniform (measured:
# complex_background P1/P2/P5 0.18-1.1 gain from it, far P2-P4 0.06-0.11 lose: 0.03 -> 0.04-0.16 px)
RAMP_TEXTURE_CONTRAST = 0.15
# far-side NCC with the first frame's below which the far side is a background moving behind the edge, not part of
# the edge's own object (far: the blade interior beside the sky moves with the edge and never switches, measured;
# clutter drifting behind a blade decorrelates within a few px)
FAR_SIDE_MOVED_NCC = 0.5
# far-side NCC below which a one-sided edge's far side no longer moves with it (ReferenceTemplate._refine_rigid)
RIGID_FAR_NCC = 0.9
RIGID_PROBATION_FRAMES = 30  # ... and the frames in which it must agree with the model's before it measures,
RIGID_AGREE_PX = 0.1  # ... within this mean difference across the edge
RIGID_AGREE_RATE = 0.05  # ... then its running mean's rate
EDGE_FIT_PASSES = 4  # one-sided edge: fits of the blurred step, the line turned onto the edge between them


def _normalised(patch: np.ndarray, weight: np.ndarray, wsum: float) -> tuple[np.ndarray, float]:
    mean = float(np.sum(weight * patch)) / wsum
    c = patch - mean
    sd = float(np.sqrt(np.sum(weight * c * c) / wsum))
    return (c / sd if sd > 0 else c), sd


@dataclass
class Refinement:
    """Result of :meth:`ReferenceTemplate.refine`."""

    x: float
    y: float
    scale: float
    ncc: float  # Hann-weighted normalised correlation with the reference at the solution
    iterations: int
    converged: bool
    # the image under the template at the solution, which the NCC is blind to (a flash, an occluder of the same
    # texture): its weighted mean and sd; a one-sided edge's blade level (OneSidedEdge.blade_level) and NaN (its
    # step follows the clutter beyond the edge)
    level: float = math.nan
    contrast: float = math.nan


class ReferenceTemplate:
    """The first-frame appearance of one point, for drift-free sub-pixel refinement.

    Inverse-compositional Gauss–Newton (Baker & Matthews, IJCV 2004, §3.2) for a
    translation warp ``x ↦ p + s x`` (``s`` the DSST scale), weighted by a Hann window ``w``,
    with a per-iteration gain/offset normalisation of the sampled patch (zero-mean, unit
    weighted variance: invariant to affine illumination change)::

        H = Σ w J⊥ᵀJ⊥,   Δp = H⁻¹ Σ w J⊥ᵀ (Ĩ(p + s x) − T̃),   p ← p − s Δp,

    ``J⊥`` the warp Jacobian ``[∇T, x·∇T]`` of the normalised template
    (:meth:`_normalised_jacobian`). Separable quintic B-spline resampling keeps the
    interpolation bias small.

    Aperture problem: if the smaller eigenvalue of ``H`` is below ``edge_ratio`` times the
    larger, the template is an edge; the update is restricted to the edge normal ``n``,
    ``Δp = n (nᵀb) / (nᵀHn)`` (:attr:`edge_normal`), with a window Hann across the edge and
    flat (Tukey) along it (:func:`edge_window`).

    A blade edge in front of clutter (``one_sided``): the clutter makes the whole template
    2-D textured and, moving behind the blade, biases LK and drops the NCC. :func:`uniform_side`
    finds the straight edge with one uniform side; the point is then an edge along that line,
    the weights keep the uniform side plus a band beyond the edge (:func:`side_mask`), and the
    position across the edge is fitted with :class:`OneSidedEdge` (a blurred step with its own
    gain and offset per strip; its model correlation is the NCC). Where the clutter now under
    the edge has been seen before, the shift is fitted over it
    (:class:`~bladevib_ros.core.clutter.ClutterMemory`).
    """

    def __init__(self, img: np.ndarray, x: float, y: float, w: int, h: int, edge_ratio: float = 0.1,
                 one_sided: bool = False, side_band_px: float = 3.0, edge_along_taper: float = 0.25,
                 clutter_memory: bool = True, blade_layer: bool = True):
        """``edge_along_taper``: the window of a plain edge along it (:func:`edge_window`; 1 = Hann);
        ``clutter_memory``: a one-sided edge remembers the clutter beyond it (:class:`ClutterMemory`);
        ``blade_layer``: a blade 2-D point over clutter is weighted on the blade's region (:class:`BladeLayer`)."""
        self.w, self.h = int(w), int(h)
        self.x0, self.y0 = float(x), float(y)
        raw = sample_patch(img, x, y, self.w, self.h)
        self.raw = raw  # unnormalised reference, for re-detection by template matching
        hann = hann2d(self.h, self.w)
        self.side = uniform_side(raw, hann) if one_sided else None
        self.mask: np.ndarray | None = None
        self.edge_model: OneSidedEdge | None = None
        self.clutter: ClutterMemory | None = None  # a one-sided edge's remembered background
        self._clutter_fix: ClutterFix | None = None  # ... where the last refinement found it
        self._far_watch = False
        self.layer: BladeLayer | None = None  # a blade 2-D point over clutter: its blade region, while it is sought
        self._layers: list[ReferenceTemplate] = []  # ... the candidates, each weighted on its region
        self._rigid: ReferenceTemplate | None = None  # a one-sided edge's plain edge LK while its far side is rigid
        self._model_offset = (0.0, 0.0)  # ... and the model's position from its result in the last refinement
        self._rigid_frames, self._rigid_gap_px = 0, 0.0  # ... the frames both ran, their difference (_rigid_agrees)
        if self.side is not None:
            # the search's line sits where the uniform side starts; the fitted step is the edge: re-centre the
            # mask on it (passes: the fit depends on the mask a little), and turn the line onto the edge: the search's
            # 0.5 deg grid minimises the uniform side's spread, which dirt on the blade or a bright background patch
            # next to the band can pull by several degrees (simulator hard_mounted P4: 9.5 deg for an edge at 2.3 deg)
            ramp = self.side.sd_other > RAMP_TEXTURE_CONTRAST * self.side.contrast
            sigmas = OneSidedEdge.SIGMAS_PX
            for k in range(EDGE_FIT_PASSES):
                self.mask = side_mask(self.side, self.h, self.w, side_band_px)
                self.weight = (hann * self.mask).astype(np.float32)
                self.edge_model = OneSidedEdge(raw, self.side, self.weight, sigmas, ramp)
                self.side = replace(self.side, offset_px=self.edge_model.offset_px)
                sigmas = (self.edge_model.sigma_px,)  # the blur does not depend on the mask's position
                if k < EDGE_FIT_PASSES - 1:
                    self.side = self.edge_model.turned(self.side, raw)
            # a far side too uniform for the slope in the first frame may still be a background moving behind the
            # edge, whose texture reaches the band later: watched until then (:meth:`_watch_far_side`)
            self._far_weight = (hann * (1.0 - self.mask)).astype(np.float32)
            self._far_wsum = float(self._far_weight.sum())
            self._far_watch = not ramp and self._far_wsum > 0  # the mask may cover the whole template
            if self._far_wsum > 0:
                self._far_ref, _ = _normalised(raw, self._far_weight, self._far_wsum)
                self._rigid = _plain_edge(img, x, y, self.w, self.h, self.side.normal, edge_along_taper)
            if clutter_memory:
                self.clutter = ClutterMemory(img, x, y, self.side.normal, self.edge_model.offset_px,
                                             self.edge_model.sigma_px, self.w, self.h)
        else:
            self.weight = hann
        hess = self._set_weight(raw, self.weight)
        evals, evecs = np.linalg.eigh(hess[:2, :2])  # translation block, ascending
        self.eigenvalues = evals
        self.edge_normal: np.ndarray | None = None
        # the solves map w Jᵀ(Ĩ − T̃) (translation, scale, rotation) onto (Δtx, Δty) and (Δtx, Δty, Δs)
        self._solve_t = np.zeros((2, 4))
        self._solve_ts = np.zeros((3, 4))
        if self.textured and self.side is not None:
            # the background in the band beyond the edge tilts the Hessian: the searched line is the edge
            n = self.side.normal
            self.edge_normal = n
            self._solve_t[:, :2] = np.outer(n, n) / float(n @ hess[:2, :2] @ n)
        elif self.textured and evals[0] < edge_ratio * evals[1]:
            self.weight = edge_window(self.h, self.w, evecs[:, 1], edge_along_taper)  # its axes only
            n = edge_normal(img, x, y, self.w, self.h, self.weight)
            self.edge_normal = n if float(n @ evecs[:, 1]) >= 0 else -n
            hess = self._set_weight(raw, self.weight)
            self._solve_t[:, :2] = np.outer(n, n) / float(n @ hess[:2, :2] @ n)
        elif self.textured:
            # a blade's 2-D point (one_sided: a tip over clutter) only translates and scales: with the rotation free
            # too, the clutter beside the blade pulled dev_illumination_clutter P1 1.1 px off (0.24 without)
            self._solve_t, self._solve_ts = _textured_solves(hess, rotation=not one_sided)
            if one_sided and blade_layer and max(self.w, self.h) <= LAYER_MAX_SIZE_PX:
                layer = BladeLayer(raw, hann, edge_ratio)
                self._layers = [self._weighted(weight) for weight in layer.weights]
                self.layer = layer if self._layers else None

    def _set_weight(self, raw: np.ndarray, weight: np.ndarray) -> np.ndarray:
        """The normalised template, the Gauss–Newton terms under ``weight``; returns the (4, 4) Hessian."""
        self._wsum = float(weight.sum())
        self.template, self._sd = _normalised(raw, weight, self._wsum)
        self.textured = self._sd > 1e-6
        # centred differences: measured to converge in fewer iterations than the interpolant's exact
        # derivative on real (compressed) frames, whose high frequencies make it a poorer linearisation
        tx, ty = gradient(self.template)
        gy, gx = np.mgrid[0:self.h, 0:self.w]
        gx = gx - (self.w - 1) / 2.0
        gy = gy - (self.h - 1) / 2.0
        # Jacobian of x ↦ t + (1 + ds) R(dθ) x at the identity: [∂T/∂x, ∂T/∂y, x·∇T, x⊥·∇T] (x⊥ = (−y, x))
        jac = np.stack([tx.ravel(), ty.ravel(), (gx * tx + gy * ty).ravel(), (gx * ty - gy * tx).ravel()],
                       axis=1).astype(np.float64)
        jac = self._normalised_jacobian(jac, weight.ravel().astype(np.float64), self.template.ravel())
        wj = jac * weight.reshape(-1, 1)
        self._wjt = wj.T  # (4, n): w Jᵀ
        # with Ĩ = (I − μ)/σ, w Jᵀ(Ĩ − T̃) = (w Jᵀ I − μ w Jᵀ1)/σ − w Jᵀ T̃ and the NCC likewise: sums over the raw
        # patch, no normalised patch is formed (small arrays: each numpy call's overhead is the cost)
        self._w_flat = weight.ravel().astype(np.float64)
        self._wjt_sum = self._wjt.sum(axis=1)
        self._wjt_template = self._wjt @ self.template.ravel().astype(np.float64)
        self._wt = self._w_flat * self.template.ravel()
        self._wt_sum = float(self._wt.sum())
        self._noise_gain = float(np.sum(np.square(weight))) / self._wsum  # Σw²/Σw (position_sd_px)
        return jac.T @ wj

    def _normalised_jacobian(self, jac: np.ndarray, w: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The Jacobian of the normalised template: ``J − 1 ⟨J⟩_w − T̃ ⟨T̃ J⟩_w``.

        The residual compares normalised patches, ``Ĩ − T̃`` with ``Ĩ = (I − μ)/σ``, so
        a change of the warp moves it only within the complement of the constant
        and of ``T̃`` itself (the weighted mean and variance are divided out): to
        first order ``∂Ĩ/∂p = J − 1 ⟨J⟩ − T̃ ⟨T̃ J⟩`` with ``⟨a⟩ = Σ w a / Σ w`` and
        ``⟨T̃²⟩ = 1`` (Evangelidis & Psarakis, "Parametric image alignment using
        enhanced correlation coefficient maximization", PAMI 2008, make the same
        projection). Most of ``x·∇T`` lies along ``T̃`` (a zoom changes the
        contrast within the window, ``Σ w T (x·∇T) = −½ Σ T² ∇·(w x)``): with the
        unprojected column the Hessian overstates the scale's curvature and the
        joint update converges only linearly.
        """
        if self._sd <= 0:
            return jac
        mean_j = (w @ jac) / self._wsum
        corr_j = ((w * t) @ jac) / self._wsum
        return jac - mean_j - np.outer(t, corr_j)

    def position_sd_px(self, ncc: float, scale: float = 1.0) -> float:
        """Standard deviation of a refined position (image px; per axis for a 2-D point, across the edge for an
        edge) from the fit's residual: for normalised patches the weighted mean square residual is
        ``σ² = 2 (1 − NCC)``, and weighted least squares gives ``cov ≈ σ² (Σw²/Σw) H⁻¹`` (``JᵀW²J ≈ (Σw²/Σw)
        JᵀWJ``). Clutter or a change of appearance counts as noise too: it measures how far the point's number
        can be trusted, not the sensor alone. NaN for a point without a translation solve or a failed fit."""
        trace = float(np.trace(self._solve_t[:, :2]))
        if not (trace > 0 and -1.0 <= ncc <= 1.0):
            return math.nan
        axes = 1.0 if self.edge_normal is not None else 2.0
        return scale * math.sqrt(2.0 * (1.0 - ncc) * self._noise_gain * trace / axes)

    def ncc(self, img: np.ndarray, x: float, y: float, scale: float = 1.0) -> float:
        if self.edge_model is not None:
            return self.edge_model.fit(sample_patch(img, x, y, self.w, self.h, scale))[1]
        patch, _ = _normalised(sample_patch(img, x, y, self.w, self.h, scale), self.weight, self._wsum)
        return float(np.sum(self.weight * patch * self.template)) / self._wsum

    def refine(self, img: np.ndarray, x: float, y: float, scale: float = 1.0, estimate_scale: bool = True,
               max_iter: int = 20, tol_px: float = 1e-4, max_shift_px: float | None = None) -> Refinement:
        """Inverse-compositional Gauss–Newton from ``(x, y)``, ``scale`` (see the class docstring).

        With ``estimate_scale`` (ignored for edges) the warp is ``x ↦ p + s x`` with
        ``s`` refined too; the IC update is ``s ← s / (1 + Δs)``, ``p ← p − s Δt / (1 + Δs)``.
        Stops when the update is below ``tol_px`` (at the template border for the scale);
        gives up (converged False, ncc -1) when it moves more than ``max_shift_px``
        (default half the template) from the start or the scale leaves [0.5, 2] of the start.
        """
        limit = 0.5 * min(self.w, self.h) if max_shift_px is None else max_shift_px
        if self.edge_model is not None:
            # the model runs in every frame, so that its state (clutter memory, background slope) is as without
            # the rigid measurement once that ends
            one_sided = self._refine_one_sided(img, x, y, scale, max_iter, tol_px, limit)
            rigid = self._refine_rigid(img, x, y, scale, max_iter, tol_px, limit) if self._rigid is not None else None
            if rigid is not None and not self._rigid_agrees(one_sided, rigid):
                rigid = None
            # the clutter memory learns where the model put the point (remember)
            self._model_offset = (one_sided.x - rigid.x, one_sided.y - rigid.y) if rigid is not None else (0.0, 0.0)
            return rigid or one_sided
        px, py, s = float(x), float(y), float(scale)
        use_scale = estimate_scale and self.edge_normal is None
        half = 0.5 * max(self.w, self.h)
        converged = False
        it = 0
        for it in range(1, max_iter + 1):
            patch = sample_patch(img, px, py, self.w, self.h, s, np.float64).ravel()
            mean, sd = self._moments(patch)
            b = (self._wjt @ patch - mean * self._wjt_sum) / sd - self._wjt_template  # w Jᵀ (Ĩ − T̃)
            if use_scale:
                dtx, dty, ds = self._solve_ts @ b
            else:
                (dtx, dty), ds = self._solve_t @ b, 0.0
            px -= s * dtx / (1 + ds)
            py -= s * dty / (1 + ds)
            s /= 1 + ds
            if abs(px - x) > limit or abs(py - y) > limit or not 0.5 * scale < s < 2 * scale:
                return Refinement(px, py, s, -1.0, it, False)
            if max(abs(dtx), abs(dty), abs(ds) * half) < tol_px:
                converged = True
                break
        if not converged:  # else the last patch is < tol_px from the result: its NCC is the result's
            patch = sample_patch(img, px, py, self.w, self.h, s, np.float64).ravel()
            mean, sd = self._moments(patch)
        ncc = float(self._wt @ patch - mean * self._wt_sum) / (sd * self._wsum)
        return Refinement(px, py, s, ncc, it, converged, mean, sd)

    def _moments(self, patch: np.ndarray) -> tuple[float, float]:
        """Weighted mean and sd (1 for a flat patch, whose normalised form is 0) of a raveled float64 patch."""
        wp = self._w_flat * patch
        mean = float(wp.sum()) / self._wsum
        var = float(wp @ patch) / self._wsum - mean * mean
        return mean, (math.sqrt(var) if var > 0 else 1.0)

    def _refine_rigid(self, img: np.ndarray, x: float, y: float, scale: float, max_iter: int, tol_px: float,
                      limit: float) -> Refinement | None:
        """A one-sided edge whose far side still moves with it (the blade's interior beside a plain sky, not a
        background sliding behind it): plain edge LK over the whole template, which is rigid then and measures with
        less noise than the model's per-strip fit; validity and level are the model's at the result. None once the
        far side no longer matches the first frame's (NCC below :data:`RIGID_FAR_NCC`) or the LK does not converge:
        from then on the model measures, for good (switching back and forth would mix their biases)."""
        r = self._rigid.refine(img, x, y, scale, False, max_iter, tol_px, limit)
        patch = sample_patch(img, r.x, r.y, self.w, self.h, scale) if r.converged else None
        if patch is None or self._far_ncc(patch) < RIGID_FAR_NCC:
            self._rigid = None
            return None
        n = self.edge_model.normal
        d = n[0] * (r.x - x) + n[1] * (r.y - y)  # across the edge; along it the start (the prediction) stays
        quality, level = self.edge_model.quality_and_level(patch)
        return Refinement(x + d * n[0], y + d * n[1], scale, quality, r.iterations, True, level)

    def _rigid_agrees(self, model: Refinement, rigid: Refinement) -> bool:
        """Whether the rigid measurement may stand for the model's in this frame (:meth:`_refine_rigid`).

        LK over the whole template aligns whatever dominates it: where that is a background sliding behind the
        edge, it follows the background (and its far side matches, aligned) while the model stays on the edge.
        So the two must agree: over the first
        :data:`RIGID_PROBATION_FRAMES` the model measures and their mean difference across the edge must stay
        within :data:`RIGID_AGREE_PX`; after that the rigid measurement stands while the exponential mean of the
        difference (rate :data:`RIGID_AGREE_RATE`) stays within twice that. A failed check ends it for good."""
        n = self.edge_model.normal
        d = n[0] * (model.x - rigid.x) + n[1] * (model.y - rigid.y)
        self._rigid_frames += 1
        if self._rigid_frames <= RIGID_PROBATION_FRAMES:
            self._rigid_gap_px += (d - self._rigid_gap_px) / self._rigid_frames  # the mean so far
            ok = self._rigid_frames < RIGID_PROBATION_FRAMES or abs(self._rigid_gap_px) <= RIGID_AGREE_PX
            agrees = False  # the model measures during probation
        else:
            self._rigid_gap_px += RIGID_AGREE_RATE * (d - self._rigid_gap_px)
            agrees = ok = abs(self._rigid_gap_px) <= 2.0 * RIGID_AGREE_PX
        if not ok:
            self._rigid = None
        return agrees

    def _far_ncc(self, patch: np.ndarray) -> float:
        """A one-sided edge: NCC of ``patch``'s far side (beyond the band) with the first frame's."""
        far, _ = _normalised(patch.astype(np.float64), self._far_weight, self._far_wsum)
        return float(np.sum(self._far_weight * far * self._far_ref)) / self._far_wsum

    def _refine_one_sided(self, img: np.ndarray, x: float, y: float, scale: float, max_iter: int, tol_px: float,
                          limit: float) -> Refinement:
        """Over the remembered clutter where it reaches under the edge (:class:`ClutterMemory`), else Gauss–Newton
        on the :class:`OneSidedEdge` model along the normal (steps clipped to the blur σ)."""
        model = self.edge_model
        n = model.normal
        memory = self.clutter
        measures = memory is not None and memory.reference_px is not None
        fix = memory.locate(img, x, y, scale) if measures else None
        e = memory.edge_shift(img, x, y, scale, fix) if fix is not None else None
        if e is not None and abs(scale * e) <= limit:
            # the model's per-strip background is what biases it; over the remembered one the shift is measured
            # from the start in one go. Validity and steadiness stay those of the model's fit at the result.
            self._clutter_fix = fix
            px, py = x + scale * e * n[0], y + scale * e * n[1]
            patch = sample_patch(img, px, py, self.w, self.h, scale)
            if memory.first_shift_px is None:  # a provisional reference: the model's position still refines it
                mx, my, _, _, model_patch, _, _ = self._edge_model_steps(img, px, py, scale, max_iter, tol_px, limit)
                if model_patch is not None:  # None: the model's steps left the limit
                    memory.observe(img, mx, my, scale, fix)
            quality, level = model.quality_and_level(patch)
            return Refinement(px, py, scale, quality, 1, True, level)
        self._clutter_fix = None
        px, py, it, converged, patch, quality, level = self._edge_model_steps(img, x, y, scale, max_iter, tol_px, limit)
        if patch is None:
            return Refinement(px, py, scale, -1.0, it, False)
        if converged and self._far_watch and self._watch_far_side(patch):
            return self._refine_one_sided(img, px, py, scale, max_iter, tol_px, limit)
        if memory is not None:  # for the memory to learn from (the model's clipped steps may not converge)
            self._clutter_fix = memory.locate(img, px, py, scale)
            if self._clutter_fix is not None:
                memory.observe(img, px, py, scale, self._clutter_fix)
        return Refinement(px, py, scale, quality, it, converged, level)

    def _edge_model_steps(self, img: np.ndarray, x: float, y: float, scale: float, max_iter: int, tol_px: float,
                          limit: float) -> tuple[float, float, int, bool, np.ndarray | None, float, float]:
        """Gauss–Newton on the :class:`OneSidedEdge` model along the normal from ``x, y`` (steps clipped to the
        blur σ): x, y, iterations, converged, the patch there, its fit quality and blade level; patch None (quality
        -1, level NaN) where a step left ``limit``."""
        model = self.edge_model
        n = model.normal
        px, py = float(x), float(y)
        converged = False
        it = 0
        for it in range(1, max_iter + 1):
            patch = sample_patch(img, px, py, self.w, self.h, scale)
            e = model.shift(patch)
            step = scale * float(np.clip(e, -model.sigma_px, model.sigma_px))
            px += step * n[0]
            py += step * n[1]
            if abs(px - x) > limit or abs(py - y) > limit:
                return px, py, it, False, None, -1.0, math.nan
            if abs(step) < tol_px:
                converged = True
                break
        if not converged:  # else the last patch is < tol_px from the result: its quality (and far side) is the result's
            patch = sample_patch(img, px, py, self.w, self.h, scale)
        return px, py, it, converged, patch, *model.quality_and_level(patch)

    def remember(self, img: np.ndarray, x: float, y: float, scale: float = 1.0) -> None:
        """Learn from ``img`` with the point at its final ``x, y``: a one-sided edge's clutter, where the last
        :meth:`refine` located it (:meth:`ClutterMemory.learn`); a blade 2-D point's candidate blade regions, each
        fitted from there (:class:`BladeLayer`), until one is chosen or none."""
        if self.clutter is not None:
            self.clutter.learn(img, x + self._model_offset[0], y + self._model_offset[1], scale, self._clutter_fix)
        if self.layer is not None and self.layer.due():
            whole = sample_patch(img, x, y, self.w, self.h, scale, np.float64)
            if self.layer.fitting:
                fits = [ref.refine(img, x, y, scale, False, 8, 1e-3) for ref in self._layers]
                done, best = self.layer.observe(
                    whole, [sample_patch(img, r.x, r.y, self.w, self.h, scale, np.float64) for r in fits],
                    np.array([(r.x - x, r.y - y) for r in fits]).reshape(-1, 2))
            else:
                done, best = self.layer.observe(whole)
            if best is not None:
                chosen = self._layers[best]
                self.weight, self._solve_t, self._solve_ts = chosen.weight, chosen._solve_t, chosen._solve_ts
                self._set_weight(self.raw, self.weight)
            if done:
                self.layer, self._layers = None, []

    def _weighted(self, weight: np.ndarray) -> ReferenceTemplate:
        """A copy of this 2-D template under ``weight`` (translation and scale; a blade region, :class:`BladeLayer`)."""
        ref = copy.copy(self)
        ref.weight = weight
        ref._solve_t, ref._solve_ts = _textured_solves(ref._set_weight(self.raw, weight), rotation=False)
        ref.layer, ref._layers = None, []
        return ref

    def _watch_far_side(self, patch: np.ndarray) -> bool:
        """Switch the edge model to the background slope (``ramp``) once the far side has moved; True if it did.

        The slope removes the bias ``~ b′σ²/(B − b)`` of background texture in the band beyond the edge but costs
        information, so the first frame enables it only for a textured far side (:data:`RAMP_TEXTURE_CONTRAST`).
        Over parallax the background slides behind the edge (complex_background: ±50 px in 12 s) and a far side
        uniform in the first frame turns textured later; a far side that moves with the edge (the blade's own
        interior beside a uniform sky) keeps matching the first frame. Hence: the slope from the first converged
        fit whose far side (the Hann-weighted rest beyond the band) is textured (sd above
        :data:`RAMP_TEXTURE_CONTRAST` times the step) and no longer matches the first frame's (NCC below
        :data:`FAR_SIDE_MOVED_NCC`). The switch happens once; the new model's shift is again relative to its own
        first-frame fit, so the position does not jump by the change of offset.
        """
        sd = _normalised(patch.astype(np.float64), self._far_weight, self._far_wsum)[1]
        if sd <= RAMP_TEXTURE_CONTRAST * self.edge_model.step(patch) or self._far_ncc(patch) >= FAR_SIDE_MOVED_NCC:
            return False
        self._far_watch = False
        sigma = self.edge_model.sigma_px
        self.edge_model = OneSidedEdge(self.raw, self.side, self.weight, (sigma,), ramp=True)
        return True

    def match(self, img: np.ndarray, x: float, y: float, radius_px: int) -> tuple[float, float, float]:
        """Re-detection: best NCC position of the raw reference within ``radius_px`` of (x, y).

        Returns (x, y, ncc) with a parabolic sub-pixel peak; ncc = -1 if the area is off the image.
        """
        hw, hh = self.w // 2, self.h // 2
        x0, y0 = int(round(x)) - radius_px - hw, int(round(y)) - radius_px - hh
        x1, y1 = x0 + 2 * radius_px + self.w, y0 + 2 * radius_px + self.h
        area = crop_replicate(img, x0, y0, x1, y1).astype(np.float32)
        if area.std() == 0:
            return x, y, -1.0
        score = cv2.matchTemplate(area, self.raw, cv2.TM_CCOEFF_NORMED, mask=self.mask)
        score = np.nan_to_num(score, nan=-1.0, posinf=-1.0, neginf=-1.0)  # masked scores of flat windows: NaN, inf
        iy, ix = np.unravel_index(int(np.argmax(score)), score.shape)
        dy, dx = parabolic_peak(score, iy, ix)
        # template top-left at (ix, iy) in the area -> centre at area origin + index + (size-1)/2
        return x0 + ix + dx + (self.w - 1) / 2.0, y0 + iy + dy + (self.h - 1) / 2.0, float(score[iy, ix])


def _plain_edge(img: np.ndarray, x: float, y: float, w: int, h: int, normal: np.ndarray,
                taper: float) -> ReferenceTemplate:
    """The whole template at ``(x, y)`` as a plain edge along the unit ``normal`` (its window :func:`edge_window`)."""
    ref = ReferenceTemplate(img, x, y, w, h)
    if ref.edge_normal is None and ref.textured:
        return ref  # textured along the edge too (a marker on the blade): 2-D LK, its across-edge part is used
    ref.weight = edge_window(h, w, normal, taper)
    hess = ref._set_weight(ref.raw, ref.weight)
    ref.edge_normal = normal
    ref._solve_t = np.zeros((2, 4))
    ref._solve_t[:, :2] = np.outer(normal, normal) / float(normal @ hess[:2, :2] @ normal)
    return ref


# share of a textured template's rotation curvature left once translation and scale are accounted for, below which
# the rotation is not estimated (a symmetric pattern: a dot, a cross)
ROTATION_MIN_INFORMATION = 0.1


def _textured_solves(hess: np.ndarray, rotation: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The (2, 4) translation and (3, 4) translation–scale solves of a 2-D template from its (4, 4) Hessian.

    The rotation is estimated alongside but not applied (the separable sampling cannot rotate): a camera roll
    turns the texture about the template centre, and a translation-only fit reads that as a shift of the
    texture's centroid (dev_hardmount_ambient F1/F2, a hatch corner and a plate in 64 px templates: 0.13 px at
    0.7°). With the rotation in the linear model its first-order effect on the residual is explained by it,
    not by a translation; the rest is second order (θ² |x| / 2: 0.003 px at 0.7° and 32 px).
    """
    rot_info = hess[3, 3] - hess[3, :3] @ np.linalg.solve(hess[:3, :3], hess[:3, 3])
    use = [0, 1, 2, 3] if rotation and rot_info >= ROTATION_MIN_INFORMATION * hess[3, 3] else [0, 1, 2]
    solve_t, solve_ts = np.zeros((2, 4)), np.zeros((3, 4))
    tr = [i for i in use if i != 2]
    solve_t[:, tr] = np.linalg.inv(hess[np.ix_(tr, tr)])[:2]
    solve_ts[:, use] = np.linalg.inv(hess[np.ix_(use, use)])[:3]
    return solve_t, solve_ts


def parabolic_peak(score: np.ndarray, iy: int, ix: int) -> tuple[float, float]:
    """Three-point parabola vertex offsets around an interior maximum (0 at the borders)."""
    def vertex(a: float, b: float, c: float) -> float:
        den = a - 2 * b + c
        return 0.5 * (a - c) / den if den < 0 else 0.0
    dy = vertex(score[iy - 1, ix], score[iy, ix], score[iy + 1, ix]) if 0 < iy < score.shape[0] - 1 else 0.0
    dx = vertex(score[iy, ix - 1], score[iy, ix], score[iy, ix + 1]) if 0 < ix < score.shape[1] - 1 else 0.0
    return dy, dx

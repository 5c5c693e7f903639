"""Target-free multi-point tracker: DSST for robustness, first-frame LK for metrology.

Per frame and point (:class:`MultiPointTracker`, positions in px): DSST translation and
scale (Danelljan et al. BMVC 2014, :mod:`~bladevib_ros.core.dsst`), then
inverse-compositional Gauss–Newton against the point's first-frame template
(:class:`~bladevib_ros.core.subpixel.ReferenceTemplate`), so the position never drifts
with the online model; validity and confidence (:mod:`~bladevib_ros.core.confidence`);
lost points re-acquired (:mod:`~bladevib_ros.core.reacquire`). Edge points are measured
across the edge only, their along-edge coordinate predicted from the fixed points'
similarity; one-sided blade edges over clutter by :mod:`~bladevib_ros.core.clutter`.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from bladevib_ros.core.confidence import VALID, learning_weight, peak_confidence, ramp
from bladevib_ros.core.dsst import DSSTBank
from bladevib_ros.core.interpolation import reusing_coefficients
from bladevib_ros.core.reacquire import Search, searched_this_frame
from bladevib_ros.core.similarity import fit_similarity
from bladevib_ros.core.subpixel import ReferenceTemplate
from bladevib_ros.core.tracker_params import SETTINGS, TrackerParams, tracker_params
from bladevib_ros.core.types import PointsConfig, TrackFrame
from bladevib_ros.errors import InputError

__all__ = ["SETTINGS", "FrameError", "MultiPointTracker", "TrackerParams", "tracker_params", "to_float_image"]


NOISE_RATE = 0.05  # of the running mean square behind MultiPointTracker.displacement_sd_px


class FrameError(InputError):
    """An image the tracker cannot use (wrong shape or size)."""


def to_float_image(img: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Grey image as float32 in [0, 1] (uint8 / 255, uint16 / 65535, float as is).

    ``out``: a float32 array of the image's shape to write into (one pass, no allocation: a fresh 720p
    float frame costs its page faults every frame); a new array if None or of another shape.
    """
    a = np.asarray(img)
    if a.ndim != 2:
        raise FrameError(f"tracker needs a single-channel image, got shape {a.shape}")
    if out is None or out.shape != a.shape:
        out = np.empty(a.shape, np.float32)
    if a.dtype == np.uint8:
        return np.multiply(a, np.float32(1 / 255), out=out)
    if a.dtype == np.uint16:
        return np.multiply(a, np.float32(1 / 65535), out=out)
    out[...] = a
    return out


class PointFit(NamedTuple):
    """One point's refinement in one frame (:meth:`MultiPointTracker._refine`)."""

    ok: bool  # valid
    x: float
    y: float
    scale: float
    ncc: float
    converged: bool = True  # LK met its tolerance within lk_max_iter
    level: float = math.nan  # the image under the template (Refinement.level, .contrast; NaN without LK)
    contrast: float = math.nan


class MultiPointTracker:
    """Tracks every point of a :class:`PointsConfig` through a sequence of grey images.

    Per frame and point (points of equal size share a :class:`DSSTBank`, so the grey
    conversion happens once per frame and features/FFTs run batched):

    1. DSST translation response around the last position, continuous peak
       (:func:`~bladevib_ros.core.dsst.newton_peak`), confidence PSR/APCE;
    2. DSST scale estimate at the new position (33 scales);
    3. inverse-compositional Gauss–Newton against the point's first-frame reference template;
    4. validity and confidence: a point is valid where the reference matches after LK
       (NCC ``>= ncc_valid``); a 2-D point whose reference does not match (a non-rigid,
       turning or re-lit object) is valid at the DSST's position while the DSST peak is
       confident (PSR absolute and relative to the point's running mean). The confidence in
       0..1 is below 0.5 exactly when the point is not valid; an invalid point is *lost*: its
       model is frozen, and it is searched for by NCC template matching of the reference
       around its last position and, for a 2-D point, by its frozen filter over a growing
       area. A one-sided blade edge that is not lost is left to its edge model when its PSR
       is low (its DSST learns the clutter beyond the edge too);
    5. the DSST model learns from valid frames with ``PSR >= psr_update`` and
       (reference-valid points) ``NCC >= ncc_update``, at η = 0.025 times a weight that
       follows the confidence (0 at 0.5, 1 from 0.75).

    A blade 2-D point takes the fixed points' scale (the range scales the whole plane).
    Points larger than ``working_area_px2`` run the DSST on a resampled window of that area.

    Steps 1, 2 and 5 only keep LK's start within its reach and notice losses; the
    measurement is step 3's. So, while every point is valid and steady, they run every
    ``translation_interval_frames``-th frame only, and the frames between go straight to
    step 3 from the constant-velocity extrapolation ``2 p_k − p_{k−1}``; such a frame is kept
    only if every point is valid and looks as in the last filtered frame (:meth:`_is_steady`),
    else it runs the filter like any other (an occluder, a flash, a jump).

    Edge points (aperture problem): the reference Hessian of an edge template has one small
    eigenvalue; the LK update is restricted to the edge normal ``n`` (:attr:`edge_normal`, NaN
    rows for well-textured points) and its scale is the textured points' median. A ``blade``
    point whose template holds a straight edge with one uniform side (``blade_edge_side``) is
    an edge measured on the blade side only
    (:class:`~bladevib_ros.core.edge_side.OneSidedEdge`); its refinement starts at the
    constant-velocity extrapolation of its deflection ``δ`` (the DSST, which learns the
    clutter too, is often beyond that model's capture range), from the DSST only if that
    fails, valid from a model correlation ``side_quality_valid``. Where the clutter under the
    edge has been seen in the open, the shift is measured over it
    (:class:`~bladevib_ros.core.clutter.ClutterMemory`, ``clutter_memory``).

    The along-edge coordinate is *predicted* from the points well-conditioned in 2-D, refined
    first in every frame: the similarity ``S`` (:func:`~bladevib_ros.core.similarity.fit_similarity`)
    that maps their first-frame positions onto their current ones is applied to the edge
    point's first-frame position ``p⁰``::

        p̂ = S(p⁰),   p_start = p̂ + n nᵀ(c − p̂),

    with ``c`` the DSST candidate; the constrained LK moves ``p_start`` along ``n`` only, so
    ``p = p̂ + n δ``: along the edge the rigid image motion of the scene, across it the
    measured position. Without a valid well-conditioned point, LK runs from ``c`` and the
    result is projected onto the normal through ``p⁰`` (holding the first-frame along-edge
    coordinate leaks drift into ``δ`` on a tilted or tapered edge). A position more than
    ``redetect_gate_factor`` template sizes across the edge from the last valid ``δ`` is
    rejected, in tracking and in re-detection (which searches around ``p̂ + n δ_last``); both
    also need the first-frame template to match (NCC ``>= ncc_redetect`` for the search,
    ``>= ncc_valid`` after LK).
    """

    def __init__(self, points: PointsConfig, params: TrackerParams | None = None):
        self.params = params or TrackerParams()
        self.reset_points(points)

    # ---- public API ----
    def reset_points(self, points: PointsConfig) -> None:
        """Replace the point set; the next :meth:`update` initialises at its positions."""
        self.points = points
        n = len(points.points)
        self.pos = np.array([[p.x, p.y] for p in points.points], float).reshape(n, 2)
        self.scale = np.ones(n)
        self.valid = np.ones(n, bool)
        self.lost = np.zeros(n, bool)
        self.confidence = np.zeros(n)  # 0..1, valid from 0.5 (core.confidence)
        self.psr = np.zeros(n)  # the DSST peak of the last frame that ran the filter ...
        self.apce = np.zeros(n)
        self._peak_conf = np.ones(n)  # ... its confidence,
        self._psr_mean = np.full(n, np.nan)  # ... and its running mean over the valid frames
        self._work = np.ones(n)  # DSST working-resolution factor: image px per bank px (working_area_px2)
        self._searches: dict[int, Search] = {}  # the lost 2-D points' searches (core.reacquire)
        self._search_turn = 0  # frames with a search so far: which lost points take this one (core.reacquire)
        self._found = np.zeros(n, bool)  # the search found it this frame, away from its last position
        self._fallback = np.zeros(n, bool)  # valid at the DSST's position this frame (its reference did not match)
        # per point, the running RMS of the position's standard deviation in its reference-valid frames (px; across
        # the edge for an edge point): its displacement noise (ReferenceTemplate.position_sd_px)
        self.displacement_sd_px = np.full(n, np.nan)
        self.ncc = np.zeros(n)
        self.edge_normal = np.full((n, 2), np.nan)
        self._deflection = np.zeros(n)  # edge points: n·(p − S(p⁰)) at the last valid prediction
        self._deflection_before = np.full(n, np.nan)  # ... and in the frame before it, if that was valid too
        self._deflection_frame = np.full(n, -1)  # frame of _deflection
        self._pos_before = self.pos.copy()  # position and validity in the frame before the last one
        self._valid_before = np.zeros(n, bool)
        self._steady = np.full((n, 3), np.nan)  # (ncc, level, contrast) in the last frame that ran the filter
        self._level = np.full(n, np.nan)  # the image's level under the template where the point was last valid
        self._steady_ok = False  # ... where every point was valid and learnt
        self.shape: tuple[int, int] | None = None
        self._float_frame: np.ndarray | None = None  # the float image of every frame after the first (update)
        self.frames = 0
        self._banks: list[tuple[DSSTBank, np.ndarray]] = []
        self._refs: list[ReferenceTemplate] = []
        self._scale_limits: list[tuple[float, float]] = []

    def update(self, img: np.ndarray, stamp_ns: int) -> TrackFrame:
        """Track one image (grey; first call initialises). Raises :class:`FrameError` on a size change."""
        # the first frame's float image is the references' (they keep views of it); later ones share one buffer,
        # of which nothing is kept beyond the frame
        f = to_float_image(img, None if self.shape is None else self._float_frame)
        if self.shape is not None and f.shape != self.shape:
            raise FrameError(f"image size changed from {self.shape[1]}x{self.shape[0]} to {f.shape[1]}x{f.shape[0]}")
        with reusing_coefficients(f):  # a point's refinement and checks sample the same crops again and again
            if self.shape is None:
                self._initialise(f)
            else:
                self._track(f)
        self.frames += 1
        return TrackFrame(int(stamp_ns), self.pos[:, 0].copy(), self.pos[:, 1].copy(), self.scale.copy(),
                          self.confidence.copy(), self.valid.copy(), self.edge_normal.copy())

    # ---- internals ----
    def _initialise(self, f: np.ndarray) -> None:
        self.shape = f.shape
        self._float_frame = np.empty(f.shape, np.float32)
        self._refs = [self._reference(f, p) for p in self.points.points]
        for i, ref in enumerate(self._refs):
            if ref.edge_normal is not None:
                self.edge_normal[i] = ref.edge_normal
        groups: dict[tuple[int, int], list[int]] = {}
        for i, p in enumerate(self.points.points):
            groups.setdefault((p.width_px, p.height_px), []).append(i)
        self._banks = []
        self._scale_limits = [(1.0, 1.0)] * len(self.points.points)
        for (w, h), idx in groups.items():
            textured = np.array([self._refs[i].edge_normal is None for i in idx])
            work = max(1.0, math.sqrt(w * h / self.params.working_area_px2))
            bank = DSSTBank(max(4, round(w / work)), max(4, round(h / work)), len(idx), self.params.dsst,
                            scale_mask=textured)
            idx = np.array(idx)
            self._work[idx] = work
            bank.train(f, self.pos[idx], self._bank_scale(idx), first=True)
            self._banks.append((bank, idx))
            for i in idx:
                self._scale_limits[i] = bank.scale_limits(f.shape[1] / work, f.shape[0] / work)
        # the first frame's own response gives the confidence scale of each point
        for bank, idx in self._banks:
            det = bank.detect(f, self.pos[idx], self._bank_scale(idx))
            self.psr[idx] = det.psr
            self.apce[idx] = det.apce
        self.ncc[:] = 1.0
        self.confidence[:] = 1.0

    def _bank_scale(self, idx: np.ndarray, scale: np.ndarray | None = None) -> np.ndarray:
        """The scales the DSST banks sample points ``idx`` at: their scale times the working-resolution factor."""
        return (self.scale if scale is None else scale)[idx] * self._work[idx]

    def _reference(self, f: np.ndarray, p) -> ReferenceTemplate:
        """Point ``p``'s first-frame template: ``size``, or for a blade point on an edge ``edge_length_factor``
        times longer along the edge (if it is still the same kind of edge there, within 3 deg)."""
        prm = self.params
        one_sided = prm.blade_edge_side and not p.is_fixed

        def make(w: int, h: int) -> ReferenceTemplate:
            return ReferenceTemplate(f, p.x, p.y, w, h, prm.edge_ratio, one_sided=one_sided,
                                     side_band_px=prm.side_band_px, clutter_memory=prm.clutter_memory)

        ref = make(p.width_px, p.height_px)
        if ref.edge_normal is None or p.is_fixed or prm.edge_length_factor <= 1.0:
            return ref
        n = ref.edge_normal
        vertical = abs(n[0]) >= abs(n[1])  # the edge runs along y
        w = p.width_px if vertical else int(round(p.width_px * prm.edge_length_factor))
        h = int(round(p.height_px * prm.edge_length_factor)) if vertical else p.height_px
        longer = make(w, h)
        if (longer.edge_normal is None or (longer.edge_model is None) != (ref.edge_model is None)
                or abs(float(longer.edge_normal @ n)) < math.cos(math.radians(3.0))):
            return ref  # the edge ends or bends within the longer window: the point's own size
        return longer

    def _track(self, f: np.ndarray) -> None:
        before, valid_before = self.pos.copy(), self.valid.copy()
        self._found[:] = False
        self._fallback[:] = False
        if not (self._may_skip_filter() and self._track_without_filter(f)):
            self._track_with_filter(f)
        self._pos_before, self._valid_before = before, valid_before
        for i, ref in enumerate(self._refs):  # a one-sided edge learns the clutter at its final position
            if self.valid[i]:
                ref.remember(f, *self.pos[i], self.scale[i])

    def _may_skip_filter(self) -> bool:
        """Whether this frame may go without the DSST translation filter: between every
        ``translation_interval_frames``-th frame, with every point valid in the last two frames (a velocity)
        and valid and learnt in the last frame that ran the filter; never without LK (``refine``)."""
        interval = self.params.translation_interval_frames
        return (self.params.refine and interval > 1 and self.frames % interval != 0 and self._steady_ok
                and bool(self.valid.all() and self._valid_before.all()))

    def _track_without_filter(self, f: np.ndarray) -> bool:
        """Steps 3-4 alone, from the constant-velocity extrapolation ``2 p_k − p_{k−1}`` (the filter's PSR of its
        last frame stands for the confidence). True if every point is valid and its appearance steady
        (:meth:`_is_steady`); else nothing is changed and the frame runs the filter.

        The DSST's part is to keep the start within LK's reach and to notice occlusions; between frames the blade moves
        little beyond the extrapolation, well within that reach, and an
        occluder, a flash or a jump changes the NCC or the photometry, which sends the frame to the filter.
        """
        saved = [a.copy() for a in self._per_frame_state()]
        start = 2 * self.pos - self._pos_before
        for i, pred, edge_scale in self._refinement_order():
            ref = self._refs[i]
            if ref.edge_normal is not None and pred is None:
                return self._restore(saved)  # its along-edge coordinate would be the extrapolation's, not the DSST's
            lo, hi = self._scale_limits[i]
            s = float(np.clip(self.scale[i] if edge_scale is None else edge_scale, lo, hi))
            fit = self._refine(f, i, start[i], s, float(self.psr[i]), pred, edge_scale is None)
            # a start too far for LK (a jump) shows as a refinement that does not converge; a one-sided edge
            # starts at its extrapolated deflection with the filter too (and its clipped steps may not meet
            # the tolerance in clutter)
            converged = fit.converged or ref.edge_model is not None
            if not (fit.ok and converged and self._is_steady(i, fit)):
                return self._restore(saved)
            self.ncc[i] = fit.ncc
            self.confidence[i] = max(float(ramp(fit.ncc, self._ncc_valid(i), 1.0)), self._peak_conf[i])
            self._accept(i, fit, pred)
        return True

    def _refinement_order(self):
        """(i, pred, given_scale) for every point: the fixed 2-D points, the blade 2-D points, the edge points.
        The well-conditioned points' positions in this frame predict the edge points' along-edge ones. ``pred``:
        an edge point's ``S(p⁰)`` from them (None for the others, or without a valid one). ``given_scale``, for a
        point that does not measure its own scale (None for the others): an edge point gets the median scale of
        the valid 2-D points (an edge does not show its own scale, and the DSST's jumps bias it); a blade 2-D point
        the median of the valid fixed 2-D points' if there are any (the range scales the whole plane; a small
        blade template over clutter is poorly conditioned in scale and drifts away on its own). Lazy: each group's inputs are made once the groups before
        it have been refined in this frame."""
        two_d = [i for i, r in enumerate(self._refs) if r.edge_normal is None]
        fixed = [i for i in two_d if self.points.points[i].is_fixed]
        for i in fixed:
            yield i, None, None
        valid_fixed = [self.scale[i] for i in fixed if self.valid[i] and not self._fallback[i]]
        scene_scale = float(np.median(valid_fixed)) if valid_fixed else None
        for i in two_d:
            if i not in fixed:
                yield i, None, scene_scale
        pred = self._predict_edge_points()
        edge_scale = self._textured_scale()
        for i, ref in enumerate(self._refs):
            if ref.edge_normal is not None:
                yield i, None if pred is None else pred[i], edge_scale

    def _per_frame_state(self) -> tuple[np.ndarray, ...]:
        """The arrays a frame without the filter changes."""
        return (self.pos, self.scale, self.ncc, self.confidence, self.displacement_sd_px, self._deflection,
                self._deflection_before, self._deflection_frame, self._level)

    def _restore(self, saved: list[np.ndarray]) -> bool:
        """Undo a frame without the filter (``saved``: copies of :meth:`_per_frame_state`); False."""
        for a, b in zip(self._per_frame_state(), saved):
            a[:] = b
        return False

    def _is_steady(self, i: int, fit: PointFit) -> bool:
        """Point ``i`` (``fit``) looks as in the last filtered frame: NCC at most ``steady_ncc_drop`` lower, grey
        level and contrast within ``steady_photometry_change`` (relative)."""
        prm = self.params
        ncc0, level0, contrast0 = self._steady[i]
        tol = prm.steady_photometry_change
        return (fit.ncc >= ncc0 - prm.steady_ncc_drop and abs(fit.level - level0) <= tol * abs(level0)
                and not abs(fit.contrast - contrast0) > tol * contrast0)  # NaN contrast (one-sided edge): unchecked

    def _accept(self, i: int, fit: PointFit, pred: np.ndarray | None) -> None:
        """Point ``i`` is valid as ``fit`` has it; an edge point's deflection from ``pred`` is kept."""
        lo, hi = self._scale_limits[i]
        if not self._fallback[i]:
            sd = self._refs[i].position_sd_px(fit.ncc, fit.scale)
            old = self.displacement_sd_px[i]
            self.displacement_sd_px[i] = sd if not np.isfinite(old) else (
                math.sqrt(old * old + NOISE_RATE * (sd * sd - old * old)) if np.isfinite(sd) else old)
        self.pos[i] = (fit.x, fit.y)
        self.scale[i] = float(np.clip(fit.scale, lo, hi))
        self._level[i] = fit.level
        if pred is not None:
            consecutive = self._deflection_frame[i] == self.frames - 1
            self._deflection_before[i] = self._deflection[i] if consecutive else np.nan
            self._deflection[i] = self.edge_normal[i] @ (self.pos[i] - pred)
            self._deflection_frame[i] = self.frames

    def _track_with_filter(self, f: np.ndarray) -> None:
        prm = self.params
        steps = []
        cand, scale = np.empty_like(self.pos), self.scale.copy()  # per point: the DSST's position and scale
        for bank, idx in self._banks:
            det = bank.detect(f, self.pos[idx], self._bank_scale(idx))
            cand[idx] = self.pos[idx] + np.stack([det.dx_px, det.dy_px], axis=1)
            self.psr[idx], self.apce[idx] = det.psr, det.apce
            warm = self.frames > prm.psr_warmup_frames and np.isfinite(self._psr_mean[idx])
            mean = np.where(warm, self._psr_mean[idx], det.psr)
            self._peak_conf[idx] = peak_confidence(det.psr, mean, prm.psr_confident, prm.psr_relative_valid)
            scale_sample = None
            scale_now = prm.dsst.estimate_scale and self.frames % prm.scale_interval_frames == 0
            if scale_now:
                factor, spectra = bank.detect_scale(f, cand[idx], self._bank_scale(idx, scale))
                scale[idx] *= factor
                if spectra is not None:
                    scale_sample = (spectra, factor == 1.0)
            steps.append((det, scale_sample, scale_now))
        searched = [(bank, j, i) for bank, idx in self._banks for j, i in enumerate(idx)
                    if self.lost[i] and self._peak_conf[i] < VALID and self._refs[i].edge_normal is None]
        for k in searched_this_frame(self.params.search, len(searched), self._search_turn) if searched else ():
            self._search(f, *searched[k], cand, len(searched))
        self._search_turn += 1
        steady = np.full_like(self._steady, np.nan)
        fallback = self._fallback
        for i, pred, edge_scale in self._refinement_order():
            lo, hi = self._scale_limits[i]
            s = float(np.clip(scale[i] if edge_scale is None else edge_scale, lo, hi))
            fit = self._refine(f, i, cand[i], s, float(self.psr[i]), pred, edge_scale is None)
            self.ncc[i] = fit.ncc
            steady[i] = (fit.ncc, fit.level, fit.contrast)
            conf = max(float(ramp(fit.ncc, self._ncc_valid(i), 1.0)), self._peak_conf[i])
            if not fit.ok and self._may_fall_back(i, cand[i], f.shape):
                # the reference does not match (a non-rigid, turning or re-lit object), the DSST peak is confident
                fit, fallback[i] = PointFit(True, *cand[i], s, fit.ncc, False), True
            if fit.ok:
                self._accept(i, fit, pred)
                self._searches.pop(i, None)
            self.valid[i] = fit.ok
            self.lost[i] = not fit.ok
            self.confidence[i] = conf if fit.ok else min(conf, np.nextafter(VALID, 0.0))
        self._steady_ok = True
        for (bank, idx), (det, scale_sample, scale_now) in zip(self._banks, steps):
            learn = (self.valid[idx] & (det.psr >= prm.psr_update) & (self.ncc[idx] >= prm.ncc_update)) | fallback[idx]
            rate = np.array([learning_weight(c) for c in self.confidence[idx]])
            learn &= rate > 0
            self._steady_ok &= bool(learn.all()) and not fallback[idx].any()
            old = self._psr_mean[idx]
            self._psr_mean[idx] = np.where(self.valid[idx], np.where(np.isfinite(old), old + prm.psr_mean_rate
                                                                       * (det.psr - old), det.psr), old)
            if learn.any():
                if scale_sample is not None:
                    # the reused spectra were sampled at the DSST scale: fine while LK stays within half a step
                    scale_sample[1][:] &= np.abs(self.scale[idx] / scale[idx] - 1) < 0.5 * (prm.dsst.scale_step - 1)
                bank.train(f, self.pos[idx], self._bank_scale(idx), which=learn, scale_sample=scale_sample,
                           train_scale=scale_now, detection=det, rate=rate)
        if self._steady_ok:
            self._steady = steady

    def _search(self, f: np.ndarray, bank: DSSTBank, j: int, i: int, cand: np.ndarray, n_lost: int) -> None:
        """Lost point ``i`` (``j`` in ``bank``), one of ``n_lost`` searched: its frozen filter over this frame's
        part of its growing search area (core.reacquire); a confident peak there becomes its candidate."""
        prm = self.params.search
        if prm.near_windows <= 0 and prm.far_windows <= 0:
            return
        s = float(self._bank_scale(np.array([i]))[0])
        search = self._searches.setdefault(i, Search(float(self._size_px(i))))
        centres = search.windows(self.pos[i], (0.5 * bank.win_w * s, 0.5 * bank.win_h * s), f.shape, prm, n_lost)
        if len(centres) == 0:
            return
        det = bank.search(f, j, centres, s)
        best = int(np.argmax(det.psr))
        # the cosine window weakens a peak off its window's centre: judge the best one re-centred on it
        hit = (centres[best] + (det.dx_px[best], det.dy_px[best]))[None]
        det = bank.search(f, j, hit, s)
        mean = self._psr_mean[i] if np.isfinite(self._psr_mean[i]) else det.psr[0]
        conf = float(peak_confidence(det.psr[0], mean, self.params.psr_confident, self.params.psr_relative_valid))
        if conf >= prm.confident and conf > self._peak_conf[i]:
            cand[i] = hit[0] + (det.dx_px[0], det.dy_px[0])
            self.psr[i], self.apce[i], self._peak_conf[i] = det.psr[0], det.apce[0], conf
            self._found[i] = True

    def _may_fall_back(self, i: int, xy: np.ndarray, shape: tuple[int, ...]) -> bool:
        """Whether point ``i``, its reference refinement failed, is valid at the DSST's position ``xy``: a 2-D
        point (an edge's DSST slides along the edge) whose peak is confident (``dsst_fallback``), inside the
        frame (beyond its border the DSST correlates the border's padding, not the object)."""
        inside = 0.0 <= xy[0] <= shape[1] - 1 and 0.0 <= xy[1] <= shape[0] - 1
        return (self.params.dsst_fallback and self._refs[i].edge_normal is None
                and self._peak_conf[i] >= VALID and inside)

    def _textured_scale(self) -> float:
        """Median scale of the 2-D points valid at their reference, the fixed ones if any (1 if there are none)."""
        good = [i for i, r in enumerate(self._refs) if r.edge_normal is None and self.valid[i] and not self._fallback[i]]
        good = [self.scale[i] for i in ([i for i in good if self.points.points[i].is_fixed] or good)]
        return float(np.median(good)) if good else 1.0

    def _predict_edge_points(self) -> np.ndarray | None:
        """``S(p⁰)`` for every point (class docstring), from this frame's well-textured points valid at their
        reference (not at a DSST fallback: not measured against the first frame).

        None when no such point is valid (or the point set has no edge point).
        """
        good = [i for i, r in enumerate(self._refs)
                if r.edge_normal is None and r.textured and self.valid[i] and not self._fallback[i]]
        fixed = [i for i in good if self.points.points[i].is_fixed]
        good = fixed or good  # a blade 2-D point vibrates with the blade: the scene's motion is the fixed points'
        if not good or all(r.edge_normal is None for r in self._refs):
            return None
        first = np.array([[r.x0, r.y0] for r in self._refs])
        fit = fit_similarity(first[good], self.pos[good])
        return fit.transform.apply(first)

    def _refine(self, f: np.ndarray, i: int, cand: np.ndarray, scale: float, psr: float,
                pred: np.ndarray | None = None, own_scale: bool = True) -> PointFit:
        """Steps 3-4 of the class docstring for point ``i``.

        ``pred``: predicted position ``S(p⁰)`` of an edge point (its along-edge coordinate is used);
        ``own_scale`` False: ``scale`` is given (:meth:`_refinement_order`), LK refines the translation only.
        """
        prm = self.params
        ref = self._refs[i]
        n = ref.edge_normal
        x, y = float(cand[0]), float(cand[1])
        # a one-sided edge's DSST learns the clutter beyond it too, and that clutter's change weakens its peak with
        # the edge in plain view (near_complex P5: PSR 3.5 in a frame where the edge model fitted 0.99, then lost for
        # 112 frames, its template's plain blade side too weak for the search): while the point is not lost, the
        # edge model decides there, its blade side's level checked against the last valid one
        trust_edge = ref.edge_model is not None and pred is not None and not self.lost[i] and psr < prm.psr_valid
        redetected = self.lost[i] or (psr < prm.psr_valid and not trust_edge)
        if redetected:
            radius = int(np.ceil(prm.redetect_radius_factor * self._size_px(i)))
            # an edge point drifts along the edge while lost: search where the prediction puts it
            centre = (cand if self._found[i] else self.pos[i]) if n is None or pred is None \
                else pred + n * self._deflection[i]
            mx, my, score = ref.match(f, *centre, radius)
            if score < prm.ncc_redetect:
                return PointFit(False, x, y, scale, score, False)
            x, y = mx, my
        if n is not None and pred is not None:
            # along the edge nothing is observable: start (and, LK moving along n only, stay) at the
            # rigid-motion prediction (the DSST's own along-edge estimate slides by tens of px on a blade edge)
            x, y = self._on_normal(n, pred, x, y)
        if not prm.refine or not ref.textured or ref.w * ref.h > prm.refine_max_area_px2:
            ncc = ref.ncc(f, x, y, scale)
            ok = ncc >= self._ncc_valid(i) and not self._off_gate(i, x, y, pred)
            return PointFit(ok, x, y, scale, ncc)
        if ref.edge_model is not None and pred is not None and not redetected:
            # the blade side's fit captures ~σ around the start; the DSST (which learnt the clutter too) is often
            # 1–3 px off, a constant-velocity extrapolation of the deflection much less: start there, and from
            # the DSST only if that fails (a jump)
            ex = pred + n * self._extrapolated_deflection(i)
            r = ref.refine(f, *ex, scale, prm.lk_scale, prm.lk_max_iter, prm.lk_tol_px)
            if r.ncc < prm.side_quality_valid:
                r = max(r, ref.refine(f, x, y, scale, prm.lk_scale, prm.lk_max_iter, prm.lk_tol_px),
                        key=lambda a: a.ncc)
        else:
            r = ref.refine(f, x, y, scale, prm.lk_scale and own_scale, prm.lk_max_iter, prm.lk_tol_px)
        if abs(r.scale / self.scale[i] - 1.0) > prm.lk_scale_tolerance:
            # converged onto something else (a look-alike); against the last valid (LK) scale, not the DSST's
            # new one, whose early 2-3 step jumps LK corrects (measured: ideal/illumination F1 lost in frame 6/9)
            return PointFit(False, x, y, scale, r.ncc, r.converged)
        x, y = r.x, r.y
        if n is not None and pred is None:
            # fallback without a well-conditioned point: measure where the DSST puts the point, report the
            # across-edge displacement at the first-frame along-edge coordinate
            x, y = self._on_normal(n, np.array([ref.x0, ref.y0]), x, y)
        ok = r.ncc >= self._ncc_valid(i) and not self._off_gate(i, x, y, pred)
        if trust_edge:  # an occluder's border is a one-sided edge too, over another level
            ok = ok and not abs(r.level / self._level[i] - 1.0) > prm.steady_photometry_change
        return PointFit(ok, x, y, r.scale, r.ncc, r.converged, r.level, r.contrast)

    def _ncc_valid(self, i: int) -> float:
        """Validity threshold of point ``i``: the blade-side edge model fits clutter too (its gain, offset and
        ramp per strip), so its correlation must be higher than a template's NCC."""
        return self.params.side_quality_valid if self._refs[i].edge_model is not None else self.params.ncc_valid

    def _extrapolated_deflection(self, i: int) -> float:
        """Edge point ``i``'s deflection in this frame from the last two (constant velocity), or the last one."""
        if self._deflection_frame[i] == self.frames - 1 and np.isfinite(self._deflection_before[i]):
            return float(2 * self._deflection[i] - self._deflection_before[i])
        return float(self._deflection[i])

    @staticmethod
    def _on_normal(n: np.ndarray, origin: np.ndarray, x: float, y: float) -> tuple[float, float]:
        """(x, y) moved along the edge onto the line through ``origin`` along the normal ``n``."""
        d = n @ (np.array([x, y]) - origin)
        return float(origin[0] + n[0] * d), float(origin[1] + n[1] * d)

    def _size_px(self, i: int) -> int:
        """Point ``i``'s size in points.yaml (the larger side): the unit of the re-detection radius and gate."""
        p = self.points.points[i]
        return max(p.width_px, p.height_px)

    def _off_gate(self, i: int, x: float, y: float, pred: np.ndarray | None) -> bool:
        """True if an edge point at (x, y) lies too far across the edge from its last valid deflection."""
        n = self._refs[i].edge_normal
        if n is None:
            return False
        gate = self.params.redetect_gate_factor * self._size_px(i)
        if pred is None:  # no prediction: the last valid position is the reference
            return abs(n @ (np.array([x, y]) - self.pos[i])) > gate
        return abs(n @ (np.array([x, y]) - pred) - self._deflection[i]) > gate

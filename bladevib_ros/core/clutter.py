"""The clutter behind a blade edge, remembered while it slides past: the background of a one-sided edge.

:class:`~bladevib_ros.core.edge_side.OneSidedEdge` fits a linear background per strip, so
clutter that is not linear there biases the shift. That clutter has been seen as the
blade vibrates and drifts across it: :class:`ClutterMemory` keeps it in its own
coordinates ``ξ`` (image ``x = ξ + O_k``, ``O_k`` the clutter's offset in frame ``k``, px)
and per frame locates it, fits the edge over it and learns from the frame
(:meth:`~ClutterMemory.locate`, :meth:`~ClutterMemory.edge_shift`, :meth:`~ClutterMemory.learn`;
ESM, Benhimane & Malis, IROS 2004). The clutter moves as a translation in the window;
where the memory does not reach or cannot be located, the edge model measures alone.
A blade 2-D point (a tip) over clutter is fitted on the blade's region of its template
(:class:`BladeLayer`).
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import cv2
import numpy as np
from scipy.special import erf

#: a frame's locate must explain this share of the clutter window's variance (else: something else is there)
LOCATE_MIN_R2 = 0.9
#: strips with the background known under the whole edge profile must carry this share of the fit's weight
MIN_KNOWN_WEIGHT = 0.5
#: the locate / learn window: the template and this much around it
WINDOW_MARGIN_PX = 8
#: frames in a row without the clutter after which the memory starts afresh
MAX_MISSES = 10
#: frames of model and memory side by side that stand for the first frame's shift where it stays covered: long
#: enough for the clutter to pass (40 s complex_background, worst point: 30 frames R² 0.954, 120 0.990, 300 0.987)
PROVISIONAL_FRAMES = 120
#: from this many of them on, their running median stands for it while they are collected: the memory measures
#: then, instead of the model. complex_background, median RMSE over the points: 6 s 0.70 -> 0.66 mm, 8 s 0.64 ->
#: 0.63 (worst R² 0.9943 -> 0.9952); 12 s and 20 s unchanged (their first frames are refitted early); 40 s worst
#: R² 0.9878 -> 0.9869
PROVISIONAL_MIN_FRAMES = 30


@dataclass(frozen=True)
class ClutterFix:
    """Where the remembered clutter lies in one frame: image = memory cell + ``offset_px``, grey = gain × memory."""

    offset_px: np.ndarray  # (x, y) image position of memory cell (0, 0)
    gain: float


class ClutterMemory:
    """The background beyond one one-sided edge (module docstring), from the first frame ``img`` on.

    ``x, y``: the point in ``img``; ``normal``: unit (x, y) towards the blade side; ``offset_px``, ``sigma_px``:
    the edge's line ``n·x = c`` in template coordinates (from the template centre) and its blur, from the
    first-frame fit; ``w``, ``h``: the template size. ``memory_frames``: observations averaged per memory cell.

    The first frame's edge is the reference of every shift, and it was measured by the edge model alone: its
    per-strip background put it off the true edge by a bias of its own. Once the memory
    knows the clutter that lay under the first frame's edge (revealed as the blade vibrates and drifts across
    it), the shift of the first frame over it, ``first_shift_px``, is what every later shift is relative to:
    the displacement since the first frame is then unbiased. Where that clutter stays covered (it drifts
    under the blade), the median of the memory's shifts at the model's positions over the first
    :data:`PROVISIONAL_FRAMES` frames in which both measure stands for it: the displacement keeps the model's
    mean bias then, not its frame-to-frame one. While those are collected, their running median from
    :data:`PROVISIONAL_MIN_FRAMES` on (:attr:`reference_px`). Before that, the model alone measures.
    """

    def __init__(self, img: np.ndarray, x: float, y: float, normal: np.ndarray, offset_px: float, sigma_px: float,
                 w: int, h: int, memory_frames: int = 8, max_iter: int = 8, tol_px: float = 5e-3):
        self.normal = np.asarray(normal, float)
        self.offset_px, self.sigma_px = float(offset_px), float(sigma_px)
        self.w, self.h = int(w), int(h)
        self.memory_frames, self.max_iter, self.tol_px = int(memory_frames), int(max_iter), float(tol_px)
        self.margin_px = max(2.5, 3.0 * self.sigma_px)  # beyond it the blade's coverage is < 0.2 %
        self.half_window = (self.w // 2 + WINDOW_MARGIN_PX, self.h // 2 + WINDOW_MARGIN_PX)  # locate / learn
        self.size = 2 * (max(self.half_window) + max(self.w, self.h) // 2) + 8  # room to slide before recentring
        gy, gx = np.mgrid[0:self.h, 0:self.w]
        self._gx = (gx - (self.w - 1) / 2.0).astype(np.float32)
        self._gy = (gy - (self.h - 1) / 2.0).astype(np.float32)
        self._u = self.normal[0] * self._gx + self.normal[1] * self._gy  # template coordinate across the edge
        self._rows = abs(self.normal[0]) >= abs(self.normal[1])  # strips: rows for a near-vertical edge
        hann = np.outer(np.hanning(self.h + 2)[1:-1], np.hanning(self.w + 2)[1:-1])
        self._weight = hann * (np.abs(self._u - self.offset_px) < 6.0 * max(self.sigma_px, 1.0))
        # the fit sees the band along the edge only: the strips cut to it
        across = np.flatnonzero((self._weight > 0).any(axis=0 if self._rows else 1))
        band = (slice(None), slice(across[0], across[-1] + 1)) if self._rows else (slice(across[0], across[-1] + 1),)
        self._gx, self._gy, self._u, self._weight = (a[band] for a in (self._gx, self._gy, self._u, self._weight))
        # the background matters up to where the blade covers it fully
        self._need = (self._weight > 0) & (self._u - self.offset_px < self.margin_px)
        self.first_shift_px: float | None = None
        self._model_offsets: list[float] = []  # the memory's shifts at the model's positions (observe)
        self._provisional_px: float | None = None  # their running median (reference_px)
        self._misses = 0  # frames in a row in which the clutter was not found
        self.learn(img, x, y, 1.0, self._afresh(x, y))
        ix, iy, patch = self._patch(img, x, y, 1.0)
        # the first frame's patch, and where its pixels lie in the memory (kept there by _recentred)
        self._first: tuple[np.ndarray, np.ndarray, np.ndarray] | None = (
            patch, ix - self._last.offset_px[0], iy - self._last.offset_px[1])

    # ---- per frame ----
    def locate(self, img: np.ndarray, x: float, y: float, scale: float = 1.0) -> ClutterFix | None:
        """The clutter's offset and gain in ``img`` (the point at ``x, y``); None if it is not found.

        Gauss–Newton on ``Σ (I_k(x) − α m(x − O))²`` over every other pixel of a window around
        the point that lies beyond the edge and is known in the memory ``m``, with the gain
        ``α`` the ratio of their sums (a fitted gain would be biased below 1 by the memory's own
        noise, and learning would amplify that frame after frame). At the solution
        ``α ∇m(x − O) ≈ ∇I_k(x)``, so the Jacobian takes the image gradient at the integer
        pixels, computed once per frame (ESM, Benhimane & Malis, IROS 2004).
        """
        if self._last is None or not self._retry_now():
            return None  # a background that cannot be located (a plain sky): tried every MAX_MISSES-th frame
        win = self._window(img, x, y)
        if win is None:
            return None
        xs, ys, grey = win
        # every other pixel: the clutter's two offsets are well determined by a quarter of the window
        gy, gx = _every_other(grey), _every_other(grey.T).T
        xs, ys, grey = (a[::2, ::2] for a in (xs, ys, grey))
        beyond = self._across(xs, ys, x, y, scale) < -self.margin_px
        n_beyond = int(beyond.sum())
        o = self._last.offset_px.astype(np.float64)
        for _ in range(self.max_iter):
            m = self._sample(xs - o[0], ys - o[1])
            use = beyond & np.isfinite(m)
            if use.sum() < 0.5 * n_beyond:
                return None
            m = np.where(use, m, 0.0)
            g = grey * use
            # illumination scales the clutter; a ratio of means (not a fitted gain, which the memory's own noise
            # would bias below 1 and its learning then amplify frame after frame)
            gain = float(g.sum() / m.sum())
            r = gain * m - g
            gxu, gyu = gx * use, gy * use
            a11, a12, a22 = float(np.vdot(gxu, gxu)), float(np.vdot(gxu, gyu)), float(np.vdot(gyu, gyu))
            b1, b2 = float(np.vdot(gxu, r)), float(np.vdot(gyu, r))
            det = a11 * a22 - a12 * a12
            if not det > 0:
                return None
            step = np.array([a22 * b1 - a12 * b2, a11 * b2 - a12 * b1]) / det
            o += np.clip(step, -1.0, 1.0)
            if max(abs(step[0]), abs(step[1])) < self.tol_px:
                break
        else:
            return None
        m = self._sample(xs - o[0], ys - o[1])
        use = beyond & np.isfinite(m)
        resid = grey[use] - gain * m[use]
        var = float(np.var(grey[use]))
        if not gain > 0 or var <= 0 or 1.0 - float(np.mean(resid * resid)) / var < LOCATE_MIN_R2:
            return None
        return ClutterFix(o, gain)

    @property
    def reference_px(self) -> float | None:
        """What the shifts are relative to: ``first_shift_px``, else the running median of the model's positions
        over the memory once there are :data:`PROVISIONAL_MIN_FRAMES` (class docstring), else None."""
        if self.first_shift_px is not None:
            return self.first_shift_px
        return self._provisional_px

    def edge_shift(self, img: np.ndarray, x: float, y: float, scale: float, fix: ClutterFix) -> float | None:
        """The edge's shift along the normal (template px) in ``img`` from the point at ``x, y`` (template
        ``scale``) over the remembered background, relative to :attr:`reference_px`; None where too little of it
        is known, or before there is a reference.

        The edge is fitted with the background known, ``b = α m(x − O)``: the blade ``B_r`` (one
        level per strip) composited over ``b`` with the edge's blurred coverage::

            P(x) = b(x) + (B_r − b(x)) Φ((u − c − e)/σ),   u = n·x,

        ``B_r`` by linear least squares for the current ``e`` (variable projection), ``e`` by
        Gauss–Newton with ``∂P/∂e = (B_r − b) φ/σ``; ``c`` and ``σ`` are the first-frame fit's.
        Image and memory are sampled alike (OpenCV cubic).
        """
        ref = self.reference_px
        if ref is None:
            return None
        e = self._shift(img, x, y, scale, fix)
        return None if e is None else e - ref

    def observe(self, img: np.ndarray, x: float, y: float, scale: float, fix: ClutterFix) -> None:
        """The edge model puts the point at ``x, y``: while the first frame's shift is unknown, collect the
        memory's shift from there; after :data:`PROVISIONAL_FRAMES` such frames their median stands for it
        (class docstring)."""
        if self.first_shift_px is not None:
            return
        e = self._shift(img, x, y, scale, fix)
        if e is not None:
            self._model_offsets.append(e)
            if len(self._model_offsets) >= PROVISIONAL_FRAMES:
                self.first_shift_px = float(np.median(self._model_offsets))
            elif len(self._model_offsets) >= PROVISIONAL_MIN_FRAMES:
                self._provisional_px = float(np.median(self._model_offsets))

    def _shift(self, img: np.ndarray, x: float, y: float, scale: float, fix: ClutterFix) -> float | None:
        ix, iy, patch = self._patch(img, x, y, scale)
        return self._fit(patch, fix.gain * self._sample(ix - fix.offset_px[0], iy - fix.offset_px[1]))

    def _patch(self, img: np.ndarray, x: float, y: float, scale: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The image positions of the fit's band around the point at ``x, y`` and ``img`` there."""
        ix = (x + scale * self._gx).astype(np.float32)
        iy = (y + scale * self._gy).astype(np.float32)
        # the same interpolation as the memory's: their interpolation errors cancel where the clutter is plain
        return ix, iy, cv2.remap(img, ix, iy, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)

    def _fit(self, patch: np.ndarray, back: np.ndarray) -> float | None:
        """The shift ``e`` of the blade's edge in ``patch`` over the background ``back`` (NaN: unknown)."""
        known = np.isfinite(back) | ~self._need
        strip_known = known.all(axis=1) if self._rows else known.all(axis=0)
        w = self._weight * (strip_known[:, None] if self._rows else strip_known[None, :])
        if w.sum() < MIN_KNOWN_WEIGHT * self._weight.sum():
            return None
        back = np.where(np.isfinite(back), back, 0.0)
        p = patch.astype(np.float64)
        axis = 1 if self._rows else 0
        e = 0.0
        for _ in range(self.max_iter):
            v = (self._u - self.offset_px - e) / self.sigma_px
            cover = 0.5 * (1.0 + erf(v / math.sqrt(2.0)))
            y_r = p - back * (1.0 - cover)
            level = np.sum(w * y_r * cover, axis=axis, keepdims=True) / np.maximum(
                np.sum(w * cover * cover, axis=axis, keepdims=True), 1e-12)
            r = y_r - level * cover
            jac = (level - back) * np.exp(-0.5 * v * v) / (math.sqrt(2.0 * math.pi) * self.sigma_px)
            den = float(np.sum(w * jac * jac))
            if den <= 0:
                return None
            step = -float(np.sum(w * jac * r)) / den
            e += float(np.clip(step, -self.sigma_px, self.sigma_px))
            if abs(step) < self.tol_px:
                return e
        return None

    def learn(self, img: np.ndarray, x: float, y: float, scale: float, fix: ClutterFix | None) -> None:
        """Remember the clutter beyond the edge of the point at ``x, y`` in ``img``, where ``fix`` put it.

        ``fix`` None: the clutter was not found in this frame. The memory then learns nothing from it, and
        starts afresh (at this frame) once that has lasted :data:`MAX_MISSES` frames: a passing disturbance (a
        bird, a flash) must not cost the first frame's cells. A background that still cannot be located (a
        plain sky) is tried again every :data:`MAX_MISSES`-th frame only, from a memory of the frame before.

        Writes the pixels at least ``margin`` beyond the edge at the final position, ``I_k/α`` at
        ``ξ = x − O_k``, as a running mean of the last ``memory_frames`` observations.
        """
        if fix is None:
            self._misses += 1
            if self._last is not None and not (self._misses > MAX_MISSES and self._retry_now()):
                return
            fix = self._afresh(x, y)
        else:
            self._misses = 0
        fix = self._recentred(fix, x, y)
        win = self._window(img, x, y)
        if win is None:
            return
        xs, ys, _ = win
        beyond = self._across(xs, ys, x, y, scale) < -self.margin_px
        cx, cy = xs[beyond] - fix.offset_px[0], ys[beyond] - fix.offset_px[1]
        # the memory's cells at integer clutter coordinates: the image is sampled between its pixels
        ix, iy = np.round(cx).astype(np.int64), np.round(cy).astype(np.int64)
        inside = (ix >= 0) & (iy >= 0) & (ix < self.size) & (iy < self.size)
        ix, iy = ix[inside], iy[inside]
        grey = cv2.remap(img, (ix + fix.offset_px[0]).astype(np.float32)[None],
                         (iy + fix.offset_px[1]).astype(np.float32)[None], cv2.INTER_CUBIC,
                         borderMode=cv2.BORDER_REPLICATE)[0].astype(np.float64)
        value = grey / fix.gain
        seen = np.isfinite(value)  # NaN pixels (a corrupt frame) would poison a cell's running mean for good
        ix, iy, value = ix[seen], iy[seen], value[seen]
        count = np.minimum(self._count[iy, ix], self.memory_frames - 1)
        old = np.where(count > 0, self._mean[iy, ix], 0.0)
        self._mean[iy, ix] = (old * count + value) / (count + 1)
        self._count[iy, ix] = count + 1
        self._last = fix
        if self.first_shift_px is None and self._first is not None:
            patch, cx, cy = self._first
            self.first_shift_px = self._fit(patch, self._sample(cx, cy))  # the memory's units: the first frame's

    # ---- internals ----
    def _afresh(self, x: float, y: float) -> ClutterFix:
        """Forget the clutter, and the first frame's cells with it; the fix of a memory centred on ``x, y`` in
        the frame at hand."""
        self._mean = np.full((self.size, self.size), np.nan, np.float32)
        self._count = np.zeros((self.size, self.size), np.float32)
        self._last: ClutterFix | None = None
        self._first = None
        half = self.size // 2
        return ClutterFix(np.array([round(x) - half, round(y) - half], float), 1.0)

    def _retry_now(self) -> bool:
        """Within :data:`MAX_MISSES` misses, or on every :data:`MAX_MISSES`-th after (each starting afresh)."""
        return self._misses <= MAX_MISSES or (self._misses - MAX_MISSES - 1) % MAX_MISSES == 0

    def _across(self, xs: np.ndarray, ys: np.ndarray, x: float, y: float, scale: float) -> np.ndarray:
        """Signed distance (image px) of image positions from the edge of the point at ``x, y`` (> 0: blade)."""
        return self.normal[0] * (xs - x) + self.normal[1] * (ys - y) - scale * self.offset_px

    def _window(self, img: np.ndarray, x: float, y: float):
        """Integer pixel coordinates and grey values of the window around ``x, y`` inside ``img``, or None."""
        kx, ky = self.half_window
        x0, y0 = max(int(round(x)) - kx, 1), max(int(round(y)) - ky, 1)
        x1, y1 = min(int(round(x)) + kx + 1, img.shape[1] - 1), min(int(round(y)) + ky + 1, img.shape[0] - 1)
        if x1 - x0 < kx or y1 - y0 < ky:
            return None
        ys, xs = np.mgrid[y0:y1, x0:x1]
        return xs.astype(np.float64), ys.astype(np.float64), img[y0:y1, x0:x1].astype(np.float64)

    def _sample(self, cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
        """The memory at clutter coordinates (cubic; NaN where a cell of the 4x4 support is unknown)."""
        out = cv2.remap(self._mean, cx.astype(np.float32), cy.astype(np.float32), cv2.INTER_CUBIC,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=0.0).astype(np.float64)
        outside = (cx < 1) | (cy < 1) | (cx > self.size - 3) | (cy > self.size - 3)
        out[outside] = np.nan
        return out

    def _recentred(self, fix: ClutterFix, x: float, y: float) -> ClutterFix:
        """``fix`` with the memory shifted by whole cells (exactly) so that the point sits near its centre."""
        half = self.size // 2
        dx, dy = (int(round(v)) for v in (x - fix.offset_px[0] - half, y - fix.offset_px[1] - half))
        if max(abs(dx), abs(dy)) <= max(self.w, self.h) // 2:
            return fix
        self._mean = _shifted(self._mean, dx, dy, np.nan)
        self._count = _shifted(self._count, dx, dy, 0.0)
        if self._first is not None:
            patch, cx, cy = self._first
            self._first = (patch, cx - dx, cy - dy)
        return ClutterFix(fix.offset_px + (dx, dy), fix.gain)


def _every_other(a: np.ndarray) -> np.ndarray:
    """``np.gradient(a, axis=0)[::2, ::2]`` of a 2-D ``a`` (centred differences, one-sided at the ends): the same
    numbers, computed at those pixels only."""
    a = a[:, ::2]
    n = a.shape[0]
    out = np.empty(((n + 1) // 2, a.shape[1]))
    out[0] = a[1] - a[0]
    inner = (n - 2) // 2  # rows 2, 4, ... below the last
    out[1:1 + inner] = (a[3:3 + 2 * inner:2] - a[1:1 + 2 * inner:2]) / 2.0
    if n % 2:  # the last row is one of them
        out[-1] = a[-1] - a[-2]
    return out


def _shifted(a: np.ndarray, dx: int, dy: int, fill: float) -> np.ndarray:
    """``a`` with ``out[i, j] = a[i + dy, j + dx]`` (``fill`` where that is outside)."""
    out = np.full_like(a, fill)
    h, w = a.shape
    src_y, dst_y = slice(max(dy, 0), min(h + dy, h)), slice(max(-dy, 0), min(h - dy, h))
    src_x, dst_x = slice(max(dx, 0), min(w + dx, w)), slice(max(-dx, 0), min(w - dx, w))
    out[dst_y, dst_x] = a[src_y, src_x]
    return out


#: frames in which a blade 2-D point's candidate blade regions are scored (BladeLayer), every LAYER_INTERVAL-th
LAYER_TRAIN_FRAMES = 60
LAYER_INTERVAL = 2
#: ... after this many scored at the tracked position, without fits of their own: given up unless the best is below
#: LAYER_EARLY_RATIO of the whole template's misfit (a template that moves as one: the fits would only cost)
LAYER_EARLY_FRAMES = 8
LAYER_EARLY_RATIO = 0.9
#: a candidate blade region covers at least this share of the (Hann-weighted) template: fewer pixels are a speck
LAYER_MIN_AREA = 0.15
#: ... and at most this share: more, and the template is the blade, with nothing to separate
LAYER_MAX_AREA = 0.75
#: the best region is used if its median misfit is at most this fraction of the whole template's
LAYER_MISFIT_RATIO = 0.5
#: regions whose fits stay within this factor of the nearest one's RMS distance from the tracked position move with
#: the point (the whole template's own pull towards the background is in every such distance)
LAYER_NEAR_RATIO = 2.0
#: templates larger than this on a side are objects, not blade points (and the candidates' fits cost their area)
LAYER_MAX_SIZE_PX = 64


class BladeLayer:
    """The blade's part of a 2-D blade template in front of a background that moves on its own (a blade tip over
    a distant backdrop), found by which part of the template moves as one.

    The template is ``c B + (1 − c) G``: the blade ``B`` with its coverage ``c``, moving with the point, over the
    background ``G``, moving as the camera sees something farther away (parallax). A fit over the whole template
    is pulled towards the background's motion. The region where the blade covers the pixels (``c > ½``: one side
    of a grey level between the blade's and the background's) moves with the point alone, and weighted on its
    own (Hann × region) it fits each frame as well as the noise allows, where a region holding both layers
    cannot. The blade's level is not known, so the candidates are the connected regions on either side of a few
    grey levels, holes filled (marks on the blade), of :data:`LAYER_MIN_AREA` to :data:`LAYER_MAX_AREA` of the
    template, not an edge (both eigenvalues of their Hessian ≥ ``edge_ratio`` × the larger). Each is fitted on
    its own (translation, from the tracked position) in :data:`LAYER_TRAIN_FRAMES` frames, every
    :data:`LAYER_INTERVAL`-th after the first (the layers slide slowly); its misfit is the weighted mean square
    residual after gain and offset (:func:`_residuals`). A region of the background moves as one too, but not
    with the point: of the regions whose median misfit is at most :data:`LAYER_MISFIT_RATIO` of the whole
    template's (at the tracked position), those whose fits stay nearest the tracked position (RMS, within
    :data:`LAYER_NEAR_RATIO` of the nearest) move with the point, and the blade's is the best fitting of them;
    if there is none, the template keeps its weights. Before the fits, :data:`LAYER_EARLY_FRAMES` frames score
    every region at the tracked position: unless one is below :data:`LAYER_EARLY_RATIO` of the whole template's
    misfit there, the template moves as one and keeps its weights.
    """

    def __init__(self, raw: np.ndarray, hann: np.ndarray, edge_ratio: float = 0.1,
                 levels: tuple[float, ...] = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)):
        from scipy import ndimage

        t = np.asarray(raw, np.float64)
        self.template = t
        self.hann = np.asarray(hann, np.float64)
        lo, hi = np.percentile(t, [5, 95])
        gy, gx = np.gradient(t)
        regions: list[np.ndarray] = []
        for q in levels:
            for side in (t > lo + q * (hi - lo), t < lo + q * (hi - lo)):
                labels, n = ndimage.label(side)
                for k in range(1, n + 1):
                    region = ndimage.binary_fill_holes(labels == k)
                    share = float((self.hann * region).sum() / self.hann.sum())
                    if (LAYER_MIN_AREA <= share <= LAYER_MAX_AREA and _conditioned(self.hann * region, gx, gy, edge_ratio)
                            and not any(np.array_equal(region, r) for r in regions)):
                        regions.append(region)
        self.weights = [(self.hann * r).astype(np.float32) for r in regions]
        self._misfit: list[np.ndarray] = []  # per frame: the whole template's, then each region's
        self._gap2 = np.zeros(len(self.weights))  # each region's squared distance from the tracked position, summed
        self._early: list[np.ndarray] | None = []  # the early frames' misfits at the tracked position (None: done)
        self._frames = 0

    def due(self) -> bool:
        """Whether this frame (one call per frame) is one to score."""
        self._frames += 1
        return self._frames % LAYER_INTERVAL == 0

    @property
    def fitting(self) -> bool:
        """Whether the regions are fitted on their own now (after the early frames, :meth:`observe`)."""
        return self._early is None

    def observe(self, whole: np.ndarray, patches: list[np.ndarray] | None = None,
                gaps_px: np.ndarray | None = None) -> tuple[bool, int | None]:
        """Score one frame: ``whole``, the patch at the tracked position; once :attr:`fitting`, ``patches``, each
        region's patch at its own fit, and ``gaps_px`` (k, 2), each fit's position minus the tracked one.
        ``(done, index)``: done when given up or after :data:`LAYER_TRAIN_FRAMES` fitted frames, with the index of
        the blade's region in :attr:`weights` (None: keep the whole template)."""
        early = patches is None
        patches = [whole] * len(self.weights) if early else patches
        gaps_px = np.zeros((len(self.weights), 2)) if early else gaps_px
        if not (np.isfinite(whole).all() and all(np.isfinite(p).all() for p in patches) and np.isfinite(gaps_px).all()):
            return False, None
        misfit = np.array([_residuals(whole, self.template, self.hann)]
                          + [_residuals(p, self.template, w) for p, w in zip(patches, self.weights)])
        if early:
            self._early.append(misfit)
            if len(self._early) < LAYER_EARLY_FRAMES:
                return False, None
            misfit = np.median(np.array(self._early), axis=0)
            self._early = None
            return (True, None) if misfit[1:].min() > LAYER_EARLY_RATIO * misfit[0] else (False, None)
        self._gap2 += np.sum(np.square(gaps_px), axis=1)
        self._misfit.append(misfit)
        if len(self._misfit) < LAYER_TRAIN_FRAMES:
            return False, None
        misfit = np.median(np.array(self._misfit), axis=0)
        fits = np.flatnonzero(misfit[1:] <= LAYER_MISFIT_RATIO * misfit[0])
        if not fits.size:
            return True, None
        gap = np.sqrt(self._gap2[fits])
        near = fits[gap <= LAYER_NEAR_RATIO * gap.min()]
        return True, int(near[np.argmin(misfit[1 + near])])


def _conditioned(w: np.ndarray, gx: np.ndarray, gy: np.ndarray, edge_ratio: float) -> bool:
    """Both eigenvalues of the weighted gradient Hessian ``Σ w ∇t ∇tᵀ`` at least ``edge_ratio`` times the larger."""
    ev = np.linalg.eigvalsh(np.array([[np.sum(w * gx * gx), np.sum(w * gx * gy)],
                                      [np.sum(w * gx * gy), np.sum(w * gy * gy)]]))
    return bool(ev[1] > 0 and ev[0] >= edge_ratio * ev[1])


def _residuals(p: np.ndarray, t: np.ndarray, w: np.ndarray) -> float:
    """Weighted mean square residual (grey²) of patch ``p`` against ``a t + b`` (``a, b`` fitted) under weight ``w``:
    ``var_w(p) (1 − NCC_w²)``."""
    p, w = np.asarray(p, np.float64), np.asarray(w, np.float64)
    sw = float(w.sum())
    cp, ct = p - float(np.sum(w * p)) / sw, t - float(np.sum(w * t)) / sw
    spt, spp, stt = float(np.sum(w * cp * ct)), float(np.sum(w * cp * cp)), float(np.sum(w * ct * ct))
    return (spp - spt * spt / max(stt, 1e-300)) / sw

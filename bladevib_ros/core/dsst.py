"""Discriminative Scale Space Tracker (DSST) for a bank of points, in the Fourier domain.

Danelljan, Häger, Khan, Felsberg, "Accurate scale estimation for robust visual
tracking", BMVC 2014: per point a multi-channel correlation filter for translation and
a 1-D one for scale (:class:`DSSTBank`). Translation features are fHOG + grey at cell
size 4 (fDSST, Danelljan et al. PAMI 2017), the response interpolated back to the pixel
grid and its peak found by :func:`newton_peak`; training
samples are shifted in the Fourier domain (C-COT/ECO, Danelljan et al. ECCV 2016, CVPR
2017). Positions in px.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import fft as sfft

from bladevib_ros.core.features import dsst_features, fhog


def newton_peak(spec: np.ndarray, freq_y: np.ndarray, freq_x: np.ndarray, u0: np.ndarray,
                n_iter: int = 5, max_step: float = 1.0) -> np.ndarray:
    """Continuous maximum of real responses given by half-spectra, for a batch.

    ``spec``: complex (p, ny, nxh) rfft2 of each response, already multiplied by
    the Hermitian weights (2 for the columns that stand for two conjugate
    terms, 1 for the DC and Nyquist columns) and divided by ``ny * nx``;
    ``freq_y`` (ny,), ``freq_x`` (nxh,) in cycles per sample; ``u0`` (p, 2)
    start (row, col) in samples. Returns (p, 2) refined (row, col).

    With ``r(u) = Re Σ_k R_k exp(2πi f_k·u) / N`` the gradient and Hessian are
    ``Re Σ (2πi f_k) R_k e(u)`` and ``Re Σ (2πi f_k)(2πi f_k)ᵀ R_k e(u)``; Newton starts at
    the sampled argmax. Exact for the filter's response.
    """
    u = np.array(u0, np.float64, copy=True)
    wy = 2j * np.pi * freq_y
    wx = 2j * np.pi * freq_x
    for _ in range(n_iter):
        ey = np.exp(wy[None, :] * u[:, :1])  # (p, ny)
        ex = np.exp(wx[None, :] * u[:, 1:])  # (p, nxh)
        sx = np.einsum("pkl,pl->pk", spec, ex)
        sxx = np.einsum("pkl,pl->pk", spec, ex * wx)
        sxxx = np.einsum("pkl,pl->pk", spec, ex * wx * wx)
        gy = np.real(np.einsum("pk,pk->p", ey * wy, sx))
        gx = np.real(np.einsum("pk,pk->p", ey, sxx))
        hyy = np.real(np.einsum("pk,pk->p", ey * wy * wy, sx))
        hxx = np.real(np.einsum("pk,pk->p", ey, sxxx))
        hxy = np.real(np.einsum("pk,pk->p", ey * wy, sxx))
        det = hyy * hxx - hxy * hxy
        # Newton only where the Hessian is negative definite (a maximum); else stay
        ok = (det > 0) & (hyy < 0)
        safe = np.where(ok, det, 1.0)
        dy = -(hxx * gy - hxy * gx) / safe
        dx = -(-hxy * gy + hyy * gx) / safe
        step = np.where(ok[:, None], np.stack([dy, dx], axis=1), 0.0)
        step = np.clip(step, -max_step, max_step)
        u += step
        if np.all(np.abs(step) < 1e-5):
            break
    return u


@dataclass(frozen=True)
class DSSTParams:
    """DSST settings; defaults are the BMVC 2014 paper's (cell size: fDSST).

    Published settings: padding 1 (search window twice the target), cosine window, Gaussian
    label with ``σ = √(wh)/16``, ``λ = 0.01``, ``η = 0.025``; 33 scales with step 1.02, the
    scale sample resized to at most 512 px², a Hann window over the scales, scale label
    ``σ = √33/4``. Translation cell size 4 (fDSST) instead of the paper's 1.
    """

    padding: float = 1.0  # search window = target * (1 + padding)
    output_sigma_factor: float = 1.0 / 16  # translation label σ = √(wh) · factor
    lambda_reg: float = 0.01
    learning_rate: float = 0.025
    cell_px: int = 4
    min_window_px: int = 32  # small templates still get a useful search area
    n_scales: int = 33
    scale_step: float = 1.02
    scale_sigma_factor: float = 1.0 / 4  # scale label σ = √n_scales · factor
    scale_model_max_area_px2: float = 512.0
    scale_min: float = 1.0 / 3  # clamp of the scale relative to the first frame (a zoom of 3x either way)
    scale_max: float = 3.0
    estimate_scale: bool = True
    psr_exclusion_px: int = 5  # half-width of the peak area left out of the PSR sidelobe
    max_sample_shift_cells: float = 1.0  # train on the shifted test sample up to this move (DSSTBank)


def _round_up(v: float, m: int) -> int:
    return int(m * np.ceil(v / m))


def extract(img: np.ndarray, cx: float, cy: float, out_w: int, out_h: int, scale: float) -> np.ndarray:
    """Patch of ``out_w*scale x out_h*scale`` image pixels centred at (cx, cy), resampled to out_w x out_h.

    Bilinear, replicated borders (the border guard: windows may leave the image).
    Output pixel (i, j) samples image ((j - (out_w-1)/2) s + cx, (i - (out_h-1)/2) s + cy).
    """
    m = np.array([[scale, 0.0, cx - scale * (out_w - 1) / 2.0],
                  [0.0, scale, cy - scale * (out_h - 1) / 2.0]])
    return cv2.warpAffine(img, m, (out_w, out_h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


@dataclass
class Detection:
    """Translation (and scale) estimate of every point of a bank for one frame."""

    dx_px: np.ndarray  # (p,) image px, from the window centre
    dy_px: np.ndarray
    psr: np.ndarray  # peak-to-sidelobe ratio of the translation response
    apce: np.ndarray  # average peak-to-correlation energy (Wang et al. CVPR 2017)
    sample_f: np.ndarray  # (p, C, ny, nxh) spectra of the test samples ...
    sample_pos: np.ndarray  # (p, 2) ... centred here (image px)
    sample_scale: np.ndarray  # (p,) ... at this scale


class DSSTBank:
    """Translation + scale filters of ``n`` points sharing one template size (w, h) px.

    With feature channels ``f^l`` of the training sample, desired output ``g`` and learning
    rate ``η``::

        A^l_t = (1 − η) A^l_{t−1} + η Ḡ F^l_t
        B_t   = (1 − η) B_{t−1}   + η Σ_k F̄^k_t F^k_t
        y     = F⁻¹{ Σ_l Ā^l Z^l / (B + λ) }

    for a test sample ``z``; the new position/scale is the argmax of ``y``. Feature
    extraction and FFTs run batched over the bank (real FFTs, scipy, one worker).

    The translation training sample is the test sample shifted to the new position,
    ``X'(f) = X(f) e^{2πi f·δ}`` (``δ`` the move in cells), instead of features extracted
    again; only for moves of at most ``max_sample_shift_cells`` and a scale within half a
    step (otherwise the circular wrap and scale differ too much and it is extracted anew).
    """

    def __init__(self, target_w: int, target_h: int, n: int, params: DSSTParams | None = None,
                 scale_mask: np.ndarray | None = None):
        """``scale_mask``: the points that run the scale filter (default all; the tracker
        leaves out edge points, whose scale is not observable)."""
        self.p = params or DSSTParams()
        self.scale_mask = np.ones(n, bool) if scale_mask is None else np.asarray(scale_mask, bool)
        c = self.p.cell_px
        self.target_w, self.target_h = int(target_w), int(target_h)
        self.n = n
        self.win_w = _round_up(max(target_w * (1 + self.p.padding), self.p.min_window_px), 2 * c)
        self.win_h = _round_up(max(target_h * (1 + self.p.padding), self.p.min_window_px), 2 * c)
        self.ny, self.nx = self.win_h // c, self.win_w // c
        self.cos_window = np.outer(np.hanning(self.ny), np.hanning(self.nx)).astype(np.float32)
        # target centre in cell coordinates: pixel (win-1)/2, cell k centred at c k + (c-1)/2
        self.u0 = np.array([(self.win_h - c) / (2.0 * c), (self.win_w - c) / (2.0 * c)])
        sigma_cells = np.sqrt(target_w * target_h) * self.p.output_sigma_factor / c
        yy = np.arange(self.ny) - self.u0[0]
        xx = np.arange(self.nx) - self.u0[1]
        label = np.exp(-0.5 * (yy[:, None] ** 2 + xx[None, :] ** 2) / sigma_cells ** 2)
        self.label_f = sfft.rfft2(label).astype(np.complex64)  # (ny, nxh)
        self.freq_y = sfft.fftfreq(self.ny)
        self.freq_x = sfft.rfftfreq(self.nx)
        herm = np.full(len(self.freq_x), 2.0)
        herm[0] = 1.0
        if self.nx % 2 == 0:
            herm[-1] = 1.0
        self._herm = herm / (self.ny * self.nx)
        self.num = None  # (n, C, ny, nxh) complex
        self.den = None  # (n, ny, nxh)
        self._init_scale()

    # ---- scale filter set-up (DSST §3.2) ----
    def _init_scale(self) -> None:
        p = self.p
        s = np.arange(p.n_scales) - p.n_scales // 2
        self.scale_factors = p.scale_step ** s.astype(np.float64)
        sigma = np.sqrt(p.n_scales) * p.scale_sigma_factor
        self.scale_label_f = sfft.rfft(np.exp(-0.5 * s ** 2 / sigma ** 2)).astype(np.complex64)
        self.scale_window = np.hanning(p.n_scales).astype(np.float32)
        area = self.target_w * self.target_h
        factor = min(1.0, np.sqrt(p.scale_model_max_area_px2 / area))
        c = p.cell_px
        self.scale_model_w = max(2 * c, int(np.floor(self.target_w * factor / c)) * c)
        self.scale_model_h = max(2 * c, int(np.floor(self.target_h * factor / c)) * c)
        self.scale_num = None  # (n, D, nsh)
        self.scale_den = None  # (n, nsh)

    def scale_limits(self, img_w: int, img_h: int) -> tuple[float, float]:
        """Clamped scale range: the scaled target stays >= 5 px and inside the image (DSST's limits)."""
        step = self.p.scale_step
        lo = step ** np.ceil(np.log(max(5.0 / self.target_w, 5.0 / self.target_h)) / np.log(step))
        hi = step ** np.floor(np.log(min(img_w / self.target_w, img_h / self.target_h)) / np.log(step))
        return max(lo, self.p.scale_min), min(hi, self.p.scale_max)

    # ---- samples ----
    def _translation_spectrum(self, img: np.ndarray, pos: np.ndarray, scale: np.ndarray) -> np.ndarray:
        patches = np.stack([extract(img, x, y, self.win_w, self.win_h, s)
                            for (x, y), s in zip(pos, scale)])
        feats = dsst_features(patches, self.p.cell_px) * self.cos_window[None, :, :, None]
        return sfft.rfft2(np.moveaxis(feats, -1, 1), workers=1)  # (n, C, ny, nxh)

    def _training_spectrum(self, img: np.ndarray, pos: np.ndarray, scale: np.ndarray, idx: np.ndarray,
                           detection: Detection | None) -> np.ndarray:
        """Translation spectra at ``pos`` of the points ``idx``: shifted test samples where allowed."""
        if detection is None:
            return self._translation_spectrum(img, pos, scale)
        c = self.p.cell_px
        shift = (pos - detection.sample_pos[idx]) / (c * detection.sample_scale[idx])[:, None]  # (x, y) cells
        # within half a scale step the sample's scale is the point's (the sub-pixel stage refines it continuously)
        same_scale = np.abs(scale / detection.sample_scale[idx] - 1) < 0.5 * (self.p.scale_step - 1)
        reuse = (np.max(np.abs(shift), axis=1) <= self.p.max_sample_shift_cells) & same_scale
        xf = np.empty((len(idx),) + detection.sample_f.shape[1:], detection.sample_f.dtype)
        if reuse.any():
            ramp = np.exp(2j * np.pi * (self.freq_y[None, :, None] * shift[reuse, 1, None, None]
                                        + self.freq_x[None, None, :] * shift[reuse, 0, None, None]))
            xf[reuse] = detection.sample_f[idx[reuse]] * ramp[:, None].astype(np.complex64)
        if not reuse.all():
            xf[~reuse] = self._translation_spectrum(img, pos[~reuse], scale[~reuse])
        return xf

    def _scale_spectrum(self, img: np.ndarray, pos: np.ndarray, scale: np.ndarray) -> np.ndarray:
        feats = fhog(self._scale_samples(img, pos, scale), self.p.cell_px)
        feats = feats.reshape(len(pos), self.p.n_scales, -1) * self.scale_window[None, :, None]
        return sfft.rfft(np.swapaxes(feats, 1, 2), axis=-1, workers=1)  # (n, D, nsh)

    def _scale_samples(self, img: np.ndarray, pos: np.ndarray, scale: np.ndarray) -> np.ndarray:
        """The target window at each point's 33 scales, resampled to the scale model size: (n · 33, mh, mw).

        Sample (i, j) of scale factor ``a_k`` lies at ``(j − (mw − 1)/2) w s a_k / mw + x`` (and likewise in y),
        i.e. the window ``w s a_k`` resized to ``mw`` (bilinear, replicated borders). The paper's code floors
        the window to whole pixels before resizing, which makes the scale steps uneven for small targets;
        here they are exact, and one ``cv2.remap`` per point samples all 33 (the per-scale crop and resize
        calls cost more than the features)."""
        mw, mh = self.scale_model_w, self.scale_model_h
        gx = np.arange(mw) - (mw - 1) / 2.0
        gy = np.arange(mh) - (mh - 1) / 2.0
        shape = (self.p.n_scales * mh, mw)
        out = np.empty((len(pos), self.p.n_scales, mh, mw), np.float32)
        for k, ((x, y), s) in enumerate(zip(pos, scale)):
            a = (s * self.scale_factors)[:, None, None]
            map_x = np.broadcast_to(x + a * (gx * (self.target_w / mw)), (self.p.n_scales, mh, mw))
            map_y = np.broadcast_to(y + a * (gy[:, None] * (self.target_h / mh)), (self.p.n_scales, mh, mw))
            out[k] = cv2.remap(img, map_x.astype(np.float32).reshape(shape), map_y.astype(np.float32).reshape(shape),
                               cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(self.p.n_scales, mh, mw)
        return out.reshape(-1, mh, mw)

    # ---- learning ----
    def train(self, img: np.ndarray, pos: np.ndarray, scale: np.ndarray, which: np.ndarray | None = None,
              first: bool = False, scale_sample: tuple[np.ndarray, np.ndarray] | None = None,
              train_scale: bool = True, detection: Detection | None = None,
              rate: np.ndarray | None = None) -> None:
        """Update the filters of the points ``which`` (bool mask) from samples at ``pos``/``scale``.

        ``rate``: per point (all n), a factor 0..1 on the learning rate (the tracker's confidence weight).

        ``detection``: this frame's :meth:`detect`, whose test samples are shifted to ``pos``
        (class docstring) where the point moved little and kept its scale.

        ``scale_sample``: the scale spectra (all n points) that :meth:`detect_scale` just
        computed, reused for the points whose scale did not change (``reuse`` mask in
        ``scale_sample[1]``) instead of sampling the 33 scales again (they differ only by the
        sub-pixel refinement of the centre); halves the cost of the scale filter.
        ``train_scale`` False: translation filter only (frames without a scale estimate).
        """
        idx = np.arange(self.n) if which is None else np.flatnonzero(which)
        if idx.size == 0:
            return
        xf = self._training_spectrum(img, pos[idx], scale[idx], idx, detection)
        num = np.conj(self.label_f)[None, None] * xf
        den = np.sum(np.real(xf * np.conj(xf)), axis=1)
        lr = np.full(idx.size, 1.0 if first else self.p.learning_rate)
        if rate is not None and not first:
            lr *= np.asarray(rate, float)[idx]
        lr = lr.astype(np.float32)[:, None, None]
        if self.num is None:
            self.num = np.zeros((self.n,) + num.shape[1:], num.dtype)
            self.den = np.zeros((self.n,) + den.shape[1:], np.float32)
        self.num[idx] = (1 - lr[:, None]) * self.num[idx] + lr[:, None] * num
        self.den[idx] = (1 - lr) * self.den[idx] + lr * den
        lr = lr[self.scale_mask[idx]]
        idx = idx[self.scale_mask[idx]]
        if not (self.p.estimate_scale and train_scale) or idx.size == 0:
            return
        if scale_sample is None:
            sf = self._scale_spectrum(img, pos[idx], scale[idx])
        else:
            spectra, reuse = scale_sample
            sf = spectra[idx].copy()
            fresh = ~reuse[idx]
            if fresh.any():
                sf[fresh] = self._scale_spectrum(img, pos[idx][fresh], scale[idx][fresh])
        snum = np.conj(self.scale_label_f)[None, None] * sf
        sden = np.sum(np.real(sf * np.conj(sf)), axis=1)
        if self.scale_num is None:
            self.scale_num = np.zeros((self.n,) + snum.shape[1:], snum.dtype)
            self.scale_den = np.zeros((self.n,) + sden.shape[1:], np.float32)
        lr = lr[:, 0]  # (k, 1): over the scale spectra's last axis
        self.scale_num[idx] = (1 - lr[:, None]) * self.scale_num[idx] + lr[:, None] * snum
        self.scale_den[idx] = (1 - lr) * self.scale_den[idx] + lr * sden

    # ---- detection ----
    def detect(self, img: np.ndarray, pos: np.ndarray, scale: np.ndarray) -> Detection:
        """Translation of every point relative to ``pos`` (windows of size win * scale)."""
        zf = self._translation_spectrum(img, pos, scale)
        return self._locate(zf, np.conj(self.num), self.den, pos, scale)

    def search(self, img: np.ndarray, i: int, centres: np.ndarray, scale: float) -> Detection:
        """Point ``i``'s filter applied at several window centres (m, 2) (re-acquisition of a lost point);
        the displacements are from each window's centre."""
        m = len(centres)
        zf = self._translation_spectrum(img, centres, np.full(m, scale))
        return self._locate(zf, np.conj(self.num[i:i + 1]), self.den[i:i + 1], centres, np.full(m, scale))

    def _locate(self, zf: np.ndarray, num_conj: np.ndarray, den: np.ndarray, pos: np.ndarray,
                scale: np.ndarray) -> Detection:
        """Continuous response peaks of test spectra ``zf`` (m, C, ny, nxh) for filters (m or 1, ...)."""
        resp_f = np.sum(num_conj * zf, axis=1) / (den + self.p.lambda_reg)  # (m, ny, nxh)
        c = self.p.cell_px
        n = len(zf)
        fine = self._upsample(resp_f)  # (m, win_h, win_w) pixel-grid response
        flat = fine.reshape(n, -1)
        peak_idx = np.argmax(flat, axis=1)
        iy, ix = np.unravel_index(peak_idx, fine.shape[1:])
        start = np.stack([iy / c, ix / c], axis=1)
        u = newton_peak(resp_f * self._herm[None, None, :], self.freq_y, self.freq_x, start)
        # displacement in cells from the label centre, wrapped to the circular range
        d = u - self.u0[None, :]
        period = np.array([self.ny, self.nx], float)
        d = (d + period / 2) % period - period / 2
        psr, apce = _psr_apce(fine, iy, ix, self.p.psr_exclusion_px)
        return Detection(dx_px=d[:, 1] * c * scale, dy_px=d[:, 0] * c * scale, psr=psr, apce=apce,
                         sample_f=zf, sample_pos=np.array(pos, float), sample_scale=np.array(scale, float))

    def _upsample(self, resp_f: np.ndarray) -> np.ndarray:
        """Band-limited interpolation of the cell-grid responses onto the pixel grid."""
        n, ny, nxh = resp_f.shape
        pad = np.zeros((n, self.win_h, self.win_w // 2 + 1), resp_f.dtype)
        top = (ny + 1) // 2
        pad[:, :top, :nxh] = resp_f[:, :top]
        pad[:, self.win_h - (ny - top):, :nxh] = resp_f[:, top:]
        return sfft.irfft2(pad, s=(self.win_h, self.win_w), workers=1)

    def detect_scale(self, img: np.ndarray, pos: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Best scale factor (one of ``scale_factors``; 1 outside ``scale_mask``) relative to ``scale``
        for each point, and the scale spectra (None if no point runs the scale filter)."""
        factor = np.ones(self.n)
        idx = np.flatnonzero(self.scale_mask)
        if idx.size == 0:
            return factor, None
        sf_idx = self._scale_spectrum(img, pos[idx], scale[idx])
        resp = sfft.irfft(np.sum(np.conj(self.scale_num[idx]) * sf_idx, axis=1)
                          / (self.scale_den[idx] + self.p.lambda_reg), n=self.p.n_scales, axis=-1)
        factor[idx] = self.scale_factors[np.argmax(resp, axis=1)]
        sf = np.zeros((self.n,) + sf_idx.shape[1:], sf_idx.dtype)
        sf[idx] = sf_idx
        return factor, sf


def _psr_apce(resp: np.ndarray, iy: np.ndarray, ix: np.ndarray, excl: int) -> tuple[np.ndarray, np.ndarray]:
    """PSR = (max − μ_side)/σ_side (Bolme et al. CVPR 2010), APCE = |max − min|² / mean((r − min)²).

    The sidelobe is the response without the (2 excl + 1)² window around the peak
    (wrapped, as the response is circular); its moments come from the sums over
    the whole response minus those over the window, in float64.
    """
    n, h, w = resp.shape
    r = resp.reshape(n, -1).astype(np.float64)
    ry = (iy[:, None] + np.arange(-excl, excl + 1)[None, :]) % h
    rx = (ix[:, None] + np.arange(-excl, excl + 1)[None, :]) % w
    win = resp[np.arange(n)[:, None, None], ry[:, :, None], rx[:, None, :]].reshape(n, -1).astype(np.float64)
    n_side = r.shape[1] - win.shape[1]
    mean = (r.sum(axis=1) - win.sum(axis=1)) / n_side
    var = np.maximum((np.einsum("ij,ij->i", r, r) - np.einsum("ij,ij->i", win, win)) / n_side - mean ** 2, 0.0)
    peak = resp[np.arange(n), iy, ix].astype(np.float64)
    psr = (peak - mean) / np.maximum(np.sqrt(var), 1e-12)
    rmin = r.min(axis=1)
    apce = (peak - rmin) ** 2 / np.maximum(np.mean((r - rmin[:, None]) ** 2, axis=1), 1e-30)
    return psr, apce

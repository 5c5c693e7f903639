"""Monitoring points proposed from the first seconds of a session.

Shi–Tomasi corners [1]_ followed by pyramidal Lucas–Kanade and grouped by RANSAC into
rigid layers (homography per frame); each frame warped back onto the first per layer
gives the de-trended temporal variance ``D`` less the white noise, and ``D/|∇I|`` the RMS
motion across an edge (px). The blade is the largest region oscillating against every
layer; blade points along its span, fixed points on the structure's layer
(:func:`propose_points`).

.. [1] J. Shi and C. Tomasi, "Good features to track", CVPR 1994.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from bladevib_ros.core.types import PointsConfig, PointSpec


@dataclass(frozen=True)
class ProposalParams:
    blade_points: int = 5
    blade_size_px: int = 32
    fixed_size_px: int = 48
    max_corners: int = 1500
    corner_spacing_px: int = 8
    lk_window_px: int = 21
    fb_px: float = 0.5  # forward-backward LK error of a good corner track
    layer_px: float = 1.0  # RMS residual from a layer's similarity of a corner that moves with it (RANSAC)
    rigid_px: float = 0.3  # ... from its homography: a fixed point's largest residual RMS
    min_layer_corners: int = 8
    homography_corners: int = 40  # fewer corners in a layer: an affine map per frame instead of a homography
    max_layers: int = 3
    ransac_samples: int = 300
    blur_px: float = 1.5  # σ of the Gaussian blur of the frames whose grey levels show the motion
    min_gradient: float = 4.0  # grey levels per px (Sobel / 8, blurred) below which a pixel is no edge  # grey levels per px (Sobel / 8) below which a pixel is no edge
    moving_floor_px: float = 0.3  # RMS motion across an edge below which it is not measurably moving
    fixed_min_ratio: float = 0.25  # structure-tensor λmin/λmax of a fixed template (the tracker's edges: < 0.1)
    vibrating_share: float = 0.2  # RMS share of a layer's relative motion not common to its corners: it vibrates
    min_motion_share: float = 0.4  # of the blade's largest motion (99th percentile): ρ 0.976 at 30 % in clutter
    edge_alignment: float = 0.8  # |n·a| of a blade edge: its normal within ~37° of the motion direction
    border_margin_px: int = 24  # kept free beyond a template's half size, for the drift to come


@dataclass(frozen=True)
class Proposal:
    points: PointsConfig
    blade_motion_px: np.ndarray  # RMS motion across the edge at each blade point (px), blade order
    drift_px: float  # largest displacement of the image centre by the structure's motion over the frames
    layers: int  # rigid layers found (2: a backdrop moves otherwise than the structure)


def propose_points(frames: list[np.ndarray], params: ProposalParams | None = None) -> Proposal:
    """Points for a session from its first frames (rectified mono8, the first one is the reference).

    Raises ValueError when the frames show no rigid structure or nothing that moves against it.

    1. Rigid layers: RANSAC over whole trajectories groups the corners into rigid layers
       (the structure; a backdrop far behind it moves otherwise, by parallax), each with a
       homography (an affine map for a few corners) per frame, ``H_k``.
    2. What moves: every frame, slightly blurred, is warped back onto the first by each
       layer's ``H_k`` and divided by its global gain (flicker, exposure). A pixel's temporal
       variance after removing a quadratic trend, less the white frame-to-frame noise (half
       the variance of its first differences), gives ``D``. An edge of contrast ``|∇I|`` moved
       by ``d`` changes the grey level by ``∇I·d``, so ``D/|∇I|`` is the RMS motion across the
       edge. A layer whose corners move against the largest one mostly not in common is the
       blade's texture, not a layer. The blade is the largest connected region that
       oscillates against every layer; the structure's layer the one it oscillates least
       against.
    3. Points: in each of ``blade_points`` bins along the span, tip first, where the motion
       is at least ``min_motion_share`` of the tip's, the edge pixel (normal within
       ``edge_alignment`` of the motion) that oscillates most. Fixed points: corners of the
       structure's layer that stay on it (residual RMS ``rigid_px``), textured in 2-D (the
       structure tensor's eigenvalue ratio) and clear of the blade; F1 the strongest, F2
       the farthest good one from F1. ``measure_axis``: the image axis closer to the
       principal direction of the oscillation.
    """
    prm = params or ProposalParams()
    if len(frames) < 8:
        raise ValueError(f"need at least 8 frames to see the motion, got {len(frames)}")
    first = frames[0]
    p0 = _corners(first, prm)
    tracks, ok = _follow(frames, p0, prm)
    keep = ok.all(axis=1)
    layers, members = _layers(p0, tracks, keep, prm, np.random.default_rng(0))
    if not layers:
        raise ValueError(f"too few corners tracked through the first {len(frames)} frames to see the scene's motion")
    rigid = [i for i in range(len(layers))
             if i == 0 or not _vibrates(p0[members[i]], tracks[members[i]], layers[0], prm)]
    # blurred, an edge's grey level stays linear in its motion further: unblurred, a soft blade edge moved by
    # 2 px saturated below a sharp tower edge's fit jitter (bags/demo: the tower's edge was taken for the blade)
    soft = [cv2.GaussianBlur(f.astype(np.float32), (0, 0), prm.blur_px) for f in frames]
    gx, gy = (cv2.Sobel(soft[0], cv2.CV_32F, *d, ksize=3) / 8 for d in ((1, 0), (0, 1)))
    grad = np.hypot(gx, gy)
    edgel = grad >= prm.min_gradient
    oscillation = {i: _oscillation(soft, layers[i]) for i in rigid}
    # against every rigid layer, however few its corners (complex_background: the tower's 8 against the
    # backdrop's 1147; against the backdrop alone the tower's parallax joined the blade)
    blade = _moving_region(edgel, grad, [oscillation[i] for i in rigid], len(frames), prm)
    # the blade rides on the structure (hub, nacelle, tower): against it only the vibration is left, against a
    # backdrop the parallax too
    structure = min(rigid, key=lambda i: float(np.median(oscillation[i][blade] / grad[blade])))
    detrended = oscillation[structure]
    motion_px = np.where(edgel, detrended / np.maximum(grad, 1e-6), 0.0)
    direction = _principal(np.column_stack([gx[blade], gy[blade]]) * detrended[blade, None])
    measure_axis = "x" if abs(direction[0]) >= abs(direction[1]) else "y"
    edge = np.zeros_like(blade)
    edge[blade] = np.abs(np.column_stack([gx[blade], gy[blade]]) @ direction) >= prm.edge_alignment * grad[blade]
    edge &= motion_px >= prm.moving_floor_px
    blade_xy = _blade_points(edge, motion_px, detrended, np.abs(gx * direction[0] + gy * direction[1]), direction, prm)
    resid = _residual(p0, tracks, layers[structure])
    rms = np.sqrt(np.mean(np.sum(resid**2, axis=2), axis=1))
    fixed_xy = _fixed_points(first, p0[keep & (rms <= prm.rigid_px)], blade, prm)
    specs = [PointSpec(f"P{k + 1}", "blade", x, y, prm.blade_size_px, prm.blade_size_px) for k, (x, y) in enumerate(blade_xy)]
    specs += [PointSpec(f"F{k + 1}", "fixed", x, y, prm.fixed_size_px, prm.fixed_size_px) for k, (x, y) in enumerate(fixed_xy)]
    motion = np.array([motion_px[int(y), int(x)] for x, y in blade_xy])
    return Proposal(PointsConfig(points=tuple(specs), measure_axis=measure_axis), motion,
                    _drift(layers[structure], first.shape), len(layers))


def _corners(img: np.ndarray, prm: ProposalParams) -> np.ndarray:
    c = cv2.goodFeaturesToTrack(img, prm.max_corners, 0.01, prm.corner_spacing_px, blockSize=7)
    return np.zeros((0, 2), np.float32) if c is None else c.reshape(-1, 2)


def _follow(frames: list[np.ndarray], p0: np.ndarray, prm: ProposalParams) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, k, 2) of ``p0`` in frames 1.. by LK from the first frame, each started at the last result,
    and whether each is good: found both ways and back within ``fb_px``."""
    win = (prm.lk_window_px, prm.lk_window_px)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.005)
    start = p0.reshape(-1, 1, 2)
    pts, out, ok = start.copy(), [], []
    for img in frames[1:]:
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(frames[0], img, start, pts.copy(), winSize=win, maxLevel=3,
                                              criteria=crit, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        back, st_b, _ = cv2.calcOpticalFlowPyrLK(img, frames[0], nxt, start.copy(), winSize=win, maxLevel=3,
                                                 criteria=crit, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        good = (st[:, 0] == 1) & (st_b[:, 0] == 1) & (np.hypot(*(back - start)[:, 0].T) < prm.fb_px)
        pts = np.where(good[:, None, None], nxt, pts)
        out.append(nxt[:, 0])
        ok.append(good)
    return np.stack(out, axis=1).astype(float), np.stack(ok, axis=1)


def _layers(p0: np.ndarray, tracks: np.ndarray, use: np.ndarray, prm: ProposalParams,
            rng: np.random.Generator) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Rigid layers of the scene, each as its homographies (k, 3, 3) from the first frame to frame k, and
    the indices of each one's corners.

    RANSAC over whole trajectories: two corners ``u, v`` give the similarity
    ``z_k = a_k z_0 + b_k`` of every frame (complex image coordinates,
    ``a_k = (u_k − v_k)/(u_0 − v_0)``, ``b_k = u_k − a_k u_0``); the pair that
    holds the most corners within ``layer_px`` RMS wins. Its corners are then
    fitted by a homography per frame, which also takes the perspective of a
    camera rotation (``f θ x²/f²``: ~1 px at 300 px off centre for 0.7°). The
    next layer is sought among the corners left.
    """
    z0 = p0[:, 0] + 1j * p0[:, 1]
    zk = tracks[..., 0] + 1j * tracks[..., 1]
    left = np.flatnonzero(use)
    layers, members = [], []
    while len(left) >= prm.min_layer_corners and len(layers) < prm.max_layers:
        best = None
        for _ in range(prm.ransac_samples):
            u, v = rng.choice(left, 2, replace=False)
            if abs(z0[u] - z0[v]) < 4 * prm.lk_window_px:
                continue
            a = (zk[u] - zk[v]) / (z0[u] - z0[v])
            b = zk[u] - a * z0[u]
            rms = np.sqrt(np.mean(np.abs(zk[left] - (a[None] * z0[left, None] + b[None])) ** 2, axis=1))
            inl = left[rms < prm.layer_px]
            if best is None or len(inl) > len(best):
                best = inl
        if best is None or len(best) < prm.min_layer_corners:
            break
        layers.append(np.stack([_fit_layer(p0[best], tracks[best, k], prm) for k in range(tracks.shape[1])]))
        members.append(best)
        left = np.setdiff1d(left, best)
    return layers, members


def _fit_layer(src: np.ndarray, dst: np.ndarray, prm: ProposalParams) -> np.ndarray:
    """Least-squares homography of ``src`` onto ``dst``, or an affine map (as a 3 × 3) for fewer than
    ``homography_corners`` corners: a few corners in a strip overfit the perspective terms
    (the structure's edge outside their hull then moves in the layer's own homography)."""
    if len(src) >= prm.homography_corners:
        return cv2.findHomography(src, dst, 0)[0]
    a, *_ = np.linalg.lstsq(np.column_stack([src, np.ones(len(src))]), dst, rcond=None)
    return np.vstack([a.T, [0.0, 0.0, 1.0]])


def _residual(p0: np.ndarray, tracks: np.ndarray, layer: np.ndarray) -> np.ndarray:
    """``p_k − H_k(p_0)`` (n, k, 2) for one layer."""
    h = np.einsum("kij,nj->nki", layer, np.column_stack([p0, np.ones(len(p0))]))
    return tracks - h[..., :2] / h[..., 2:]


def _oscillation(frames: list[np.ndarray], layer: np.ndarray) -> np.ndarray:
    """Per-pixel temporal std (grey levels) of the frames warped onto the first by ``layer`` and
    gain-normalised, after removing a quadratic trend in time (the slow parallax of what is not on the layer)."""
    h, w = frames[0].shape
    n = len(frames)
    t = np.linspace(-1.0, 1.0, n)
    basis = np.linalg.qr(np.column_stack([np.ones(n), t, t * t]))[0]  # orthonormal trend basis
    ref = np.asarray(frames[0], np.float32)
    s2 = np.zeros((h, w), np.float64)
    d2 = np.zeros((h, w), np.float64)
    proj = np.zeros((3, h, w), np.float64)
    before = None
    valid = np.ones((h, w), bool)
    for k, img in enumerate(frames):
        if k == 0:
            g = ref
        else:
            g = cv2.warpPerspective(img, layer[k - 1], (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                    borderValue=0).astype(np.float32)
            valid &= g > 0
            g = g * np.float32(np.median(ref[::8, ::8]) / max(np.median(g[::8, ::8]), 1e-6))
        s2 += g.astype(np.float64) ** 2
        if before is not None:
            d2 += (g - before).astype(np.float64) ** 2
        before = g
        proj += basis[k][:, None, None] * g
    # frame-to-frame noise (sensor, JPEG, the layer's fit) is white: its variance is half that of the first
    # differences, while a mode well below the frame rate hardly adds to them (4 sin²(π f/fs) = 0.29 at fs/12)
    detrended = np.sqrt(np.maximum(s2 - np.sum(proj**2, axis=0) - d2 * n / (2 * (n - 1)), 0) / n)
    return np.where(valid, detrended, 0).astype(np.float32)


def _vibrates(p0: np.ndarray, tracks: np.ndarray, reference: np.ndarray, prm: ProposalParams) -> bool:
    """Whether a layer's corners vibrate rather than sit on a rigid layer at another depth.

    Relative to the ``reference`` layer (the largest), the residual motion
    ``r_n(t)`` of corner n, less its quadratic trend in time, is split into the
    layer's common translation ``u(t) = mean_n r_n(t)`` and the rest. Parallax
    between rigid layers is nearly a common translation; a cantilever's motion
    grows from its root to its tip, so much of it is not common
    (scene ideal: a textured blade's corners formed a layer, 49 % not common;
    complex_background's tower against its backdrop: 4 %).
    """
    r = _residual(p0, tracks, reference)
    n = r.shape[1]
    t = np.linspace(-1.0, 1.0, n)
    basis = np.linalg.qr(np.column_stack([np.ones(n), t, t * t]))[0]
    r = r - np.einsum("kb,nbc->nkc", basis, np.einsum("kb,nkc->nbc", basis, r))
    common = r.mean(axis=0)
    total = float(np.sum(r**2))
    return total > 0 and float(np.sum((r - common) ** 2)) > prm.vibrating_share**2 * total


def _moving_region(edgel: np.ndarray, grad: np.ndarray, oscillations: list[np.ndarray], n_frames: int,
                   prm: ProposalParams) -> np.ndarray:
    """The blade: the largest connected group of edge pixels that oscillate against every one of the layers."""
    against_all = np.min(oscillations, axis=0)
    moves = edgel & (against_all >= prm.moving_floor_px * grad)
    blade = _largest_region(moves, np.where(moves, against_all / np.maximum(grad, 1e-6), 0), 2 * prm.blade_size_px)
    if blade.sum() < 10:
        raise ValueError(f"nothing moves measurably (>= {prm.moving_floor_px} px RMS) in the first {n_frames} frames")
    return blade


def _largest_region(mask: np.ndarray, weight: np.ndarray, reach_px: int) -> np.ndarray:
    """The pixels of ``mask`` in its connected group (within ``reach_px``) of largest total ``weight``."""
    grown = cv2.dilate(mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (reach_px, reach_px)))
    _, labels = cv2.connectedComponents(grown)
    total = np.bincount(labels[mask], weights=weight[mask], minlength=labels.max() + 1)
    if total.size == 0:
        return mask
    return mask & (labels == int(np.argmax(total)))


def _principal(v: np.ndarray) -> np.ndarray:
    """Unit principal direction of the rows of ``v``."""
    w, vec = np.linalg.eigh(v.T @ v)
    return vec[:, np.argmax(w)]


def _drift(layer: np.ndarray, shape: tuple[int, int]) -> float:
    """Largest displacement (px) of the image centre under a layer's motion."""
    c = np.array([[(shape[1] - 1) / 2, (shape[0] - 1) / 2]])
    return float(np.max(np.hypot(*_residual(c, np.broadcast_to(c[:, None], (1, len(layer), 2)), layer)[0].T)))


def _inside(xy: np.ndarray, size: int, shape: tuple[int, int], margin: int) -> np.ndarray:
    half = size / 2 + margin
    return (xy[:, 0] >= half) & (xy[:, 0] <= shape[1] - 1 - half) & (xy[:, 1] >= half) & (xy[:, 1] <= shape[0] - 1 - half)


def _blade_points(edge: np.ndarray, motion_px: np.ndarray, detrended: np.ndarray, contrast: np.ndarray,
                  direction: np.ndarray, prm: ProposalParams) -> list[tuple[float, float]]:
    """(x, y) of the blade points, tip first: the stretch of span where the motion is a fair share of the tip's
    is cut into bins, and in each the edge pixel that oscillates most (contrast times motion) is taken.

    The span runs along the principal axis of the edge pixels; the tip is the
    end that moves most; points are at least a template apart.
    """
    ys, xs = np.nonzero(edge)
    xy = np.column_stack([xs, ys]).astype(float)
    inside = _inside(xy, prm.blade_size_px, edge.shape, prm.border_margin_px)
    ys, xs, xy = ys[inside], xs[inside], xy[inside]
    m, d = motion_px[ys, xs], detrended[ys, xs]
    if len(xy) == 0:
        raise ValueError("the moving structure shows no edge across its motion inside the image")
    # towards the root the motion fades into the tracker's noise: only where it is a fair share of the tip's
    fair = m >= prm.min_motion_share * np.percentile(m, 99)
    axis = _principal(xy - xy.mean(axis=0))
    t = (xy - xy.mean(axis=0)) @ axis
    if np.corrcoef(t, m)[0, 1] < 0:
        t = -t  # t grows towards the tip
    # a template over the edge's end (the tip) holds the end's edge too: at least half a template inside
    half = prm.blade_size_px / 2
    lo, hi = max(float(t[fair].min()), float(t.min()) + half), min(float(t[fair].max()), float(t.max()) - half)
    if hi < lo:
        lo = hi = 0.5 * (lo + hi)
    bins = min(prm.blade_points, max(1, int((hi - lo) // prm.blade_size_px)))
    limits = np.linspace(hi, lo, bins + 1)
    chosen: list[tuple[float, float]] = []
    for top, bottom in zip(limits[:-1], limits[1:]):
        sel = np.flatnonzero((t <= top) & (t >= bottom) & fair)
        sel = [i for i in sel if all(np.hypot(*(xy[i] - c)) >= prm.blade_size_px for c in chosen)]
        if sel:
            i = max(sel, key=lambda j: d[j])
            chosen.append(_on_ridge(xy[i], contrast, direction, prm.blade_size_px // 4, 2 * prm.blur_px + 1))
    return chosen


def _on_ridge(xy: np.ndarray, contrast: np.ndarray, direction: np.ndarray, reach_px: int,
             profile_px: float) -> tuple[float, float]:
    """``xy``, or the pixel of largest ``contrast`` (across the motion) within ``reach_px`` along ``direction``
    when that is more than ``profile_px`` away (``xy`` is then off the edge's blurred profile).

    Beside an edge in front of a textured backdrop, the pixels the edge covers and uncovers oscillate as
    much as the edge (complex_background: 8 px out, on the backdrop, ρ 0.005); the edge is the contrast
    ridge. On the profile the pixel that oscillates most is kept (dev_illumination_clutter: moved 1-3 px
    onto the ridge, ρ fell from 0.9965 to 0.989 towards the root).
    """
    steps = np.arange(-reach_px, reach_px + 1)[:, None] * direction[None, :]
    cand = np.rint(xy[None, :] + steps).astype(int)
    h, w = contrast.shape
    cand = cand[(cand[:, 0] >= 0) & (cand[:, 0] < w) & (cand[:, 1] >= 0) & (cand[:, 1] < h)]
    best = cand[int(np.argmax(contrast[cand[:, 1], cand[:, 0]]))]
    if np.hypot(*(best - xy)) <= profile_px:
        return float(xy[0]), float(xy[1])
    return float(best[0]), float(best[1])


def _fixed_points(img: np.ndarray, corners: np.ndarray, blade: np.ndarray,
                  prm: ProposalParams) -> list[tuple[float, float]]:
    """F1: the textured static corner with the strongest template; F2: the farthest good one from F1."""
    size = prm.fixed_size_px
    lam_min, ratio = _template_texture(img, size)
    near_blade = cv2.dilate(blade.astype(np.uint8), np.ones((size + 1, size + 1), np.uint8)) > 0
    ix, iy = corners[:, 0].astype(int), corners[:, 1].astype(int)
    good = ~near_blade[iy, ix] & (ratio[iy, ix] >= prm.fixed_min_ratio) & _inside(corners, size, img.shape, prm.border_margin_px)
    cand, strength = corners[good], lam_min[iy[good], ix[good]]
    if len(cand) == 0:
        return []
    f1 = int(np.argmax(strength))
    dist = np.hypot(*(cand - cand[f1]).T)
    far = np.flatnonzero((strength >= 0.25 * strength[f1]) & (dist >= 3 * size))
    out = [tuple(map(float, cand[f1]))]
    if len(far):
        out.append(tuple(map(float, cand[far[np.argmax(dist[far])]])))
    return out


def _template_texture(img: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Smallest eigenvalue and eigenvalue ratio of the structure tensor summed over a size × size window."""
    f = img.astype(np.float32) / 255
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3)
    sxx, syy, sxy = (cv2.boxFilter(a, -1, (size, size)) for a in (gx * gx, gy * gy, gx * gy))
    half_tr, root = (sxx + syy) / 2, np.sqrt(((sxx - syy) / 2) ** 2 + sxy**2)
    return half_tr - root, (half_tr - root) / np.maximum(half_tr + root, 1e-12)

"""Image stabilisation on the fixed points: the warp that maps each frame onto the first.

Per frame i the fixed points tracked by :func:`bladevib_ros.pipeline.track_bag` give the
similarity T_i of :func:`~bladevib_ros.core.similarity.fit_similarity` (Eq. 1 generalised;
a translation with one fixed point) with T_i(F_i) = F_0 (px). Warping frame i by T_i keeps
points.yaml valid in every frame. A frame without fixed points keeps the last warp
(:attr:`Stabilisation.held`). The translation is the measured one (in the magnified band the
drift the fixed points see is larger than the tracker's noise); rotation and scale may be
low-passed (:func:`stabilise`'s ``slow_hz``, :func:`slow_sos`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from bladevib_ros.core.magnify import PASS_DB, STOP_DB
from bladevib_ros.core.similarity import Similarity, fit_similarity
from bladevib_ros.core.types import PointsConfig, TrackFrame
from bladevib_ros.core.zero_phase import decay_samples

SMOOTH_MIN_FRAMES = 15  # fewer frames than this are not low-passed (the padding would be most of them)
ANCHOR_SCALE = 4.0  # an anchor window is this many times a fixed point's template (half its way to the blade at most)


@dataclass
class Stabilisation:
    warps: dict[int, np.ndarray]  # stamp_ns -> 2x3 affine matrix, frame i pixels -> first-frame pixels
    held: int  # frames without a fixed point: the previous warp was kept
    fixed_points: int  # 0: nothing to stabilise on (identity warps)


def affine_of(sim: Similarity) -> np.ndarray:
    """The 2x3 matrix of p -> pivot + s R (p - pivot) + t."""
    c = np.asarray(sim.pivot, float)
    a = sim.scale * np.array([[np.cos(sim.angle_rad), -np.sin(sim.angle_rad)],
                              [np.sin(sim.angle_rad), np.cos(sim.angle_rad)]])
    t = c + np.array([sim.tx_px, sim.ty_px]) - a @ c
    return np.hstack([a, t[:, None]])


def anchor_windows(points: PointsConfig, scale: float = ANCHOR_SCALE) -> list[tuple[float, float, float]]:
    """The magnifier's anchors (x_px, y_px, half_px): about each fixed point, ``scale`` times its template,
    at most half the way to the nearest blade point (max-norm), so that no blade motion counts.

    The stabilised video's in-band motion at the fixed points is their tracker's noise, put in by
    the warp's translation; the magnifier measures it over these windows and keeps it out
    (:class:`~bladevib_ros.core.magnify.AnchorMotion`). Over the template alone the magnifier's own
    noise there is as large as what it takes out, and both are magnified at every blade point
    (an error common to all points); over four times the template, with the texture about the
    point, much less of it (docs/bench/amplify.md).
    """
    blade = np.array([[p.x, p.y] for p in points.blade]).reshape(-1, 2)
    out = []
    for p in points.fixed:
        half = scale * 0.5 * max(p.width_px, p.height_px)
        if len(blade):
            half = min(half, 0.5 * float(np.abs(blade - [p.x, p.y]).max(axis=1).min()))
        out.append((p.x, p.y, max(half, 0.5 * max(p.width_px, p.height_px))))
    return out


def slow_sos(pass_hz: float, stop_hz: float, fps: float) -> np.ndarray:
    """The lowest-order Butterworth low-pass H with |H|^2 within PASS_DB of 1 below ``pass_hz`` and below
    STOP_DB beyond ``stop_hz`` (the magnifier's rule, :meth:`~bladevib_ros.core.magnify.MagnifyParams.sos`)."""
    order, wn = signal.buttord(pass_hz, stop_hz, PASS_DB, STOP_DB, fs=fps)
    return signal.butter(order, wn, fs=fps, output="sos")


def stabilise(tracks: list[TrackFrame], points: PointsConfig, outlier_px: float = 1.0,
              slow_hz: tuple[float, float] | None = None, fps: float | None = None) -> Stabilisation:
    """Per-frame warps onto the first frame from the tracked fixed points.

    ``slow_hz`` = (pass, stop) (with ``fps``): log scale and rotation low-passed, flat below pass,
    gone beyond stop (:func:`slow_sos`, forward-backward). Taken from fixed points a few hundred
    pixels apart, their frame-to-frame part is the points' tracker noise over that distance, which
    the warp puts on the blade by the lever arm (on the ``ideal`` scene 0.011-0.013 px in a 9-14 Hz
    band, a sixth of the blade's motion). Flat to the pass edge because a hard-mounted camera's roll
    and range jitter reaches it: a gentler low-pass would leave part of that real motion in the
    stabilised video (docs/bench/amplify.md).
    """
    fixed = np.array([i for i, p in enumerate(points.points) if p.is_fixed], int)
    identity = affine_of(Similarity.identity())
    if len(fixed) == 0 or not tracks:
        return Stabilisation({t.stamp_ns: identity for t in tracks}, 0, 0)
    first = tracks[0]
    spec = np.array([[points.points[i].x, points.points[i].y] for i in fixed])
    ref = np.where(first.valid[fixed, None], np.column_stack([first.x[fixed], first.y[fixed]]), spec)
    pivot = ref.mean(axis=0)
    params, held, last = [], 0, np.zeros(4)
    for tr in tracks:
        pts = np.column_stack([tr.x[fixed], tr.y[fixed]])
        ok = tr.valid[fixed] & np.isfinite(pts).all(axis=1)
        if ok.any():
            sim = fit_similarity(pts[ok], ref[ok], pivot=pivot, outlier_px=outlier_px).transform
            last = np.array([np.log(sim.scale), sim.angle_rad, sim.tx_px, sim.ty_px])
        else:
            held += 1
        params.append(last)
    x = np.array(params)
    if slow_hz is not None and len(x) > SMOOTH_MIN_FRAMES:
        sos = slow_sos(*slow_hz, fps)
        # padded over the filter's impulse response (sosfiltfilt's default, 3 x its order, is shorter)
        x[:, :2] = signal.sosfiltfilt(sos, x[:, :2], axis=0, padlen=min(decay_samples(sos), len(x) - 1))
    warps = {tr.stamp_ns: affine_of(Similarity(float(np.exp(v[0])), v[1], v[2], v[3], (pivot[0], pivot[1])))
             for tr, v in zip(tracks, x)}
    return Stabilisation(warps, held, len(fixed))

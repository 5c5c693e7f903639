"""Tracking benchmark: sub-pixel accuracy, drift, robustness and speed, with baselines in the same run.

Truth: real sequences with boxes (``tracking_dev``, :mod:`bladevib_ros.bench.otb`) against
CSRT/KCF; the dev sessions (:mod:`bladevib_ros.bench.dev_truth`); real texture moved by
exact Fourier fractional shifts; pyidi's ``subpixel_synthetic`` frames; a static noisy
scene (drift); a synthetic blade over moving clutter with an illumination ramp and the
simulator's sessions; speed at 720p for 1–50 points on one thread against
:mod:`bladevib_ros.core.baselines`. Positions in px.

Run ``python -m bladevib_ros.bench.tracking [--quick]``; writes docs/bench/tracking.md.
"""
from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

import cv2
import numpy as np

from bladevib_ros.bench import otb
from bladevib_ros.core.baselines import HSVMatch, NCCMatch, OpenCVTracker, PyramidalLK, opencv_available
from bladevib_ros.core.metrics import match_stamps
from bladevib_ros.core.subpixel import ReferenceTemplate
from bladevib_ros.core.tracker import MultiPointTracker, TrackerParams
from bladevib_ros.io.points import parse_points

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data"
FORK = SHARED / "tuning_fork_64hz_500fps" / "tuning_hz64_fps500_50-1_640x420.mp4"
SUBPIXEL = SHARED / "subpixel_synthetic"
TEXTURED = [(305.0, 110.0), (365.0, 110.0)]  # the fork's knobs
EDGES = [(306.0, 300.0), (354.0, 300.0)]  # the fork's tines: vertical edges, x observable


# ---------------------------------------------------------------------------------------------
# data
def fork_frame() -> np.ndarray:
    ok, frame = cv2.VideoCapture(str(FORK)).read()
    if not ok:
        raise FileNotFoundError(f"cannot read {FORK}")
    return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY).astype(np.float64)


def fourier_shift(img: np.ndarray, dx: float, dy: float) -> np.ndarray:
    f = np.fft.fft2(img)
    fy = np.fft.fftfreq(img.shape[0])[:, None]
    fx = np.fft.fftfreq(img.shape[1])[None, :]
    return np.real(np.fft.ifft2(f * np.exp(-2j * np.pi * (fx * dx + fy * dy))))


def degrade(img: np.ndarray, rng, noise_dn: float, jpeg_quality: int | None) -> np.ndarray:
    out = np.clip(img + rng.normal(0, noise_dn, img.shape), 0, 255).round().astype(np.uint8)
    if jpeg_quality:
        out = cv2.imdecode(cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])[1], cv2.IMREAD_GRAYSCALE)
    return out


def points(xy, size=32):
    return parse_points({"points": [{"id": f"P{i + 1}", "x": float(x), "y": float(y), "size": size}
                                    for i, (x, y) in enumerate(xy)]})


# ---------------------------------------------------------------------------------------------
# methods
class Ours:
    def __init__(self, params: TrackerParams | None = None, name: str = "**DSST + reference LK (ours)**"):
        self.params, self.name = params, name

    def init(self, img, pts):
        self.tr = MultiPointTracker(pts, self.params)
        self.tr.update(img, 0)
        self.k = 0

    def update(self, img):
        self.k += 1
        f = self.tr.update(img, self.k)
        return np.stack([f.x, f.y], axis=1), f.valid


DSST_ALONE = TrackerParams(refine=False, scale_interval_frames=1)  # the published DSST: no LK, its scale filter every frame


def methods(include_dsst_only: bool = True) -> list:
    out = [Ours()]
    if include_dsst_only:
        out.append(Ours(DSST_ALONE, "DSST alone (continuous peak, no reference LK)"))
    out += [NCCMatch(), PyramidalLK(), HSVMatch()]
    out += [OpenCVTracker(k) for k in ("CSRT", "KCF") if opencv_available(k)]
    return out


def track_with(method, frames: list[np.ndarray], pts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions [T, n, 2] (frame 0 = init), valid [T, n], CPU seconds of each update [T-1]."""
    method.init(frames[0], pts)
    xy = [np.array([[p.x, p.y] for p in pts.points])]
    valid = [np.ones(len(pts.points), bool)]
    cpu = []
    for f in frames[1:]:
        t0 = time.thread_time()
        p, v = method.update(f)
        cpu.append(time.thread_time() - t0)
        xy.append(p)
        valid.append(v)
    return np.array(xy), np.array(valid), np.array(cpu)


def _as_input(method, img_float: np.ndarray) -> np.ndarray:
    """Noise-free float frames for the methods that take float, exact 8-bit rounding otherwise."""
    if isinstance(method, (Ours, NCCMatch)):
        return (img_float / 255).astype(np.float32) if isinstance(method, Ours) else img_float.astype(np.float32)
    return np.clip(img_float, 0, 255).round().astype(np.uint8)


# ---------------------------------------------------------------------------------------------
# sections
def subpixel_section(quick: bool) -> str:
    rng = np.random.default_rng(5)
    base = fork_frame()
    n = 15 if quick else 40
    shifts = np.vstack([[0.0, 0.0], rng.uniform(-1.5, 1.5, (n, 2))])
    clean = [fourier_shift(base, *d) for d in shifts]
    noisy = [degrade(c, np.random.default_rng(100 + i), 2.0, 90) for i, c in enumerate(clean)]
    ref = [ReferenceTemplate((base / 255).astype(np.float32), x, y, 32, 32) for x, y in EDGES]
    normals = np.array([r.edge_normal for r in ref])  # [k, 2], the well-conditioned direction
    rows = ["| method | textured, noise-free | textured, noise 2 DN + JPEG q90 | edge (across), noise-free "
            "| edge (across), noise + JPEG | lost point-frames |", "|---|---|---|---|---|---|"]
    for m in methods():
        cells, lost = [], 0
        for xy0, across_only in ((TEXTURED, False), (EDGES, True)):
            pts = points(xy0)
            truth = np.array(xy0)[None] + shifts[:, None, :]
            for frames in ([_as_input(m, c) for c in clean], noisy):
                xy, valid, _ = track_with(m, frames, pts)
                err = (xy - truth)[1:]
                err = np.sum(err * normals[None], axis=-1) if across_only else err
                lost += int((~valid[1:]).sum())
                cells.append(np.sqrt(np.mean(err ** 2)))
        rows.append(f"| {m.name} | " + " | ".join(f"{c:.4f}" for c in cells) + f" | {lost} |")
    return ("## Sub-pixel accuracy on real texture (RMS error, px)\n\n"
            f"First frame of the real tuning-fork video; {n} frames, each an exact Fourier translation by a "
            "random (dx, dy) in ±1.5 px of the first (each frame jumps, so frame-to-frame methods accumulate). "
            "Textured: the two knobs (32 px templates); edge: the two tines (near-vertical edges), error "
            "across the edge only (along the edge normal of the first-frame template, for every method) — "
            "along it nothing is observable and ours, tracking the tines without a textured point, holds the first-frame value (with textured points it predicts it from them: simulator sessions below). "
            "Noise-free: float frames for the methods that take float (ours, NCC), exact rounding to 8 bit "
            "for the others; noisy: Gaussian 2 DN then JPEG quality 90 for all. "
            "Targets: ≤ 0.01 px noise-free, ≤ 0.03 px with noise + JPEG.\n\n" + "\n".join(rows) + "\n")


def fourier_translation_fit(first: np.ndarray, frames: list[np.ndarray], border_px: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """The exact band-limited translation of ``first`` that best fits each frame (least squares over the image less
    ``border_px``, where the FFT's wrap-around is): (n, 2) (dx, dy) px and each fit's residual RMS over the RMS of
    the frame's change from ``first`` (0 for a frame that is such a translation; NaN for ``first`` itself)."""
    from scipy.optimize import least_squares

    spec = np.fft.fft2(first)
    fy = np.fft.fftfreq(first.shape[0])[:, None]
    fx = np.fft.fftfreq(first.shape[1])[None, :]
    inner = (slice(border_px, -border_px), slice(border_px, -border_px))

    def residual(d, img):
        moved = np.real(np.fft.ifft2(spec * np.exp(-2j * np.pi * (fx * d[0] + fy * d[1]))))
        return (moved - img)[inner].ravel()

    shifts, ratio = [], []
    for img in frames:
        fit = least_squares(residual, [0.0, 0.0], args=(img,), x_scale=0.01)
        change = np.sqrt(np.mean((img - first)[inner] ** 2))
        shifts.append(fit.x)
        ratio.append(np.sqrt(np.mean(fit.fun ** 2)) / change if change > 0 else np.nan)
    return np.array(shifts), np.array(ratio)


def pyidi_section() -> str:
    imgs = [cv2.imread(str(SUBPIXEL / f"data_synthetic_img_{i}.png"), cv2.IMREAD_UNCHANGED) for i in range(10)]
    gt = np.load(SUBPIXEL / "data_synthetic_generated.npy")[1:, :10].T  # [10, (x, y)]
    xy0 = [(x, y) for x in (40, 104, 168, 216) for y in (40, 88)]
    pts = points(xy0)
    xy, valid, _ = track_with(Ours(), [i.astype(np.float32) / 4096 for i in imgs], pts)
    d = xy - xy[0]
    err = d - gt[:, None, :]
    gain = np.polyfit(gt[:, 0], d[..., 0].mean(axis=1), 1)[0]
    # the estimator this data set was made for: one linear step with centred-difference gradients
    a = imgs[0].astype(float)
    gy, gx = np.gradient(a)
    jac = np.stack([gx.ravel(), gy.ravel()], axis=1)
    lin = np.array([-np.linalg.lstsq(jac, (im.astype(float) - a).ravel(), rcond=None)[0] for im in imgs])
    lin_err = lin - gt
    fou, misfit = fourier_translation_fit(a, [im.astype(float) for im in imgs])
    fou_err = fou - gt

    def row(name, e, est):
        return (f"| {name} | {np.sqrt(np.mean(e[..., 0] ** 2)):.4f} | {np.sqrt(np.mean(e[..., 1] ** 2)):.4f} | "
                f"{np.polyfit(gt[:, 0], est, 1)[0]:.3f} |")
    return ("## pyidi synthetic sub-pixel frames (`subpixel_synthetic`)\n\n"
            "10 frames 256x128, 12-bit, imposed motion 0.01–0.1 px (columns 0–9 of the truth); 8 points "
            "(32 px) on the grid of squares. Truth relative to frame 0.\n\n"
            "| estimator | RMS x, px | RMS y, px | gain dx_measured / dx_true |\n|---|---|---|---|\n"
            + row(f"ours (valid {valid.mean():.0%})", err, d[..., 0].mean(axis=1)) + "\n"
            + row("exact Fourier translation of frame 0, least squares, whole image", fou_err, fou[:, 0]) + "\n"
            + row("one-step linear gradient (np.gradient), whole image", lin_err, lin[:, 0]) + "\n\n"
            "Frame 0 holds 7 grey levels (hard-edged squares, half-level edge pixels); the later frames are not a "
            "translation of it: the best exact (Fourier) translation leaves a residual of "
            f"{np.nanmedian(misfit):.0%} (median over the frames) of each frame's change from frame 0, and reads "
            f"{np.polyfit(gt[:, 0], fou[:, 0], 1)[0]:.2f} of the truth. Every estimator that aligns a resampled image "
            "(ours with quintic B-splines; pyidi 1.4.0's own `LucasKanade`, cubic splines, 31 px ROIs on these 8 "
            "points: 0.0075 / 0.0026 px, gain 0.900, run separately) measures that translation, not the imposed "
            "value, so the 0.002 px target is not reachable by translation on this set; only the single linear step "
            "without resampling (the model the frames follow to first order) is. On real band-limited texture "
            "(above) the same estimator is at ≤ 0.003 px.\n")


def drift_section(quick: bool) -> str:
    n = 600 if quick else 3600
    base = fork_frame() * 0.8
    pts = points(TEXTURED, 48)
    rng = np.random.default_rng(9)
    frames = [(base + rng.normal(0, 1.0, base.shape)).astype(np.float32) / 255 for _ in range(n)]
    out = []
    for m in (Ours(), Ours(DSST_ALONE, "DSST alone")):
        xy, valid, _ = track_with(m, frames, pts)
        dev = np.hypot(*(xy - np.array(TEXTURED)[None]).transpose(2, 0, 1))[1:]
        first, last = dev[: n // 10].mean(), dev[-n // 10:].mean()
        out.append(f"| {m.name} | {dev.max():.4f} | {np.median(dev):.4f} | {first:.4f} → {last:.4f} | "
                   f"{int((~valid).sum())} |")
    return ("## Drift: a static point for many frames\n\n"
            f"{n} frames of the (static) fork texture ×0.8 with Gaussian noise 1 DN per frame, float input, "
            "the two knobs with 48 px templates. Deviation from the true (unchanged) position. Target: within "
            "0.02 px.\n\n| method | max, px | median, px | mean of first → last 10 %, px | lost |\n"
            "|---|---|---|---|---|\n" + "\n".join(out) + "\n")


def clutter_frames(n: int, fps: float, rng) -> tuple[list[np.ndarray], np.ndarray, list]:
    """A textured 'blade' (fork knobs) vibrating at 2.3 Hz over a cluttered background that drifts.

    Illumination ramps x2 within 1 s (from 1/3 to 2/3 of the sequence). Returns uint8 frames,
    true positions [n, k, 2] and the point coordinates.
    """
    fork = fork_frame()
    h, w = fork.shape
    clutter = cv2.GaussianBlur(rng.random((h, w)) * 255, (0, 0), 1.2)
    clutter = cv2.normalize(clutter + cv2.GaussianBlur(rng.random((h, w)) * 255, (0, 0), 8) * 3, None, 20, 200,
                            cv2.NORM_MINMAX)
    yy, xx = np.mgrid[0:h, 0:w]
    mask = ((np.abs(xx - 335) < 55) & (np.abs(yy - 110) < 32)).astype(float)
    mask = cv2.GaussianBlur(mask, (0, 0), 1.0)
    t = np.arange(n) / fps
    blade = np.stack([3.0 * np.sin(2 * np.pi * 2.3 * t), 0.8 * np.sin(2 * np.pi * 2.3 * t + 0.5)], axis=1)
    blade -= blade[0]  # the points are given at their frame-0 positions
    back = np.stack([4.0 * np.sin(2 * np.pi * 0.31 * t), 2.0 * np.sin(2 * np.pi * 0.45 * t)], axis=1)
    t0 = n / 3 / fps
    gain = 1.0 + np.clip((t - t0) * 1.0, 0.0, 1.0)  # x2 within 1 s
    frames = []
    for k in range(n):
        obj = fourier_shift(fork * 0.45, *blade[k])
        msk = np.clip(fourier_shift(mask, *blade[k]), 0, 1)
        bg = fourier_shift(clutter * 0.45, *back[k])
        img = (msk * obj + (1 - msk) * bg) * gain[k]
        frames.append(degrade(img, rng, 1.5, 92))
    truth = np.array(TEXTURED)[None] + blade[:, None, :]
    return frames, truth, TEXTURED


def robustness_section(quick: bool) -> str:
    fps = 60.0
    n = 150 if quick else 300
    frames, truth, xy0 = clutter_frames(n, fps, np.random.default_rng(21))
    pts = points(xy0, 32)
    rows = []
    for m in methods():
        xy, valid, _ = track_with(m, frames, pts)
        err = (xy - truth)[1:]
        ok = valid[1:]
        rms = np.sqrt(np.mean(err[ok] ** 2)) if ok.any() else float("nan")
        rows.append(f"| {m.name} | {int((~ok).sum())} | {rms:.4f} | {np.sqrt(np.mean(err ** 2)):.4f} |")
    out = ("## Robustness: vibrating blade over moving clutter, illumination ×2 within 1 s\n\n"
           f"{n} frames at {fps:.0f} fps: fork-knob texture (the 'blade', 2.3 Hz, 3 px) composited over a "
           "cluttered background drifting on its own (parallax), brightness ramped ×2 within 1 s, Gaussian "
           "noise 1.5 DN, JPEG q92. Target: no lost points, RMS ≤ 0.05 px.\n\n"
           "| method | lost point-frames | RMS valid, px | RMS all, px |\n|---|---|---|---|\n" + "\n".join(rows) + "\n")
    return out + sim_section(quick)


def sim_section(quick: bool) -> str:
    """The simulator's sessions with track_truth.csv (ours only; the scene's full length, quick: 12 s)."""
    try:
        from bladevib_ros.sim import ensure_session
    except ImportError as exc:
        return f"\nSimulator sessions: not available ({exc}).\n"
    from bladevib_ros.bench.pipeline import QUICK
    from bladevib_ros.io.bag import SessionBag
    from bladevib_ros.io.points import load_points
    from bladevib_ros.io.rectified import bag_frames
    rows = []
    for scene in ("illumination", "complex_background"):
        bag = ensure_session(scene, **(QUICK if quick else {}))  # quick: the pipeline bench's sessions, rendered once
        pts = load_points(bag / "points.yaml")
        tracker = MultiPointTracker(pts)
        t0 = time.thread_time()
        with SessionBag(bag) as session:  # the simulator's stamps only increase: no frame to refuse
            frames = [tracker.update(grey, stamp_ns) for stamp_ns, grey in bag_frames(session, mono16=True)]
        cpu = (time.thread_time() - t0) / len(frames)
        truth = np.genfromtxt(bag / "track_truth.csv", delimiter=",", names=True)
        stamps = np.array([f.stamp_ns for f in frames]) / 1e9
        idx, _ = match_stamps(truth["t"], stamps)
        tex, across, per_edge, lost, lost_ids = [], [], [], 0, []
        for i, pid in enumerate(pts.ids):
            v = np.array([f.valid[i] for f in frames])
            e = np.stack([np.array([f.x[i] for f in frames]) - truth[f"{pid}_x"][idx],
                          np.array([f.y[i] for f in frames]) - truth[f"{pid}_y"][idx]], axis=1)
            lost += int((~v).sum())
            if (~v).mean() > 0.5:
                lost_ids.append(pid)
            if not v.any():
                continue
            e = e[v] - e[v].mean(axis=0)  # a constant offset = template-centre definition
            n = tracker.edge_normal[i]
            if np.isfinite(n).all():
                across.append(e @ n)
                per_edge.append(f"{pid} {np.sqrt(np.mean(across[-1] ** 2)):.3f}")
            else:
                tex.append(e.ravel())

        def rms(parts):
            return f"{np.sqrt(np.mean(np.concatenate(parts) ** 2)):.4f}" if parts else "–"
        lost_note = f" ({' '.join(lost_ids)}: lost most of the time)" if lost_ids else ""
        rows.append(f"| {scene} | {frames[-1].stamp_ns / 1e9 - frames[0].stamp_ns / 1e9:.0f} s: {len(frames)} × {len(pts.ids)} | "
                    f"{lost}{lost_note} | "
                    f"{rms(tex)} | {rms(across)} | {', '.join(per_edge) or '–'} | {1e3 * cpu:.1f} |")
    return ("\n### Simulator sessions (`bladevib_ros.sim.ensure_session`, `track_truth.csv`)\n\n"
            "Ours through the `bladevib track` path (jpeg decode, rectification, tracking; CPU ms/frame includes "
            "decode + rectify). RMS of valid frames after removing each point's constant offset (where the "
            "rendered template centre sits); textured points: 2-D error; edge points (the edge-on blade): error "
            "across the edge only (the along-edge coordinate is predicted from the fixed points' similarity, "
            "`core/tracker.py`).\n\n"
            "| scene | session: frames × points | lost point-frames | RMS textured, px | RMS edge across, px | "
            "per edge point, px | CPU ms/frame |\n"
            "|---|---|---|---|---|---|---|\n"
            + "\n".join(rows) + "\n")


DEV_SESSIONS = SHARED / "dev_sessions"


def dev_sessions_section() -> str:
    """``bladevib analyze`` on the independent renderer's sessions, scored by its own metrics.json against the
    sessions' ground_truth.csv and scene.yaml truth (px-equivalent: mm / the truth's mm per px at t = 0)."""
    import json
    import tempfile

    import yaml

    from bladevib_ros.cli import main as cli

    rows, modes = [], []
    for bag in sorted(p for p in DEV_SESSIONS.glob("*") if (p / "metadata.yaml").is_file()):
        truth = yaml.safe_load((bag / "scene.yaml").read_text())["truth"]
        with tempfile.TemporaryDirectory() as out:
            if cli(["analyze", str(bag), "--out", out]) != 0:
                rows.append(f"| {bag.name} | analyze failed | | | | | |")
                continue
            metrics = json.loads((Path(out) / "metrics.json").read_text())
            measured = np.genfromtxt(Path(out) / "displacement.csv", delimiter=",", names=True)
        gt = np.genfromtxt(bag / "ground_truth.csv", delimiter=",", names=True)
        idx, same = match_stamps(gt["t"], measured["t"])
        mm_per_px = truth["mm_per_px_at_blade_t0"]
        frames = max(r["n"] for r in metrics["displacement"])
        for r in metrics["displacement"]:
            if r["axis"] == "x":
                key = f"{r['point']}_dx_mm"
                err_px = np.where(same, measured[key] - gt[key][idx], np.nan) / mm_per_px
                rows.append(f"| {bag.name} | {r['point']} | {r['rmse_mm']:.3f} ({r['rmse_mm'] / mm_per_px:.3f}) "
                            f"| {np.nanstd(err_px):.3f} | {r['rho']:.4f} | {r['r2']:.4f} | {100 * r['n'] / frames:.1f} % |")
        modes.append(f"| {bag.name} | " + ", ".join(
            f"{m['true_hz']} → " + (f"{m['identified_hz']:.3f} ({100 * m['relative_error']:.2f} % off)"
                                    if m.get("identified_hz") else "missed") for m in metrics["frequencies"]) + " |")
    if not rows:
        return f"## Independent sessions\n\nNot run: {DEV_SESSIONS} is absent.\n"
    return ("## Independent sessions (`dev_sessions`, `bladevib analyze`)\n\n"
            "Sessions of another renderer (its own blade texture, backdrop, JPEG noise, drift, telemetry) with exact "
            "truth; figures from analyze's metrics.json along the measure axis. Targets: ≤ 0.1 px-equivalent RMSE, "
            "ρ ≥ 0.998, R² ≥ 0.995, tracked 100 %; modes ≤ 0.1 % (ambient 0.5 %).\n\n"
            "Error sd: around its mean, px-equivalent (to set against the tracker's alone below).\n\n"
            "| session | point | RMSE mm (px-equiv.) | error sd px-equiv. | ρ | R² | tracked |\n"
            "|---|---|---|---|---|---|---|\n"
            + "\n".join(rows) + "\n\n| session | modes: true Hz → identified |\n|---|---|\n" + "\n".join(modes) + "\n")


RHO_TARGET = 0.998  # issue #27's target correlation of every blade point's displacement with the truth
R2_TARGET = 0.995  # ... and its coefficient of determination (offsets count: displacements start at the first frame)


def rho_budget_px(signal_sd_px: float, rho: float = RHO_TARGET) -> float:
    """The largest sd of an error uncorrelated with a signal of sd ``signal_sd_px`` that keeps their correlation
    at ``rho``: ``ρ = σ_s / √(σ_s² + σ_e²)``, so ``σ_e = σ_s √(1/ρ² − 1)``."""
    return signal_sd_px * math.sqrt(1.0 / (rho * rho) - 1.0)


def r2_budget_px(signal_sd_px: float, r2: float = R2_TARGET) -> float:
    """The largest RMS of an error (offset included) on a signal of sd ``signal_sd_px`` that keeps the coefficient
    of determination at ``r2``: ``R² = 1 − RMS²/σ_s²``, so ``RMS = σ_s √(1 − R²)``."""
    return signal_sd_px * math.sqrt(1.0 - r2)


def dev_tracking_section() -> str:
    """The tracker alone on the dev sessions (``bladevib track``'s path), scored against the image positions their
    camera and displacement truth imply (:mod:`bladevib_ros.bench.dev_truth`), with the error budgets of ρ and R²."""
    from bladevib_ros.bench.dev_truth import blade_signal_px, fixed_point_transfer, tracking_errors
    from bladevib_ros.io.bag import SessionBag
    from bladevib_ros.io.points import load_points
    from bladevib_ros.io.rectified import bag_frames

    def errors(bag: Path, pts, mono16: bool) -> tuple[list, np.ndarray, dict]:
        tracker = MultiPointTracker(pts)
        with SessionBag(bag) as session:
            frames = [tracker.update(grey, stamp_ns) for stamp_ns, grey in bag_frames(session, mono16=mono16)]
        return frames, tracker.edge_normal, tracking_errors(bag, frames, pts.ids, tracker.edge_normal)

    def along_x(e: np.ndarray) -> np.ndarray:
        return e[1:, 0] if e.ndim == 2 else e[1:]  # along the measure axis; frame 0 is the reference itself

    def rms_offset_sd(ex: np.ndarray) -> list[str]:
        return [f"{np.sqrt(np.mean(ex ** 2)):.3f}", f"{ex.mean():+.3f}", f"{ex.std():.3f}"]

    rows, wide_rows = [], []
    for bag in sorted(p for p in DEV_SESSIONS.glob("*") if (p / "metadata.yaml").is_file()):
        pts = load_points(bag / "points.yaml")
        frames, normals, errs = errors(bag, pts, True)
        narrow = errors(bag, pts, False)[2]
        fixed = [p.id for p in pts.points if p.is_fixed]
        signal = blade_signal_px(bag, pts.ids, len(frames))
        transfer = fixed_point_transfer(bag, frames, pts.ids, fixed, normals) if len(fixed) >= 2 else {}
        for pid, e in errs.items():
            i = pts.ids.index(pid)
            valid = np.array([f.valid[i] for f in frames])
            kind = "2-D (x, y)" if e.ndim == 2 else "edge, across → x"
            ex = along_x(e)
            cells = rms_offset_sd(ex)
            wide_rows.append(f"| {bag.name} | {pid} | " + " | ".join(rms_offset_sd(along_x(narrow[pid])) + cells) + " |")
            if e.ndim == 2:
                cells[0] += f" / {np.sqrt(np.mean(e[1:, 1] ** 2)):.3f}"
            s = signal.get(pid)
            if s is not None:
                s = s[valid]
                rho = np.corrcoef(s[1:], s[1:] + ex)[0, 1]
                r2 = 1.0 - np.sum(ex ** 2) / np.sum((s[1:] - s[1:].mean()) ** 2)
                f_sd = f"{transfer[pid].std():.3f}" if pid in transfer else "–"
                cells += [f"{s.std():.3f}", f"{rho_budget_px(s.std()):.3f}", f"{rho:.4f}",
                          f"{r2_budget_px(s.std()):.3f}", f"{r2:.4f}", f_sd]
            else:
                cells += ["–"] * 6
            rows.append(f"| {bag.name} | {pid} | {kind} | " + " | ".join(cells) + f" | {100 * valid.mean():.1f} % |")
    if not rows:
        return ""
    return ("\n### The tracker alone on the dev sessions\n\n"
            "Each point's tracked position (`bladevib track`'s path: rectification, tracking, no drift compensation) "
            "against the position its session's `camera_truth.csv` and `ground_truth.csv` imply in every frame, "
            "relative to the first frame, in px along x (blade edges: across the edge, divided by the normal's x "
            "component; their along-edge coordinate is a prediction); 2-D points also y. Offset: the mean error of the "
            "frames after the first, sd: around it. For blade points: the sd of the true displacement, the largest "
            f"sd of an uncorrelated error that keeps ρ ≥ {RHO_TARGET} (σ_s √(1/ρ² − 1)), ρ of the truth with the "
            f"truth plus this tracking error alone, the largest RMS (offset included) that keeps R² ≥ {R2_TARGET} "
            "(σ_s √(1 − R²)), R² of the truth plus this tracking error alone, and the sd that the fixed points' "
            "tracking error alone puts into "
            "a fixed-point compensation at the point (the similarity of their tracked minus their true positions). "
            "The rest of analyze's error above is the drift compensation's own.\n\n"
            "| session | point | measured | RMS px | offset px | sd px | signal sd px | sd budget for ρ px | ρ, tracking "
            "error only | RMS budget for R² px | R², tracking error only | fixed points' part px | valid |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
            + "\n".join(rows) + "\n\n"
            "Rectification resamples each frame; `bladevib analyze`, `bladevib track` and the live `undistort` node "
            "keep the result as 16 bits (mono8 × 257, `io.rectified.bag_frames(mono16=True)`, as above). Rounding it "
            "to 8 bits again (`bag_frames(mono16=False)`, `undistort` with `output_encoding: mono8`) leaves a rounding "
            "pattern that moves with the content against the pixel grid; the same tracker from both, along x as "
            "above:\n\n"
            "| session | point | RMS px, 8-bit | offset px, 8-bit | sd px, 8-bit | RMS px, 16-bit | offset px, 16-bit | "
            "sd px, 16-bit |\n|---|---|---|---|---|---|---|---|\n" + "\n".join(wide_rows) + "\n")


SPEED_SIZE = (720, 1280)  # h, w


def speed_frames(n_frames: int) -> list[np.ndarray]:
    """The speed test's mono8 720p frames: a blurred random texture moving by a random walk (0.3 px steps)."""
    rng = np.random.default_rng(3)
    h, w = SPEED_SIZE
    tex = cv2.GaussianBlur(rng.random((h, w)) * 255, (0, 0), 1.5)
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX)
    moves = np.cumsum(rng.normal(0, 0.3, (n_frames, 2)), axis=0)
    return [cv2.warpAffine(tex, np.float32([[1, 0, dx], [0, 1, dy]]), (w, h), flags=cv2.INTER_CUBIC)
            .round().clip(0, 255).astype(np.uint8) for dx, dy in moves]


def grid(n: int) -> list[tuple[float, float]]:
    """``n`` point positions spread over the speed frames, 80 px from the borders."""
    h, w = SPEED_SIZE
    cols = int(np.ceil(np.sqrt(n * w / h)))
    xs = np.linspace(80, w - 80, cols)
    ys = np.linspace(80, h - 80, int(np.ceil(n / cols)))
    return [(x, y) for y in ys for x in xs][:n]


def speed_section(quick: bool) -> str:
    cv2.setNumThreads(1)
    n_frames = 41 if quick else 121
    frames = speed_frames(n_frames)
    counts = [1, 2, 7, 15, 30, 50] if not quick else [1, 7, 50]
    ours_ms = {}
    for n in counts:
        _, _, cpu = track_with(Ours(), frames, points(grid(n)))
        ours_ms[n] = 1e3 * np.mean(cpu)
    rows = [f"| {n} | {ours_ms[n]:.1f} | {1e3 / ours_ms[n]:.0f} | {ours_ms[n] / n:.2f} |" for n in counts]
    base_rows = []
    pts7 = points(grid(7))
    variants = [Ours(TrackerParams(translation_interval_frames=1), "ours, translation filter every frame"),
                Ours(TrackerParams(translation_interval_frames=1, scale_interval_frames=1),
                     "ours, both filters every frame (as published)"),
                Ours(DSST_ALONE, "DSST alone")]
    for m in variants + methods(False)[1:]:
        _, _, cpu = track_with(m, frames, pts7)
        ms = 1e3 * np.mean(cpu)
        base_rows.append(f"| {m.name} | {ms:.2f} | {ms / 7:.3f} | {ours_ms[7] / ms:.2f}x |")
    missing = [k for k in ("CSRT", "KCF") if not opencv_available(k)]
    note = (f" OpenCV {', '.join(missing)}: not in this OpenCV build (opencv-python-headless has no contrib "
            "trackers; opencv-contrib-python-headless provides them and replaces it), so no ratio to them in this "
            "run." if missing else "")
    verdict = "meets" if 1e3 / ours_ms[7] >= 60 else "MISSES"
    return ("## Speed (720p, one core)\n\n"
            f"CPU time of the tracking thread per frame (mean over {n_frames - 1} frames: the DSST filters run "
            "every 4th frame only, so a median would be a frame without them), one BLAS and one "
            "OpenCV thread; 32 px points on a grid of a 1280x720 texture moving by a random walk. Load average "
            f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} shared cores. 7 points: {1e3 / ours_ms[7]:.0f} "
            f"frames/s, {verdict} the target of 60.{note}\n\n"
            "| points | ms/frame | frames/s | ms per point |\n|---|---|---|---|\n" + "\n".join(rows) + "\n\n"
            "Variants and baselines, 7 points, same frames:\n\n| method | ms/frame | ms per point | time of ours (default) / its |\n"
            "|---|---|---|---|\n" + "\n".join(base_rows) + "\n")


SECTIONS = {
    "otb": lambda quick: otb.section(with_opencv=True),
    "dev": lambda quick: dev_sessions_section() + dev_tracking_section(),
    "subpixel": subpixel_section,
    "pyidi": lambda quick: pyidi_section(),
    "drift": drift_section,
    "robustness": robustness_section,
    "speed": speed_section,
}


def run(quick: bool, only: list[str] | None = None) -> str:
    return "\n".join(SECTIONS[name](quick) for name in (only or SECTIONS))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames; skip simulator sessions not yet cached")
    ap.add_argument("--only", metavar="SECTION[,SECTION]",
                    help=f"run these sections only ({', '.join(SECTIONS)}) and print them; the page is written only "
                         "with --out")
    ap.add_argument("--out", type=Path, help="page to write (default docs/bench/tracking.md for a full run)")
    args = ap.parse_args(argv)
    only = [s.strip() for s in args.only.split(",") if s.strip()] if args.only else None
    unknown = [s for s in only or () if s not in SECTIONS]
    if unknown or only == []:
        ap.error(f"unknown section {', '.join(unknown) or repr(args.only)}; choose from {', '.join(SECTIONS)}")
    from bladevib_ros.bench.machine import page

    cmd = "python -m bladevib_ros.bench.tracking" + (" --quick" if args.quick else "") + (
        f" --only {','.join(only)}" if only else "")
    text = page("Tracking benchmark", cmd, run(args.quick, only))
    out = args.out or (None if only else Path(__file__).resolve().parents[2] / "docs" / "bench" / "tracking.md")
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Amplified-video benchmark: the video tracked back against the truth, and its cost.

Each session goes through ``bladevib amplify``'s code; both halves of the MP4
(stabilised s | amplified d) are tracked at points.yaml's points and compared with
the truth g = ground_truth / ``mm_per_px_blade`` (px) inside the band [FMIN, FMAX]
(ideal DFT band-pass) and outside it: gain = rms BP(d) / rms BP(g) and in phase
<BP(d), BP(g)> / <BP(g), BP(g)> (target N), waveform error = rms(BP(d) - BP(M g)) / rms(BP(M g)),
with M x = x + (N - 1) H H~ x the magnifier's own zero-phase filter (:func:`magnified`: the
truth filtered as the motion is), the stabilised video's own error rms(BP(s) - BP(g)) / rms(BP(g)),
the amplified half against M s, out-of-band gain vs s (target 1); fixed points' residual RMS (px); wall and CPU time of the run. Then the
magnifier alone: on real texture moved by a known motion (:func:`crop_gains`), and its
CPU time and peak RSS for two video lengths (:func:`magnifier_cost`); and the command on
20 s of 720p at 60 fps against a plain decode-and-encode of the same frames in the same
process (:func:`command_cost`).

    python -m bladevib_ros.bench.amplify [--quick]   # writes docs/bench/amplify.md
"""
from __future__ import annotations

import argparse
import os
import resource
import time
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import yaml
from scipy import signal

from bladevib_ros.commands.amplify import amplify_bag, grey_scale
from bladevib_ros.core.magnify import MagnifyParams
from bladevib_ros.core.metrics import match_stamps
from bladevib_ros.io.points import load_points
from bladevib_ros.io.tables import read_table
from bladevib_ros.io.video import read_video
from bladevib_ros.paths import data_root
from bladevib_ros.pipeline import PipelineParams, PipelineStats, track_frames
from bladevib_ros.sim.scene import EDGEWISE_MODES

SETTLE_S = 1.0
SMALL_FIRST_MODE = [{"frequency_hz": 2.58, "damping_ratio": 0.010, "order": 1, "free_mm": 4.0, "ambient_rms_mm": 0.6},
                    {"frequency_hz": 11.36, "damping_ratio": 0.012, "order": 2, "free_mm": 8.0, "ambient_rms_mm": 1.5},
                    {"frequency_hz": 22.3, "damping_ratio": 0.015, "order": 3, "free_mm": 3.0, "ambient_rms_mm": 0.6}]
RENDERED_5X_MODES = [{**m, "free_mm": 5 * m["free_mm"], "ambient_rms_mm": 5 * m["ambient_rms_mm"]} if m["order"] == 2
                     else m for m in EDGEWISE_MODES]
NOTES = """
What the columns say:

- *fixed pts rms px*: the target is 0.1 px; it holds the tracker's own noise, tracked twice. In the amplified
  half it is larger: only the common in-band translation of the windows about the fixed points is kept out of
  the magnification, what differs between them and the points (rotation, each one's tracker noise) is magnified.
- *gain vs truth*: rms ratio and in-phase (least-squares) ratio with the band-passed truth; the in-phase one
  does not count what is uncorrelated with the truth (noise, residual drift). *error vs truth* counts it,
  against the truth through the magnifier's own filter (1 + (N - 1) |H|^2, zero phase: :func:`magnified`).
  What it holds on ``ideal`` (the halves tracked, and the motion the stabiliser's warp gives the true image
  positions): the magnifier's motion at the fixed points, kept out of every blade point's magnification
  (:func:`~bladevib_ros.core.stabilise.anchor_windows`), the magnifier's own noise at the point, the tracker's.
- *stabilised vs truth*: the stabilised half's in-band error against the truth, at N = 1: the tracker's noise and
  the drift the warp leaves (the fixed points' tracker noise, through the similarity's rotation and scale, at the
  blade; parallax). What of it is image motion is magnified with the blade, so *error vs truth* cannot be much
  below it.
- *gain vs stabilised* / *error vs stabilised*: the amplified half against the stabilised half of the same video.
- *gain outside*: the motion beyond the transitions, amplified over stabilised (target 1).
- ``ideal_6s_rendered_5x``: the scene rendered with its in-band mode 5 times larger, not magnified (N = 1): how
  well the tracker reads motion 5 times larger, on frames that were never magnified.

Both halves are warped by the exact cubic spline (:mod:`bladevib_ros.core.spline_warp`; the stabilised half by
the fixed points' similarity) and encoded by x264 (ultrafast, crf 2, grain tuning), so the *rendered_5x* row bounds
what the encoding and the tracker take off a truly larger motion.

A point whose in-band motion is at the tracker's noise (P3 of ``ideal``, ~0.01 px: near the second mode's node)
gives no meaningful ratio. P4 of ``dev_hardmount_ambient`` is a faint edge against the sky: x264 alone (the bag's
first 360 frames, not warped) moves its track by 0.29 px sd against the decoded frames at crf 8, 0.009 px at crf 2
(the default, :mod:`bladevib_ros.io.video`). Its P3's *gain outside* above 1 is its track walking on the magnified
edge below 0.5 Hz (at crf 8: 1.2 px rms against 0.12 px in the stabilised half, 0.04 px in the truth), not motion the
magnifier put there: the amplified half against the stabilised half by phase correlation (64 x 64 px about P3, each
frame, the crf 8 video) is 0.019 px rms below 0.5 Hz (0.87 px in all). CPU s counts this process and its frame decoder (both passes); wall s is what the
load of the other engineers' jobs (load column, 2 cores) left of it.
"""
SHARED_DATA = data_root().parent / "shared" / "data"


@dataclass
class Case:
    name: str
    bag: Path
    band_hz: tuple[float, float]
    factor: float


@dataclass
class Row:
    name: str
    band_hz: tuple[float, float]
    factor: float
    frames: int
    fixed_rms_px: float  # stabilised half
    fixed_rms_amplified_px: float
    gain_in_band: dict[str, float]
    gain_in_phase: dict[str, float]  # least squares <d, g> / <g, g>: what is not correlated with g does not count
    error_in_band: dict[str, float]
    error_stabilised_vs_truth: dict[str, float]  # the floor: what the stabilised video holds besides g
    gain_vs_stabilised: dict[str, float]
    error_vs_stabilised: dict[str, float]
    gain_outside: dict[str, float]
    in_band_rms_px: dict[str, float]
    wall_s: float
    cpu_s: float
    load: float
    peak_rss_mb: float


def ideal_filter(keep):
    """x -> x with only the DFT bins at frequencies f where ``keep(f)`` (mean and linear trend removed first)."""
    def apply(x: np.ndarray, fps: float) -> np.ndarray:
        x = signal.detrend(x)
        f = np.fft.rfftfreq(len(x), 1.0 / fps)
        return np.fft.irfft(np.fft.rfft(x) * keep(f), len(x))

    return apply


def magnified(x: np.ndarray, params: MagnifyParams) -> np.ndarray:
    """x + (N - 1) x filtered forward and backward by the magnifier's band-pass (its 1 + (N - 1) |H|^2)."""
    return x + (params.factor - 1.0) * signal.sosfiltfilt(params.sos(), signal.detrend(x))


def tracked_back(video: Path, points, stamps_ns: list[int], half: int):
    """Tracks of one half (0: left, 1: right) of a side-by-side video, stamped with the bag's stamps."""
    def frames():
        for k, (_, grey) in enumerate(read_video(video)):
            w = grey.shape[1] // 2
            yield stamps_ns[k], np.ascontiguousarray(grey[:, half * w:(half + 1) * w])

    return list(track_frames(frames(), points, PipelineParams.from_file().tracker, PipelineStats()))


def _axis_motion(tracks, i: int, axis: str) -> tuple[np.ndarray, np.ndarray]:
    d = np.array([(tr.x[i] - tracks[0].x[i]) if axis == "x" else (tr.y[i] - tracks[0].y[i]) for tr in tracks])
    return d, np.array([tr.valid[i] for tr in tracks])


def _fixed_rms(tracks, points) -> float:
    fixed = [i for i, p in enumerate(points.points) if p.is_fixed]
    fx = np.array([[tr.x[i] - tracks[0].x[i], tr.y[i] - tracks[0].y[i]] for tr in tracks[1:] for i in fixed])
    return float(np.sqrt(np.nanmean(np.sum(fx ** 2, axis=1))))


def measure(case: Case, out_dir: Path) -> Row:
    out = out_dir / f"{case.name}_amplified.mp4"
    cpu0 = _cpu_s()
    t0 = time.perf_counter()
    res = amplify_bag(case.bag, out, case.band_hz, case.factor, side_by_side=True)
    wall = time.perf_counter() - t0
    cpu = _cpu_s() - cpu0
    load = os.getloadavg()[0]
    row = evaluate(case, out, res.stamps_ns, res.fps)
    row.wall_s, row.cpu_s, row.load = wall, cpu, load
    return row


def evaluate(case: Case, out: Path, stamps_ns: list[int], fps: float) -> Row:
    """The figures of an amplified side-by-side video ``out`` of ``case`` (frames stamped ``stamps_ns``)."""
    points = load_points(case.bag / "points.yaml")
    stab, amp = (tracked_back(out, points, stamps_ns, half) for half in (0, 1))
    mm_per_px = blade_mm_per_px(case.bag)
    axis = points.measure_axis
    t_s = np.array([tr.stamp_ns for tr in amp]) * 1e-9
    keep = (t_s - t_s[0] >= SETTLE_S) & (t_s[-1] - t_s >= SETTLE_S)
    truth = read_table(case.bag / "ground_truth.csv")
    idx, ok = match_stamps(truth.t_s, t_s)
    lo, hi = case.band_hz
    mag = MagnifyParams(case.band_hz, case.factor, fps)
    r = mag.transition
    in_band, beyond = ideal_filter(lambda f: (f >= lo) & (f <= hi)), ideal_filter(lambda f: (f < lo / r) | (f > hi * r))
    bp, bs = (lambda x: in_band(x, fps)), (lambda x: beyond(x, fps))
    gain, err, vs_stab, err_stab, outside, rms, in_phase, floor = {}, {}, {}, {}, {}, {}, {}, {}
    for p in points.blade:
        i = points.index(p.id)
        d, valid_d = _axis_motion(amp, i, axis)
        s_, valid_s = _axis_motion(stab, i, axis)
        valid = valid_d & valid_s & ok
        if valid.mean() < 0.95:
            continue  # a point the tracker lost is not a measurement of the video
        g = truth.column(f"{p.id}_d{axis}_mm")[idx] / mm_per_px
        d = np.interp(t_s, t_s[valid], d[valid])
        s_ = np.interp(t_s, t_s[valid], s_[valid])
        a, b, c = bp(d)[keep], bp(g)[keep], bp(s_)[keep]
        gain[p.id] = float(np.std(a) / np.std(b))
        in_phase[p.id] = float(a @ b / (b @ b))
        floor[p.id] = float(np.std(c - b) / np.std(b))
        mg, ms = bp(magnified(g, mag))[keep], bp(magnified(s_, mag))[keep]
        err[p.id] = float(np.std(a - mg) / np.std(mg))
        vs_stab[p.id] = float(np.std(a) / np.std(c))
        err_stab[p.id] = float(np.std(a - ms) / np.std(ms))
        outside[p.id] = float(np.std(bs(d)[keep]) / np.std(bs(s_)[keep]))
        rms[p.id] = float(np.std(b))
    return Row(case.name, case.band_hz, case.factor, len(amp), _fixed_rms(stab, points), _fixed_rms(amp, points),
               gain, in_phase, err, floor, vs_stab, err_stab, outside, rms, float("nan"), float("nan"), float("nan"),
               resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)


def blade_mm_per_px(bag: Path) -> float:
    """The blade plane's scale: the project's simulator states it; the dev sessions' renderer gives the
    blade's distance, over the rectified focal length of the bag's camera_info."""
    scene = yaml.safe_load((bag / "scene.yaml").read_text())
    if "mm_per_px_blade" in scene:
        return float(scene["mm_per_px_blade"])
    from bladevib_ros.core.camera import CameraModel
    from bladevib_ros.io.bag import SessionBag

    with SessionBag(bag) as session:
        P = np.asarray(CameraModel.from_camera_info(session.camera_info()).P, float).reshape(3, 4)
    return 1000.0 * float(scene["turbine"]["distance_m"]) / float(0.5 * (P[0, 0] + P[1, 1]))


def magnifier_cost(frames: int = 150, shape=(720, 1280), band_hz=(3.5, 6.5)) -> tuple[float, float]:
    """(CPU ms per frame, peak RSS MB) of :meth:`Magnifier.run` over ``frames`` textured frames moving
    sub-pixel, in a fresh process (its peak RSS is the magnifier's own)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(_magnifier_run, frames, shape, band_hz).result()


def _magnifier_run(frames: int, shape, band_hz) -> tuple[float, float]:
    import cv2

    from bladevib_ros.core.magnify import Magnifier

    image = cv2.GaussianBlur(np.random.default_rng(0).random(shape).astype(np.float32), (0, 0), 2.0) * 255
    moved = ((k, cv2.warpAffine(image, np.float32([[1, 0, 0.2 * np.sin(k / 3)], [0, 1, 0]]), shape[::-1]).astype(np.uint8))
             for k in range(frames))
    mag = Magnifier(shape, MagnifyParams(band_hz, 5.0, 60.0))
    t0 = time.process_time()
    n = sum(1 for _ in mag.run(moved))
    return 1000 * (time.process_time() - t0) / n, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


@dataclass
class CommandCost:
    frames: int
    fps: float
    shape: tuple[int, int]
    wall_s: float
    cpu_s: float
    transcode_wall_s: float  # the same frames decoded and encoded only: the baseline of the same run
    transcode_cpu_s: float
    load: float
    peak_rss_mb: float
    free_share: float = float("nan")  # cores' worth of CPU per second two busy processes got, before and after


def free_share(seconds: float = 10.0) -> float:
    """The CPU per second of wall (2 at most) that two busy-looping processes get on the loaded machine.

    A job that keeps k <= 2 cores busy gets k / 2 of it, so its wall on two free cores is about its wall
    here x this / 2; one that keeps more threads busy gets more, but free cores give it 2: at least
    half its CPU."""
    import subprocess
    import sys

    loop = f"import time\nt = time.perf_counter() + {seconds}\nwhile time.perf_counter() < t: pass"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    for proc in [subprocess.Popen([sys.executable, "-c", loop]) for _ in range(2)]:
        proc.wait()
    after, wall = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter() - t0
    return (after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime) / wall


def command_cost(duration_s: float = 20.0, band_hz=(9.0, 14.0), factor: float = 5.0) -> CommandCost:
    """``bladevib amplify``'s work (:func:`amplify_bag`: tracking, stabilisation, magnification, encoding) on
    ``duration_s`` of the ``ideal`` scene (720p, 60 fps), then the same bag decoded and encoded only, in a
    fresh process (its peak RSS is the command's)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from bladevib_ros.sim import ensure_session

    bag = ensure_session("ideal", duration_s=duration_s)
    share = free_share()
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        cost = pool.submit(_command_run, bag, band_hz, factor).result()
    cost.free_share = 0.5 * (share + free_share())
    return cost


def _command_run(bag: Path, band_hz, factor: float) -> CommandCost:
    import tempfile

    from bladevib_ros.io.bag import FrameStats
    from bladevib_ros.io.rectified import worker_frames
    from bladevib_ros.io.video import Mp4Writer

    with tempfile.TemporaryDirectory() as tmp:
        cpu0, t0 = _cpu_s(), time.perf_counter()
        res = amplify_bag(bag, Path(tmp) / "a.mp4", band_hz, factor)
        wall, cpu, load = time.perf_counter() - t0, _cpu_s() - cpu0, os.getloadavg()[0]
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        cpu0, t0 = _cpu_s(), time.perf_counter()
        writer = None
        for _, grey in worker_frames(bag, FrameStats()):
            writer = writer or Mp4Writer(Path(tmp) / "t.mp4", res.fps, grey.shape[1], grey.shape[0])
            writer.write(np.clip(grey_scale(grey) + 0.5, 0, 255).astype(np.uint8))  # as the command rounds them
        writer.close()
        shape = (writer.height, writer.width)
        return CommandCost(res.frames, res.fps, shape, wall, cpu, time.perf_counter() - t0, _cpu_s() - cpu0,
                           0.5 * (load + os.getloadavg()[0]), rss)


@dataclass
class CropGain:
    point: str
    slow_px: float
    noise_dn: float
    gain_over_n: float


def crop_gains(bag: Path = SHARED_DATA / "dev_sessions" / "dev_illumination_clutter", points=("P1", "P5"),
               factor: float = 5.0, band_hz=(3.5, 6.5), fps: float = 60.0, frames: int = 360) -> list[CropGain]:
    """The magnifier alone on real texture: 256 x 128 px of the bag's first frame about each blade point, moved
    as a whole by 0.15 px at 5 Hz (+ ``slow_px`` at 1.7 Hz, + Gaussian noise), magnified, tracked at the point:
    in-band gain (least squares on the motion, both band-passed) over N. The motion is known exactly (a
    Fourier shift), so what is off is the magnifier and the tracker."""
    from bladevib_ros.core.magnify import Magnifier
    from bladevib_ros.core.types import PointsConfig, PointSpec
    from bladevib_ros.io.bag import FrameStats
    from bladevib_ros.io.rectified import worker_frames

    all_points = load_points(bag / "points.yaml")
    decoded = worker_frames(bag, FrameStats())
    first = grey_scale(next(decoded)[1]).astype(np.float32)
    decoded.close()
    t = np.arange(frames) / fps
    sos = signal.butter(4, band_hz, "bandpass", fs=fps, output="sos")
    rng, out = np.random.default_rng(0), []
    for pid in points:
        p = all_points.points[all_points.index(pid)]
        x0, y0 = int(p.x) - 128, int(p.y) - 64
        crop = first[y0:y0 + 128, x0:x0 + 256]
        spectrum, fx = np.fft.fft2(crop), np.fft.fftfreq(crop.shape[1])[None, :]
        spec = PointsConfig((PointSpec(pid, "blade", p.x - x0, p.y - y0, p.width_px, p.height_px),), measure_axis="x")
        for slow_px, noise_dn in ((0.0, 0.0), (3.0, 0.0), (0.0, 2.0)):
            d = 0.15 * np.sin(2 * np.pi * 5.0 * t) + slow_px * np.sin(2 * np.pi * 1.7 * t)
            video = ((k, np.real(np.fft.ifft2(spectrum * np.exp(-2j * np.pi * fx * x))).astype(np.float32)
                      + rng.normal(0, noise_dn, crop.shape).astype(np.float32)) for k, x in enumerate(d))
            mag = Magnifier(crop.shape, MagnifyParams(band_hz, factor, fps))
            magnified = ((int(k * 1e9 / fps), np.clip(m + 0.5, 0, 255).astype(np.uint8)) for k, _, m in mag.run(video))
            tracks = list(track_frames(magnified, spec, PipelineParams.from_file().tracker, PipelineStats()))
            x = np.array([tr.x[0] - tracks[0].x[0] for tr in tracks])
            a, b = (signal.sosfiltfilt(sos, v)[int(fps):-int(fps)] for v in (x, d))
            out.append(CropGain(pid, slow_px, noise_dn, float(a @ b / (b @ b)) / factor))
    return out


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)  # the frame decoder
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def cases(quick: bool) -> list[Case]:
    from bladevib_ros.sim import ensure_session

    # bands about one mode each (ideal: 11.36 Hz; dev sessions: 4.72 / 4.98 Hz)
    out = [Case("ideal_6s", ensure_session("ideal", duration_s=6.0), (9.0, 14.0), 5.0)]
    if not quick:
        # the measurement itself: the scene rendered with the in-band mode 5x larger (same drift, noise and
        # texture), not magnified (N = 1), tracked against its own truth
        out.append(Case("ideal_6s_rendered_5x", ensure_session("ideal", duration_s=6.0, modes=RENDERED_5X_MODES),
                        (9.0, 14.0), 1.0))
        # the first mode (2.58 Hz, out of the band) swinging 10x less: ~0.4 px instead of ~4 px
        out.append(Case("ideal_6s_small_first_mode", ensure_session("ideal", duration_s=6.0, modes=SMALL_FIRST_MODE),
                        (9.0, 14.0), 5.0))
        for name, band, factor in (("dev_illumination_clutter", (3.5, 6.5), 5.0),
                                   ("dev_hardmount_ambient", (3.5, 6.5), 5.0)):
            bag = SHARED_DATA / "dev_sessions" / name
            if bag.is_dir():
                out.append(Case(name, bag, band, factor))
    return out


def render(rows: list[Row], costs: dict[int, tuple[float, float]] | None = None,
           crops: list[CropGain] | None = None, command: CommandCost | None = None) -> str:
    lines = ["# Amplified video: tracked back against the truth", "",
             "`nice -n 10 python -m bladevib_ros.bench.amplify [--parts sessions,command,crops,cost] [--only SESSION,...]` "
             "(what `bladevib amplify` runs, then the MP4 tracked with the project's tracker; see the module docstring "
             "for the figures' definitions). Wall times are what the other jobs on the 2 shared cores (load column) "
             "left; CPU times and the same-run ratios are the figures to compare.", "",
             "| session | band Hz | N | frames | fixed pts rms px (stabilised / amplified) | point | in-band truth rms px | "
             "gain vs truth (rms / in phase) | error vs truth | stabilised vs truth | gain vs stabilised | error vs stabilised | gain outside | wall s | CPU s | load | "
             "peak RSS MB |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        for k, pid in enumerate(r.gain_in_band):
            head = (f"| {r.name} | {r.band_hz[0]:g}-{r.band_hz[1]:g} | {r.factor:g} | {r.frames} | "
                    f"{r.fixed_rms_px:.3f} / {r.fixed_rms_amplified_px:.3f} " if k == 0 else "| | | | | ")
            tail = f"| {r.wall_s:.0f} | {r.cpu_s:.0f} | {r.load:.1f} | {r.peak_rss_mb:.0f} |" if k == 0 else "| | | | |"
            lines.append(f"{head}| {pid} | {r.in_band_rms_px[pid]:.3f} | {r.gain_in_band[pid]:.3f} / "
                         f"{r.gain_in_phase[pid]:.3f} | {100 * r.error_in_band[pid]:.1f} % | "
                         f"{100 * r.error_stabilised_vs_truth[pid]:.1f} % | {r.gain_vs_stabilised[pid]:.3f} | "
                         f"{100 * r.error_vs_stabilised[pid]:.1f} % | {r.gain_outside[pid]:.3f} {tail}")
    if crops:
        lines += ["", "The magnifier alone on real texture (:func:`crop_gains`: 256 x 128 px of dev_illumination_clutter's "
                  "first frame moved by 0.15 px at 5 Hz, N = 5, 3.5-6.5 Hz, tracked):", "",
                  "| point | out-of-band swing px | noise DN | in-band gain / N |", "|---|---|---|---|"]
        lines += [f"| {c.point} | {c.slow_px:g} | {c.noise_dn:g} | {c.gain_over_n:.3f} |" for c in crops]
    if costs:
        (n0, (ms0, mb0)), (n1, (ms1, mb1)) = sorted(costs.items())[0], sorted(costs.items())[-1]
        lines += ["", f"The magnifier alone (a fresh process, 720p, 3.5-6.5 Hz, x 5): {n0} frames {ms0:.0f} ms of CPU per "
                  f"frame, peak RSS {mb0:.0f} MB; {n1} frames {ms1:.0f} ms, {mb1:.0f} MB (memory flat in the video's "
                  "length)."]
    if command:
        c = command
        lines += ["", f"The command (:func:`command_cost`: `bladevib amplify`'s tracking, stabilisation, magnification "
                  f"and encoding, not side by side) on {c.frames / c.fps:.0f} s of the ideal scene, {c.shape[1]} x "
                  f"{c.shape[0]} at {c.fps:g} fps ({c.frames} frames), in a fresh process at load {c.load:.1f} on the "
                  f"2 cores: **{c.wall_s:.0f} s wall** (target 120 s), {c.cpu_s:.0f} s of CPU "
                  f"({1000 * c.cpu_s / c.frames:.0f} ms per frame; this process and its frame decoder), peak RSS "
                  f"{c.peak_rss_mb:.0f} MB. The same frames decoded and encoded only, next in the same process: "
                  f"{c.transcode_wall_s:.0f} s wall, {c.transcode_cpu_s:.0f} s of CPU: the command costs "
                  f"{c.wall_s / c.transcode_wall_s:.1f} x its wall, {c.cpu_s / c.transcode_cpu_s:.1f} x its CPU. "
                  f"CPU over wall: {c.cpu_s / c.wall_s:.2f} against {c.free_share:.2f} for two busy-looping processes "
                  f"(:func:`free_share`, before and after): it keeps {2 * c.cpu_s / c.wall_s / c.free_share:.1f} "
                  f"threads busy on average, so on 2 free cores it would take about "
                  f"**{max(0.5 * c.cpu_s, 0.5 * c.wall_s * c.free_share):.0f} s** (the larger of half its CPU and its "
                  f"wall x {c.free_share:.2f} / 2)."]
    return "\n".join(lines) + "\n" + NOTES


PARTS = ("sessions", "command", "crops", "cost")


def _plain(value):
    """A result as JSON can hold it (dataclasses as dicts; the cost's frame counts as keys)."""
    if isinstance(value, list):
        return [asdict(v) for v in value]
    return asdict(value) if hasattr(value, "__dataclass_fields__") else {str(k): v for k, v in value.items()}


def _typed(name: str, doc):
    """The result ``name`` kept by :func:`_plain`, typed again (JSON, not pickle: a kept file runs no code)."""
    if name == "command":
        return CommandCost(**{**doc, "shape": tuple(doc["shape"])})
    if name == "crops":
        return [CropGain(**d) for d in doc]
    if name == "cost":
        return {int(n): tuple(v) for n, v in doc.items()}
    return Row(**{**doc, "band_hz": tuple(doc["band_hz"])})


def main(argv: list[str] | None = None) -> None:
    """Each result is kept in ``--work`` as it is measured; the page is rendered from all that are there, in
    order, so that parts run in separate processes (``--parts``, ``--only``) make one page."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the simulated session only")
    ap.add_argument("--out", type=Path, default=data_root() / "docs" / "bench" / "amplify.md")
    ap.add_argument("--work", type=Path, default=Path("/tmp/bladevib_amplify_bench"))
    ap.add_argument("--only", help="comma-separated session names")
    ap.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated of {', '.join(PARTS)}")
    args = ap.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    parts, kept = args.parts.split(","), args.work / "results"
    kept.mkdir(exist_ok=True)

    def keep(name, value):
        (kept / f"{name}.json").write_text(json.dumps(_plain(value)))
        args.out.write_text(page())  # after each result: a long run leaves what it measured

    def page():
        got = {f.stem: _typed(f.stem, json.loads(f.read_text())) for f in kept.glob("*.json")}
        rows = [got[c.name] for c in cases(args.quick) if c.name in got]
        return render(rows, got.get("cost"), got.get("crops"), got.get("command"))

    for case in cases(args.quick) if "sessions" in parts else []:
        if not args.only or case.name in args.only.split(","):
            keep(case.name, measure(case, args.work))
    if "command" in parts:
        keep("command", command_cost())
    if "crops" in parts and not args.quick and (SHARED_DATA / "dev_sessions").is_dir():
        keep("crops", crop_gains())
    if "cost" in parts:
        keep("cost", {n: magnifier_cost(n) for n in (300, 600)})
    text = page()
    args.out.write_text(text)
    print(text, end="")


if __name__ == "__main__":
    main()

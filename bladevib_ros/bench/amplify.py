"""Amplified-video benchmark: the video tracked back against the truth, and its cost.

Each session goes through ``bladevib amplify``'s code; both halves of the MP4
(stabilised s | amplified d) are tracked at points.yaml's points and compared with
the truth g = ground_truth / ``mm_per_px_blade`` (px) inside the band [FMIN, FMAX]
(ideal DFT band-pass) and outside it: gain = rms BP(d) / rms BP(g) (target N),
waveform error = rms(BP(d) - N BP(g)) / rms(N BP(g)), out-of-band gain vs s (target 1);
fixed points' residual RMS (px); wall and CPU time of the run.

    python -m bladevib_ros.bench.amplify [--quick]   # writes docs/bench/amplify.md
"""
from __future__ import annotations

import argparse
import os
import resource
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from scipy import signal

from bladevib_ros.commands.amplify import amplify_bag
from bladevib_ros.core.magnify import MagnifyParams
from bladevib_ros.core.metrics import match_stamps
from bladevib_ros.io.points import load_points
from bladevib_ros.io.tables import read_table
from bladevib_ros.io.video import read_video
from bladevib_ros.paths import data_root
from bladevib_ros.pipeline import PipelineParams, PipelineStats, track_frames

SETTLE_S = 1.0
SMALL_FIRST_MODE = [{"frequency_hz": 2.58, "damping_ratio": 0.010, "order": 1, "free_mm": 4.0, "ambient_rms_mm": 0.6},
                    {"frequency_hz": 11.36, "damping_ratio": 0.012, "order": 2, "free_mm": 8.0, "ambient_rms_mm": 1.5},
                    {"frequency_hz": 22.3, "damping_ratio": 0.015, "order": 3, "free_mm": 3.0, "ambient_rms_mm": 0.6}]
NOTES = """
What the columns say:

- *fixed pts rms px*: the target is 0.1 px; it holds the tracker's own noise, tracked twice. In the amplified
  half it is larger: what the stabilisation leaves in the band is magnified with the rest.
- *gain vs stabilised* / *error vs stabilised* are the magnification itself (the amplified half against the
  stabilised half of the same video); *gain vs truth* / *error vs truth* compare with N x the band-passed truth
  and add what the stabilised video holds in the band besides the blade's motion (drift the fixed points'
  plane does not share, the tracker's noise).
- *gain outside* is the motion beyond the transitions, amplified over stabilised (target 1).

The temporal band-pass is zero-phase with |H|^2 within 0.5 % of 1 over the whole band, so what remains of the
errors is not the filter (on a grating moving 0.08 px at 2.1, 3.0 and 4.3 Hz through a 2-4.5 Hz magnifier,
test_amplify_core: gain 5.02 / 5.01 / 5.00, waveform error 0.6-2.2 %). Phase-based magnification shifts each
pyramid band's phase, not its envelope: it is exact while the motion is small against the band's wavelengths
and the structure stays at the pixels that measure its phase. A blade swinging a few pixels in a mode outside
the band (the ``ideal`` scene's 2.58 Hz free decay, ~4 px) moves its edge across those pixels, and the small
in-band motion on top of it comes out short: compare ``ideal_6s`` with ``ideal_6s_small_first_mode`` (the first
mode ten times smaller, all else equal). A point whose in-band motion is at the tracker's noise (P3, ~0.01 px:
near the second mode's node) gives no meaningful ratio. CPU s counts this process and its frame decoder
(both passes); wall s is what the load of the other engineers' jobs (load column, 2 cores) left of it.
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
    error_in_band: dict[str, float]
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
    r = MagnifyParams(case.band_hz, case.factor, fps).transition
    in_band, beyond = ideal_filter(lambda f: (f >= lo) & (f <= hi)), ideal_filter(lambda f: (f < lo / r) | (f > hi * r))
    bp, bs = (lambda x: in_band(x, fps)), (lambda x: beyond(x, fps))
    gain, err, vs_stab, err_stab, outside, rms = {}, {}, {}, {}, {}, {}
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
        err[p.id] = float(np.std(a - case.factor * b) / np.std(case.factor * b))
        vs_stab[p.id] = float(np.std(a) / np.std(c))
        err_stab[p.id] = float(np.std(a - case.factor * c) / np.std(case.factor * c))
        outside[p.id] = float(np.std(bs(d)[keep]) / np.std(bs(s_)[keep]))
        rms[p.id] = float(np.std(b))
    return Row(case.name, case.band_hz, case.factor, len(amp), _fixed_rms(stab, points), _fixed_rms(amp, points),
               gain, err, vs_stab, err_stab, outside, rms, float("nan"), float("nan"), float("nan"),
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


def magnifier_cpu_ms(shape=(720, 1280), frames: int = 150, band_hz=(3.5, 6.5)) -> float:
    """CPU time per frame of :meth:`Magnifier.run` over ``frames`` textured 720p frames, moving (ms)."""
    import cv2

    from bladevib_ros.core.magnify import Magnifier

    image = cv2.GaussianBlur(np.random.default_rng(0).random(shape).astype(np.float32), (0, 0), 2.0) * 255
    moved = ((k, cv2.warpAffine(image, np.float32([[1, 0, 0.2 * np.sin(k / 3)], [0, 1, 0]]), shape[::-1]))
             for k in range(frames))
    mag = Magnifier(shape, MagnifyParams(band_hz, 5.0, 60.0))
    t0 = time.process_time()
    n = sum(1 for _ in mag.run(moved))
    return 1000 * (time.process_time() - t0) / n


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)  # the frame decoder
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def cases(quick: bool) -> list[Case]:
    from bladevib_ros.sim import ensure_session

    # bands about one mode each (ideal: 11.36 Hz; dev sessions: 4.72 / 4.98 Hz), N keeping the magnified
    # motion about a pixel: beyond, a phase shift no longer moves a band's envelope with it (docs/bench/amplify.md)
    out = [Case("ideal_6s", ensure_session("ideal", duration_s=6.0), (9.0, 14.0), 5.0)]
    if not quick:
        # the same with the first mode (2.58 Hz, out of the band) swinging 10x less: ~0.4 px instead of ~4 px
        out.append(Case("ideal_6s_small_first_mode", ensure_session("ideal", duration_s=6.0, modes=SMALL_FIRST_MODE),
                        (9.0, 14.0), 5.0))
        for name, band, factor in (("dev_illumination_clutter", (3.5, 6.5), 5.0),
                                   ("dev_hardmount_ambient", (3.5, 6.5), 5.0)):
            bag = SHARED_DATA / "dev_sessions" / name
            if bag.is_dir():
                out.append(Case(name, bag, band, factor))
    return out


def render(rows: list[Row], magnifier_ms: float | None = None) -> str:
    lines = ["# Amplified video: tracked back against the truth", "",
             "`python -m bladevib_ros.bench.amplify` (what `bladevib amplify` runs, then the MP4 tracked "
             "with the project's tracker; see the module docstring for the figures' definitions).", "",
             "| session | band Hz | N | frames | fixed pts rms px (stabilised / amplified) | point | in-band truth rms px | "
             "gain vs truth | error vs truth | gain vs stabilised | error vs stabilised | gain outside | wall s | CPU s | load | "
             "peak RSS MB |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        for k, pid in enumerate(r.gain_in_band):
            head = (f"| {r.name} | {r.band_hz[0]:g}-{r.band_hz[1]:g} | {r.factor:g} | {r.frames} | "
                    f"{r.fixed_rms_px:.3f} / {r.fixed_rms_amplified_px:.3f} " if k == 0 else "| | | | | ")
            tail = f"| {r.wall_s:.0f} | {r.cpu_s:.0f} | {r.load:.1f} | {r.peak_rss_mb:.0f} |" if k == 0 else "| | | | |"
            lines.append(f"{head}| {pid} | {r.in_band_rms_px[pid]:.3f} | {r.gain_in_band[pid]:.3f} | "
                         f"{100 * r.error_in_band[pid]:.1f} % | {r.gain_vs_stabilised[pid]:.3f} | "
                         f"{100 * r.error_vs_stabilised[pid]:.1f} % | {r.gain_outside[pid]:.3f} {tail}")
    if magnifier_ms is not None:
        lines += ["", f"The magnifier alone: {magnifier_ms:.0f} ms of CPU per 720p frame (150 frames, 3.5-6.5 Hz); 20 s of "
                  f"720p at 60 fps is 1200 frames, {1.2 * magnifier_ms:.0f} s of CPU for it alone (target: the whole "
                  "command in 120 s on two cores)."]
    return "\n".join(lines) + "\n" + NOTES


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the simulated session only")
    ap.add_argument("--out", type=Path, default=data_root() / "docs" / "bench" / "amplify.md")
    ap.add_argument("--work", type=Path, default=Path("/tmp/bladevib_amplify_bench"))
    ap.add_argument("--only", help="comma-separated session names")
    args = ap.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    rows = []
    for case in cases(args.quick):
        if args.only and case.name not in args.only.split(","):
            continue
        rows.append(measure(case, args.work))
        print(render(rows[-1:]), flush=True)
        args.out.write_text(render(rows))  # after each session: a long run leaves what it measured
    args.out.write_text(render(rows, magnifier_cpu_ms()))  # last: its frames would count in the sessions' peak RSS


if __name__ == "__main__":
    main()

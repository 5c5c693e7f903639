"""Table 1 of the study on the simulator's sessions: every tracker through the same drift stage.

Tian et al. compare target-free DSST with optical flow, colour matching, NCC and
OpenCV's CSRT/KCF against a laser sensor (RMSE, ρ, R²). Here the laser is
ground_truth.csv; every tracker gets the same rectified frames, reports a
:class:`TrackFrame` per image, and goes through the same drift compensation and
:func:`bladevib_ros.core.metrics.agreement` along the measure axis (mm). CSRT and KCF
need opencv-contrib; the quick run leaves out :data:`FULL_RUN_ONLY`.

Run ``python -m bladevib_ros.bench.table1 [--quick]``; writes docs/bench/table1.md.
"""
from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bladevib_ros.bench.machine import fmt
from bladevib_ros.core.baselines import HSVMatch, NCCMatch, OpenCVTracker, PyramidalLK, opencv_available
from bladevib_ros.core.tracker import FrameError, MultiPointTracker, TrackerParams
from bladevib_ros.core.types import PointsConfig, TrackFrame
from bladevib_ros.io.rectified import as_mono8

SCENES = ["ideal", "illumination", "complex_background"]
QUICK = {"duration_s": 6.0}  # 15 cycles of the lowest simulated mode (2.58 Hz), 3 periods of the 0.5 Hz high-pass
FULL = {"duration_s": 20.0}
# CSRT's ~150 ms/frame would be two thirds of the quick run: it is measured end to end in the full run only
# (its per-point cost in the quick run too, bench/tracking.py's speed section)
FULL_RUN_ONLY = {"OpenCV CSRT"}


class BaselineTracker:
    """A baseline of :mod:`bladevib_ros.core.baselines` behind the tracker's interface.

    ``update(grey, stamp_ns) -> TrackFrame`` as :class:`MultiPointTracker`: the
    first call initialises at the points.yaml positions and reports them
    (valid); later calls report the baseline's positions and validity. A
    baseline has neither a scale estimate nor a PSR: ``scale`` is 1 and
    ``confidence`` NaN (the drift stage uses positions and validity only).
    """

    def __init__(self, baseline, points: PointsConfig):
        self.baseline, self.points = baseline, points
        self.shape: tuple[int, int] | None = None

    def update(self, img: np.ndarray, stamp_ns: int) -> TrackFrame:
        n = len(self.points.points)
        img = as_mono8(img)  # the rectified frames are 16-bit; the baselines (OpenCV's LK, CSRT) take 8 bits
        if self.shape is None:
            self.shape = img.shape
            self.baseline.init(img, self.points)
            xy, valid = np.array([[p.x, p.y] for p in self.points.points], float).reshape(n, 2), np.ones(n, bool)
        elif img.shape != self.shape:
            raise FrameError(f"image size changed from {self.shape[1]}x{self.shape[0]} to {img.shape[1]}x{img.shape[0]}")
        else:
            xy, valid = self.baseline.update(img)
            xy = np.asarray(xy, float).reshape(n, 2)
            valid = np.asarray(valid, bool) & np.isfinite(xy).all(axis=1)
        return TrackFrame(int(stamp_ns), xy[:, 0].copy(), xy[:, 1].copy(), np.ones(n), np.full(n, np.nan), valid.copy())


class Timed:
    """Any tracker with ``update(mono8, stamp_ns)``; records the CPU time of the calling thread per call."""

    def __init__(self, tracker):
        self.tracker, self.cpu_s = tracker, []

    def update(self, img: np.ndarray, stamp_ns: int) -> TrackFrame:
        t0 = time.thread_time()
        out = self.tracker.update(img, stamp_ns)
        self.cpu_s.append(time.thread_time() - t0)
        return out


@dataclass(frozen=True)
class Method:
    """A row of Table 1: ``make(points, params)`` builds its tracker; None = not run, ``absent`` says why."""

    name: str
    make: Callable[[PointsConfig, TrackerParams], object] | None
    absent: str = "not available"


def methods(quick: bool = False) -> list[Method]:
    """Ours and the study's baselines (CSRT, KCF only where this OpenCV has them: ``make`` None otherwise).

    ``quick``: the :data:`FULL_RUN_ONLY` baselines are left out too.
    """
    def baseline(factory):
        return lambda pts, _params: BaselineTracker(factory(), pts)

    out = [Method("**target-free DSST (ours)**", MultiPointTracker),
           Method("optical flow (pyramidal LK, corners)", baseline(PyramidalLK)),
           Method("colour matching (HSV back-projection)", baseline(HSVMatch)),
           Method("NCC template, parabolic peak", baseline(NCCMatch))]
    for kind in ("CSRT", "KCF"):
        name = f"OpenCV {kind}"
        if quick and name in FULL_RUN_ONLY:
            out.append(Method(name, None, "full run only"))
        elif opencv_available(kind):
            out.append(Method(name, baseline(lambda k=kind: OpenCVTracker(k))))
        else:
            out.append(Method(name, None))
    return out


@dataclass
class Row:
    scene: str
    method: str
    available: bool
    absent: str = ""  # why a method that is not available has no figures
    rmse_mm: float = float("nan")  # median over blade points
    rho: float = float("nan")
    r2: float = float("nan")
    worst_rmse_mm: float = float("nan")
    invalid_blade: float = float("nan")  # share of blade point-frames the tracker reports invalid
    invalid_fixed: float = float("nan")
    frames_incomplete: float = float("nan")  # share of frames with a blade displacement missing
    cpu_ms: float = float("nan")  # tracker CPU per frame (median), decode and rectification excluded
    modes: str = ""  # true modes identified within 10 %
    frames: int = 0


def measure(bag, scene: str, method: Method, params) -> Row:
    """Track ``bag`` with ``method``, compensate with the pipeline's drift stage, compare with ground truth."""
    from bladevib_ros.io.points import load_points
    from bladevib_ros.pipeline import compensate, result_of, track_bag

    row = Row(scene, method.name, method.make is not None, "" if method.make else method.absent)
    if method.make is None:
        return row
    points = load_points(bag / "points.yaml")
    timed: list[Timed] = []

    def make(pts, prm):
        timed.append(Timed(method.make(pts, prm)))
        return timed[-1]

    tracked = track_bag(bag, points, params.tracker, make_tracker=make)
    res = result_of(tracked, compensate(tracked, params.drift), params)
    rows = [r for r in res.metrics["displacement"] if r["axis"] == points.measure_axis]
    rmse = np.array([r["rmse_mm"] for r in rows])
    row.rmse_mm = float(np.median(rmse))
    row.rho = float(np.median([r["rho"] for r in rows]))
    row.r2 = float(np.median([r["r2"] for r in rows]))
    row.worst_rmse_mm = float(np.max(rmse))
    inv = tracked.stats.invalid_per_point
    n = len(tracked.tracks)
    row.invalid_blade = sum(inv[q.id] for q in points.blade) / (n * len(points.blade))
    row.invalid_fixed = sum(inv[q.id] for q in points.fixed) / (n * len(points.fixed)) if points.fixed else float("nan")
    row.frames_incomplete = float(np.mean([not d.valid.all() for d in res.displacement]))
    row.cpu_ms = 1e3 * float(np.median(timed[0].cpu_s[1:]))
    freqs = res.metrics.get("frequencies", [])
    row.modes = f"{sum(f['identified_hz'] is not None for f in freqs)}/{len(freqs)}"
    row.frames = n
    return row


def _pct(v: float) -> str:
    return "–" if not np.isfinite(v) else f"{100 * v:.1f} %"


def render(rows: list[Row], scenes: list[str], names: list[str], session_note: str) -> str:
    """Table 1 (methods × scenes: RMSE, ρ, R²) and the detail table (validity, CPU, modes)."""
    by = {(r.scene, r.method): r for r in rows}
    head = "| method | " + " | ".join(f"{s}: RMSE [mm] | ρ | R²" for s in scenes) + " |"
    out = ["## Table 1: trackers through the same drift stage, against ground truth (`bench/table1.py`)", "",
           f"Sessions: {session_note}. Every tracker gets the session's rectified frames through "
           "`pipeline.track_bag` (baselines behind `BaselineTracker`), all points of points.yaml (blade and fixed); "
           "its tracks go through the same drift compensation (`pipeline.compensate`, config/graph.yaml: the "
           "tower/blade depth ratio measured) and are compared with ground_truth.csv along the measure axis by `pipeline.result_of`. "
           "RMSE, ρ and R²: median over the blade points, each over the frames with a displacement for that point "
           "(a tracker that reports a point invalid is scored on the rest: read them with the invalid shares below). "
           "OpenCV runs with one thread.", "",
           head, "|---|" + "---|---|---|" * len(scenes)]
    missing = []
    for name in names:
        cells = []
        for s in scenes:
            r = by[(s, name)]
            if not r.available:
                cells.append(f"{r.absent} | | ")
            else:
                cells.append(f"{fmt(r.rmse_mm, 2)} | {fmt(r.rho, 4)} | {fmt(r.r2, 4)}")
        if by[(scenes[0], name)].absent == "not available":
            missing.append(name)
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    skipped = [name for name in names if by[(scenes[0], name)].absent == "full run only"]
    if skipped:
        out += ["", f"{', '.join(skipped)}: left out of the quick run (~150 ms per frame); "
                "`python -m bladevib_ros.bench.table1` (in `.venv-bench`) measures it."]
    if missing:
        out += ["", f"{', '.join(missing)}: not available in this OpenCV build (opencv-python-headless has no contrib "
                "trackers); `scripts/bench.sh` makes the `.venv-bench` venv with opencv-contrib-python-headless, where "
                "`.venv-bench/bin/python -m bladevib_ros.bench.table1` measures them."]
    out += ["", "### Validity and cost", "",
            "Invalid: point-frames the tracker itself reports invalid (blade / fixed points); incomplete: frames in which "
            "the drift stage outputs no displacement for at least one blade point; CPU: median per frame of the "
            "tracker's update (decode and rectification excluded, the same for all); modes: true natural frequencies "
            "identified within 10 % from this tracker's displacement (the pipeline's modal stage).", "",
            "| scene | method | frames | RMSE worst point [mm] | invalid blade | invalid fixed | incomplete frames "
            "| CPU [ms/frame] | modes |",
            "|---|---|---|---|---|---|---|---|---|"]
    for s in scenes:
        for name in names:
            r = by[(s, name)]
            if not r.available:
                out.append(f"| {s} | {name} | {r.absent} | | | | | | |")
                continue
            out.append(f"| {s} | {name} | {r.frames} | {fmt(r.worst_rmse_mm, 2)} | {_pct(r.invalid_blade)} | "
                       f"{_pct(r.invalid_fixed)} | {_pct(r.frames_incomplete)} | {fmt(r.cpu_ms, 1)} | {r.modes} |")
    return "\n".join(out)


def run(quick: bool = False) -> str:
    import cv2

    from bladevib_ros.pipeline import PipelineParams
    from bladevib_ros.sim import ensure_session

    params = PipelineParams.from_file()
    overrides = QUICK if quick else FULL
    ms = methods(quick)
    rows = []
    previous_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # the CPU figures are the calling thread's: no OpenCV worker threads
    try:
        for scene in SCENES:
            bag = ensure_session(scene, **overrides)
            for m in ms:
                rows.append(measure(bag, scene, m, params))
    finally:
        cv2.setNumThreads(previous_threads)
    note = (f"{', '.join(SCENES)}, {overrides['duration_s']:.0f} s each (`sim.ensure_session(scene, duration_s="
            f"{overrides['duration_s']})`), drift mode {params.drift.mode}; load average {os.getloadavg()[0]:.1f} on "
            f"{os.cpu_count()} shared cores")
    return render(rows, SCENES, [m.name for m in ms], note)


def main(argv: list[str] | None = None) -> int:
    from bladevib_ros.bench.machine import standalone

    return standalone("table1", "Table 1: trackers compared end to end", run, argv)


if __name__ == "__main__":
    raise SystemExit(main())

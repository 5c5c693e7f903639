"""Speed of ``bladevib analyze`` against an OpenCV-LK peer on the same session, in the same run.

The peer: decode to grey, ``cv2.remap``, Shi–Tomasi corners tracked by pyramidal
Lucas–Kanade (Bouguet 2001; :class:`~bladevib_ros.core.baselines.PyramidalLK`), fixed
points' mean motion subtracted, Welch (1967) peaks. Both run as command-line processes
taking turns round by round (optionally an earlier commit's as a third, ``--then``);
only ratios within a round count. CPU = process tree user + system (s); real-time
factor = video duration / wall time. Where analyze's CPU goes: its stages in one process, and
the tracker's main functions, by the main thread's CPU clock (``time.thread_time``).

    python -m bladevib_ros.bench.offline [--quick] [--then COMMIT] [--runs N]   # writes docs/bench/offline.md
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SESSION = "dev_hardmount_ambient"  # 720p, 60 fps, 18 s, 5 blade + 2 fixed points (../shared/data/dev_sessions)
PEER_PEAKS = 3
PEER_MIN_HZ = 0.5  # the peer's peaks are looked for from here up (below: hover drift)
WRITES_PAGE = True  # ``bladevib bench`` writes the section to docs/bench/offline.md too


def session_dir(quick: bool) -> Path:
    """The dev session beside the repository (``../shared``), else the bundled demo bag (10 s, 720p, 7 points)."""
    shared = ROOT.parent / "shared" / "data" / "dev_sessions" / SESSION
    return ROOT / "bags" / "demo" if quick or not (shared / "metadata.yaml").is_file() else shared


# ---- the peer -----------------------------------------------------------------------------------------------------
def peer(bag_dir: Path, out_dir: Path) -> dict:
    """The OpenCV-LK pipeline of the module docstring on ``bag_dir``; writes displacement.csv and peaks.json."""
    import cv2
    from scipy import signal

    from bladevib_ros.core.camera import CameraModel
    from bladevib_ros.io.bag import SessionBag
    from bladevib_ros.io.images import message_to_mono8
    from bladevib_ros.io.points import load_points
    from bladevib_ros.io.tables import write_table

    points = load_points(bag_dir / "points.yaml")
    stamps, xy = [], []
    with SessionBag(bag_dir) as bag:
        cam = CameraModel.from_camera_info(bag.camera_info())
        map1, map2 = cv2.initUndistortRectifyMap(cam.K, cam.D, cam.R, cam.P33, cam.size, cv2.CV_16SC2)
        prev = corners = owner = None
        for _, _, raw, conn in bag.messages([bag.image_topic]):
            msg = bag.deserialize(raw, conn.msgtype)
            if hasattr(msg, "format"):
                grey = cv2.imdecode(np.frombuffer(memoryview(msg.data), np.uint8), cv2.IMREAD_GRAYSCALE)
            else:
                grey = message_to_mono8(msg)
            grey = cv2.remap(grey, map1, map2, cv2.INTER_LINEAR)
            if prev is None:
                pos = np.array([[p.x, p.y] for p in points.points], float)
                corners, owner = _corners(grey, points)
            else:  # every point's corners in one call (one pyramid per frame); a point moves by their median
                nxt, status, _ = cv2.calcOpticalFlowPyrLK(prev, grey, corners, None, winSize=(21, 21), maxLevel=3,
                                                          minEigThreshold=MIN_EIG,
                                                          criteria=LK_CRITERIA)
                keep = status.ravel() == 1
                for i in range(len(pos)):
                    mine = keep & (owner == i)
                    pos[i] = pos[i] + np.median((nxt - corners)[mine, 0], axis=0) if mine.any() else np.nan
                corners, owner = nxt[keep], owner[keep]
            prev = grey
            stamps.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)
            xy.append(pos.copy())
    xy = np.array(xy, float)  # (frames, points, 2)
    d = xy - xy[0]
    fixed = [points.index(p.id) for p in points.fixed]
    drift = np.nanmean(d[:, fixed], axis=1, keepdims=True) if fixed else 0.0
    if points.mm_per_px:
        mm_per_px = points.mm_per_px
    else:
        mm_per_px = points.reference_length_mm / float(np.linalg.norm(xy[0, fixed[0]] - xy[0, fixed[1]]))
    blade = [points.index(p.id) for p in points.blade]
    disp_mm = (d - drift)[:, blade] * mm_per_px  # (frames, blade, 2)
    t = np.array(stamps)
    write_table(out_dir / "displacement.csv", t, [f"{p.id}_d{a}_mm" for p in points.blade for a in "xy"],
                disp_mm.reshape(len(t), -1))
    axis = 0 if points.measure_axis == "x" else 1
    fs = 1.0 / float(np.median(np.diff(t)))
    nperseg = min(len(t), int(20 * fs))
    psd = []
    for j in range(len(blade)):
        y = disp_mm[:, j, axis]
        y = y[np.isfinite(y)]  # a point lost is lost for good: its series up to then
        if len(y) >= nperseg:
            f, p = signal.welch(y - y.mean(), fs=fs, nperseg=nperseg)
            psd.append(p / p.max())
    doc = {"peaks_hz": [], "frames": len(t)}
    if psd:
        peaks, props = signal.find_peaks(np.mean(psd, axis=0), prominence=0.01)
        band = (f[peaks] >= PEER_MIN_HZ) & (f[peaks] <= 0.4 * fs)  # above the hover drift, below aliasing
        peaks, prominence = peaks[band], props["prominences"][band]
        top = peaks[np.argsort(prominence)[::-1][:PEER_PEAKS]]
        doc["peaks_hz"] = sorted(float(f[k]) for k in top)
    (out_dir / "peaks.json").write_text(json.dumps(doc))
    return doc


LK_CRITERIA = (3, 30, 1e-3)  # cv2.TERM_CRITERIA_EPS | COUNT: 30 iterations or 1e-3 px
MIN_EIG = 1e-6  # keep the corners of a blade edge (weak in one direction) that the default 1e-4 drops at once


def _corners(grey: np.ndarray, points) -> tuple[np.ndarray, np.ndarray]:
    """Up to 20 Shi–Tomasi corners inside each point's window (sub-pixel), and the point each belongs to."""
    import cv2

    found, owner = [], []
    for i, p in enumerate(points.points):
        mask = np.zeros_like(grey)
        x0, y0 = int(round(p.x - p.width_px / 2)), int(round(p.y - p.height_px / 2))
        mask[max(0, y0):y0 + p.height_px, max(0, x0):x0 + p.width_px] = 255
        c = cv2.goodFeaturesToTrack(grey, 20, 0.01, 3, mask=mask)
        if c is not None:
            found.append(cv2.cornerSubPix(grey, c.astype(np.float32), (3, 3), (-1, -1), LK_CRITERIA))
            owner += [i] * len(c)
    return np.concatenate(found).astype(np.float32), np.array(owner)


# ---- the runs -------------------------------------------------------------------------------------------------------
def _timed(cmd: list[str], env: dict | None = None) -> tuple[float, float]:
    """Wall and CPU seconds (user + system of the process and its children) of one command; it must succeed."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"bench.offline: {' '.join(cmd)} failed: {done.stderr.strip()[-500:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _then_package(commit: str, into: Path) -> dict:
    """An earlier commit's package (``bench.versus.export_package``) and its config/, and the env to run it."""
    from bladevib_ros.bench.versus import export_package

    export_package(commit, into)
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", commit, "config"], capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=tar.stdout, check=True)
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(into), os.environ.get("PYTHONPATH", "")]))


def rmse_against_truth(bag_dir: Path, csv_path: Path, axis: str) -> float | None:
    """Mean over blade points of the RMSE (mm, each series' mean offset removed) along ``axis`` against
    ground_truth.csv, at the stamps both have; None without ground truth."""
    from bladevib_ros.io.tables import read_table

    truth_path = bag_dir / "ground_truth.csv"
    if not truth_path.is_file():
        return None
    truth, got = read_table(truth_path), read_table(csv_path)
    common, it, ig = np.intersect1d(np.round(truth.t_s * 1e6), np.round(got.t_s * 1e6), return_indices=True)
    errors = []
    for name in got.columns:
        if name.endswith(f"_d{axis}_mm") and name in truth.columns:
            e = got.column(name)[ig] - truth.column(name)[it]
            e = e[np.isfinite(e)]
            if len(e):
                errors.append(float(np.sqrt(np.mean((e - e.mean()) ** 2))))
    return float(np.mean(errors)) if errors else None


def run(quick: bool = False, then: str | None = None, runs: int = 3) -> str:
    from bladevib_ros.io.points import load_points
    from bladevib_ros.io.tables import read_table

    bag = session_dir(quick)
    axis = load_points(bag / "points.yaml").measure_axis
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        methods = {"bladevib analyze": ([sys.executable, "-m", "bladevib_ros.cli", "analyze", str(bag), "--out",
                                         str(tmp / "now")], None, tmp / "now"),
                   "OpenCV-LK peer": ([sys.executable, "-m", "bladevib_ros.bench.offline", "--peer", str(bag),
                                       str(tmp / "peer")], None, tmp / "peer")}
        if then:
            env = _then_package(then, tmp / "then_pkg")
            methods[f"bladevib analyze at {then}"] = ([sys.executable, "-m", "bladevib_then.cli", "analyze", str(bag),
                                                       "--out", str(tmp / "then")], env, tmp / "then")
        (tmp / "peer").mkdir()
        times: dict[str, list[tuple[float, float]]] = {m: [] for m in methods}
        for r in range(runs):
            order = list(methods) if r % 2 == 0 else list(methods)[::-1]
            for name in order:
                cmd, env, _ = methods[name]
                times[name].append(_timed(cmd, env))
                print(f"bench.offline: round {r + 1}: {name}: {times[name][-1][0]:.1f} s wall", flush=True)
        t = read_table(tmp / "now" / "displacement.csv").t_s
        video_s = float(t[-1] - t[0] + np.median(np.diff(t)))
        rmse = {m: rmse_against_truth(bag, out / "displacement.csv", axis) for m, (_, _, out) in methods.items()}
        same = None
        if then:
            a, b = read_table(tmp / "now" / "displacement.csv"), read_table(tmp / "then" / "displacement.csv")
            same = float(np.nanmax(np.abs(a.values - b.values))) if a.values.shape == b.values.shape else None
    done = subprocess.run([sys.executable, "-m", "bladevib_ros.bench.offline", "--breakdown", str(bag)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"bench.offline: the CPU breakdown failed: {done.stderr.strip()[-500:]}")
    section = _section(bag, len(t), video_s, times, rmse, then, same, runs, _uncommitted())
    return "\n".join([section, *_breakdown_section(json.loads(done.stdout.splitlines()[-1]))])


# ---- where the CPU goes -------------------------------------------------------------------------------------------
# (module, function or Class.method): timed inclusive, by the calling thread's CPU clock, wherever they are called
PROFILED = (("bladevib_ros.core.tracker", "MultiPointTracker.update"),
            ("bladevib_ros.core.subpixel", "ReferenceTemplate.refine"),
            ("bladevib_ros.core.interpolation", "sample_patch"),
            ("bladevib_ros.core.edge_side", "OneSidedEdge.fit"),
            ("bladevib_ros.core.clutter", "ClutterMemory.locate"),
            ("bladevib_ros.core.clutter", "ClutterMemory.learn"),
            ("bladevib_ros.core.dsst", "DSSTBank.detect"),
            ("bladevib_ros.core.dsst", "DSSTBank.detect_scale"),
            ("bladevib_ros.core.dsst", "DSSTBank.train"),
            ("bladevib_ros.core.features", "fhog"),
            ("bladevib_ros.core.subpixel", "ReferenceTemplate.position_sd_px"),
            ("bladevib_ros.core.tracker", "to_float_image"))


def _timed_functions(totals: dict, calls: dict) -> list[tuple[object, str, object]]:
    """Wrap the :data:`PROFILED` functions (and every loaded module's name bound to them) to add their inclusive
    thread CPU seconds and calls to ``totals`` and ``calls``; the (owner, name, original) to put back."""
    import functools
    import importlib

    active: set[str] = set()  # a call within itself (a template refining its rigid twin) counts in the outer one

    def timed(name, fn):
        @functools.wraps(fn)
        def run(*args, **kwargs):
            if name in active:
                return fn(*args, **kwargs)
            active.add(name)
            t = time.thread_time()
            try:
                return fn(*args, **kwargs)
            finally:
                totals[name] = totals.get(name, 0.0) + time.thread_time() - t
                calls[name] = calls.get(name, 0) + 1
                active.discard(name)
        return run

    wrapped = []
    for module, name in PROFILED:
        owner = importlib.import_module(module)
        *cls, attr = name.split(".")
        owner = getattr(owner, cls[0]) if cls else owner
        fn = getattr(owner, attr)
        # the class's own attribute (a plain function) is what is put back; ``from module import fn`` elsewhere too
        bound = [owner] if cls else [m for n, m in sys.modules.items()
                                     if n.startswith("bladevib_ros.") and getattr(m, attr, None) is fn]
        for holder in bound:
            wrapped.append((holder, attr, fn))
            setattr(holder, attr, timed(name, fn))
    return wrapped


def breakdown(bag_dir: Path) -> dict:
    """analyze's stages on ``bag_dir`` in this process (CPU s of this thread; the decoder's process as its CPU) and
    the :data:`PROFILED` functions' CPU (s) and calls, as ``bladevib analyze`` runs them."""
    t0 = time.thread_time()
    from bladevib_ros.io.rectified import DecoderWorker

    decoder = DecoderWorker(bag_dir)  # started first, as analyze does
    from bladevib_ros.commands.analyze import write_outputs
    from bladevib_ros.io.points import load_points
    from bladevib_ros.pipeline import PipelineParams, compensate, result_of, track_bag

    stages = {"imports": time.thread_time() - t0}
    totals: dict = {}
    calls: dict = {}
    wrapped = _timed_functions(totals, calls)
    params = PipelineParams.from_file()
    t = time.thread_time()
    try:
        tracked = track_bag(bag_dir, load_points(bag_dir / "points.yaml"), params.tracker, decoder=decoder)
    finally:
        for holder, attr, fn in wrapped:
            setattr(holder, attr, fn)
    stages["undistorted frames in, tracking"] = time.thread_time() - t
    t = time.thread_time()
    displacement = compensate(tracked, params.drift)
    stages["drift compensation"] = time.thread_time() - t
    t = time.thread_time()
    with tempfile.TemporaryDirectory() as out:
        write_outputs(result_of(tracked, displacement, params), Path(out))
    stages["modal identification, outputs"] = time.thread_time() - t
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    stages["decoding, undistortion (decoder process)"] = child.ru_utime + child.ru_stime
    return {"frames": len(tracked.tracks), "stages": stages, "functions": totals, "calls": calls}


def _breakdown_section(doc: dict) -> list[str]:
    n = doc["frames"]
    stages, functions = doc["stages"], doc["functions"]
    total = sum(stages.values())
    tracking = functions.get("MultiPointTracker.update") or float("nan")
    out = ["", "### Where the CPU goes", "",
           f"One `bladevib analyze` of the session in one process (`python -m bladevib_ros.bench.offline --breakdown "
           f"BAG_DIR` prints it): each stage's CPU by the main thread's clock, the frame decoder's process by its own; "
           f"the tracker's main functions inclusive (a function inside another counts in both), per frame of {n}.", "",
           "| stage | CPU [s] | share |", "|---|---|---|"]
    out += [f"| {name} | {cpu:.2f} | {100 * cpu / total:.0f} % |" for name, cpu in stages.items()]
    out += ["", "| function (inclusive) | calls / frame | CPU [ms / frame] | share of tracking |", "|---|---|---|---|"]
    for name, cpu in sorted(functions.items(), key=lambda kv: -kv[1]):
        out.append(f"| `{name}` | {doc['calls'][name] / n:.1f} | {1000 * cpu / n:.2f} | {100 * cpu / tracking:.0f} % |")
    return out


def _uncommitted() -> int:
    """Files of ``bladevib_ros/`` that differ from the commit (the page names the commit; "now" is the tree)."""
    done = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--", "bladevib_ros"],
                          capture_output=True, text=True)
    return len(done.stdout.splitlines()) if done.returncode == 0 else 0


def _section(bag, frames, video_s, times, rmse, then, same, runs, uncommitted: int = 0) -> str:
    from bladevib_ros.bench.machine import fmt

    walls = {m: np.array([w for w, _ in v]) for m, v in times.items()}
    cpus = {m: np.array([c for _, c in v]) for m, v in times.items()}
    peer = "OpenCV-LK peer"
    out = ["## `bladevib analyze` against an OpenCV-LK peer (`bench/offline.py`)", "",
           f"Session `{bag.name}`: {frames} frames, {video_s:.1f} s of video. {runs} rounds; in each round every "
           "method runs once as its own process (start-up, imports, outputs included), the order reversed every other "
           "round. Medians; the ratios to the peer's are per round, then the median, so that the shared machine's changes "
           "of speed cancel (on a loaded machine the CPU figures are the steadier ones). RMSE: displacement along the measure axis against ground_truth.csv, mean over the blade points, "
           "each series' mean offset removed."
           + (f" `bladevib analyze` is the working tree, {uncommitted} files of bladevib_ros/ not as committed."
              if uncommitted else ""), "",
           "| method | wall [s] | real-time factor | CPU [s] | CPU real-time factor | wall / peer's | CPU / peer's "
           "| RMSE [mm] |", "|---|---|---|---|---|---|---|---|"]
    for m in times:
        w, c = float(np.median(walls[m])), float(np.median(cpus[m]))
        wall_ratio, cpu_ratio = float(np.median(walls[m] / walls[peer])), float(np.median(cpus[m] / cpus[peer]))
        out.append(f"| {m} | {w:.2f} | {video_s / w:.2f}× | {c:.2f} | {video_s / c:.2f}× | {wall_ratio:.2f} | "
                   f"{cpu_ratio:.2f} | {fmt(rmse[m], 3) if rmse[m] is not None else '–'} |")
    if then:
        name = f"bladevib analyze at {then}"
        out += ["", f"This checkout against {then}, same rounds: wall {np.median(walls['bladevib analyze'] / walls[name]):.2f}×, "
                f"CPU {np.median(cpus['bladevib analyze'] / cpus[name]):.2f}× the time; largest displacement difference "
                f"{fmt(same, 3) if same is not None else 'n/a (different rows)'} mm."]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="the bundled 10 s demo bag instead of the dev session")
    ap.add_argument("--then", help="also time this earlier commit's bladevib analyze in the same rounds")
    ap.add_argument("--runs", type=int, default=3, help="rounds (default 3)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench" / "offline.md")
    ap.add_argument("--peer", nargs=2, type=Path, metavar=("BAG_DIR", "OUT_DIR"), help=argparse.SUPPRESS)
    ap.add_argument("--breakdown", type=Path, metavar="BAG_DIR", help="print where analyze's CPU goes (JSON) and stop")
    args = ap.parse_args(argv)
    if args.peer:
        print(json.dumps(peer(*args.peer)))
        return 0
    if args.breakdown:
        print(json.dumps(breakdown(args.breakdown)))
        return 0
    from bladevib_ros.bench.machine import page

    command = "python -m bladevib_ros.bench.offline" + (" --quick" if args.quick else "") + \
        (f" --then {args.then}" if args.then else "") + (f" --runs {args.runs}" if args.runs != 3 else "")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(page(__doc__.split("\n")[0], command, run(args.quick, args.then, args.runs)))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

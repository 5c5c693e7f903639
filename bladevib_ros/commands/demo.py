"""``bladevib demo``: the bundled bag through the live node graph, then what it measured.

The graph (bag_player in lockstep → undistort → tracker → drift_compensator →
modal_identifier, plus a bag_recorder) runs launch-free exactly as on a drone;
the recorded ``tracks``/``displacement``/``drift`` then go through the same
whole-record identification and report as ``bladevib analyze``.
"""
from __future__ import annotations

import signal
import threading
import time
from pathlib import Path

RECORDED = ["/tracks", "/displacement", "/drift", "/modes/json"]


def configure(parser) -> None:
    from bladevib_ros.paths import bags_dir

    parser.add_argument("--bag", type=Path, default=bags_dir() / "demo", help="bag directory (default: the bundled bags/demo)")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory (default: out/demo)")
    parser.add_argument("--processes", action="store_true", help="one process per node instead of one process")


def run(args) -> int:
    import shutil

    from bladevib_ros.commands.analyze import write_outputs
    from bladevib_ros.graph import DEFAULT_NODES, POINTS_NODES, GraphSpec, run_graph
    from bladevib_ros.io.bag import BagError
    from bladevib_ros.paths import config_dir
    from bladevib_ros.pipeline import PipelineParams, result_from_recording

    bag = args.bag.resolve()
    points = bag / "points.yaml"
    if not points.is_file():
        raise BagError(f"{bag} has no points.yaml")
    out = args.out.resolve()
    recording = out / "live_bag"
    if recording.exists():
        shutil.rmtree(recording)
    out.mkdir(parents=True, exist_ok=True)
    overrides = {name: {"points_file": str(points)} for name in POINTS_NODES}
    overrides["bag_player"] = {"bag": str(bag)}
    overrides["bag_recorder"] = {"output": str(recording), "topics": RECORDED}
    spec = GraphSpec(params_file=config_dir() / "graph.yaml", nodes=(*DEFAULT_NODES, "bag_recorder"),
                     overrides=overrides, processes=args.processes)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"demo: replaying {bag} through the live graph ({'one process per node' if args.processes else 'one process'}) ...",
          flush=True)
    t0 = time.perf_counter()
    graph = run_graph(spec, stop)
    print(graph.summary(), flush=True)
    if graph.exit_code:
        return graph.exit_code
    params = PipelineParams.from_file(config_dir() / "graph.yaml")
    result = result_from_recording(bag, recording, params)
    written = write_outputs(result, out)
    elapsed = time.perf_counter() - t0
    _print_summary(result, elapsed)
    print(f"demo: report {out / 'report.html'}; also " + ", ".join(p.name for p in written if p.name != "report.html")
          + f", and the live recording {recording}")
    return 0


def _print_summary(result, elapsed_s: float) -> None:
    s = result.stats
    duration = result.t_s[-1] - result.t_s[0]
    print(f"demo: {s.frames_processed} frames ({duration:.1f} s of video) in {elapsed_s:.1f} s; "
          f"{s.frames_dropped} dropped by the camera, {s.frames_undecodable} undecodable, "
          f"{s.telemetry_samples} telemetry samples")
    print("demo: natural frequencies (identified along the measure axis vs the scene's truth)")
    print(f"  {'true Hz':>9} {'identified Hz':>14} {'error %':>8}")
    for row in (result.metrics or {}).get("frequencies", []):
        f_id = f"{row['identified_hz']:.4f}" if row["identified_hz"] is not None else "missed"
        err = f"{100 * row['relative_error']:.3f}" if row["relative_error"] is not None else "-"
        print(f"  {row['true_hz']:>9.4f} {f_id:>14} {err:>8}")
    extra = [m for m in result.modal.get("modes", []) if all(
        r["identified_hz"] != m["frequency_hz"] for r in (result.metrics or {}).get("frequencies", []))]
    for m in extra:
        print(f"  {'-':>9} {m['frequency_hz']:>14.4f} {'(extra)':>8}")
    rows = (result.metrics or {}).get("displacement", [])
    axis = result.points.measure_axis
    for r in rows:
        if r["axis"] == axis:
            print(f"demo: {r['point']} d{axis}: RMSE {r['rmse_mm']:.3f} mm, rho {r['rho']:.4f}, R2 {r['r2']:.4f} "
                  f"(peak {r['peak_true_mm']:.1f} mm)")

"""``bladevib analyze BAG_DIR``: the offline instrument (interfaces §2)."""
from __future__ import annotations

import sys
from pathlib import Path

OUTPUTS = ("displacement.csv", "modal.json", "report.html", "metrics.json", "run.json")


def configure(parser) -> None:
    parser.add_argument("bag", type=Path, help="bag directory (metadata.yaml + mcap/sqlite3, optional sidecars)")
    parser.add_argument("--points", type=Path, help="points.yaml (default: BAG_DIR/points.yaml)")
    parser.add_argument("--out", type=Path, default=Path("out"), help="output directory (default: ./out)")
    parser.add_argument("--params", type=Path, help="ROS 2 parameter file of the graph (default: config/graph.yaml)")
    parser.add_argument("--baseline", type=Path, help="modal.json of a previous inspection to compare with")
    parser.add_argument("--image-topic", help="image topic of the camera to analyse (default: the bag's one camera)")
    parser.add_argument("--camera-info-topic", help="its CameraInfo topic (default: <camera namespace>/camera_info)")


def write_outputs(result, out: Path) -> list[Path]:
    """displacement.csv, modal.json, report.html, run.json and (with ground truth) metrics.json.

    Each file is written atomically; the files of an earlier run in ``out`` that
    this run does not write (a metrics.json of a synthetic session) are removed.
    """
    from bladevib_ros.io.modal_json import to_json, write_modal_json
    from bladevib_ros.io.outputs import OutputDir
    from bladevib_ros.io.run_json import run_summary
    from bladevib_ros.io.tables import write_table
    from bladevib_ros.report.html import write_report

    folder = OutputDir(out, OUTPUTS)
    columns, values = result.displacement_table()
    folder.write("displacement.csv", lambda p: write_table(p, result.t_s, columns, values))
    folder.write("modal.json", lambda p: write_modal_json(p, result.modal))
    folder.write("report.html", lambda p: write_report(result, p))
    if result.metrics is not None:
        folder.write_text("metrics.json", to_json(result.metrics))
    folder.write_text("run.json", to_json(run_summary(result)) + "\n")
    folder.remove_stale()
    return folder.written


def run(args) -> int:
    decoder = None
    if (args.bag / "metadata.yaml").is_file():
        # the frame decoder starts first: its start-up runs beside this process's imports (SciPy, the core)
        from bladevib_ros.io.rectified import DecoderWorker

        decoder = DecoderWorker(args.bag, camera=(args.image_topic, args.camera_info_topic))
    try:
        return _analyze(args, decoder)
    finally:
        if decoder is not None:
            decoder.close()


def _analyze(args, decoder) -> int:
    from bladevib_ros.pipeline import PipelineParams
    from bladevib_ros.points_replay import analyze_with_changes  # the points changed at run time applied

    baseline = None
    if args.baseline:
        from bladevib_ros.io.modal_json import read_modal_json

        baseline = read_modal_json(args.baseline)
    params = PipelineParams.from_file(args.params)
    bars = []  # the progress bar, made at the first frame: bad input ends in its one line without one

    def progress(done: int, total: int) -> None:
        if not bars:
            from tqdm import tqdm

            bars.append(tqdm(total=total, unit="frame", desc="analyze", leave=False))
        bars[0].total = total
        bars[0].update(done - bars[0].n)

    try:
        result = analyze_with_changes(args.bag, args.points, params, progress if sys.stderr.isatty() else None, baseline,
                                      (args.image_topic, args.camera_info_topic), decoder)
    finally:
        for bar in bars:
            bar.close()
    written = write_outputs(result, args.out)
    s = result.stats
    modes = ", ".join(f"{m['frequency_hz']:.3f} Hz (ζ {100 * m['damping_ratio']:.2f} %)" for m in result.modal.get("modes", []))
    print(f"analyze: {s.frames_processed} frames, {s.frames_dropped} dropped, {s.frames_undecodable} undecodable; "
          f"modes: {modes or 'none stable'}")
    from bladevib_ros.io.run_json import telemetry_summary

    telemetry = telemetry_summary(result)
    print(f"analyze: telemetry {'fused' if telemetry['used'] else 'not used'}: {telemetry['reason']}")
    for line in result.warnings():
        print(f"bladevib analyze: warning: {line}", file=sys.stderr)
    print("analyze: wrote " + ", ".join(str(p) for p in written))
    return 0

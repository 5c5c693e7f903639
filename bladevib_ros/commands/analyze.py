"""``bladevib analyze BAG_DIR``: the offline instrument (interfaces §2)."""
from __future__ import annotations

import sys
from pathlib import Path


def configure(parser) -> None:
    parser.add_argument("bag", type=Path, help="bag directory (metadata.yaml + mcap/sqlite3, optional sidecars)")
    parser.add_argument("--points", type=Path, help="points.yaml (default: BAG_DIR/points.yaml)")
    parser.add_argument("--out", type=Path, default=Path("out"), help="output directory (default: ./out)")
    parser.add_argument("--params", type=Path, help="ROS 2 parameter file of the graph (default: config/graph.yaml)")
    parser.add_argument("--baseline", type=Path, help="modal.json of a previous inspection to compare with")


def write_outputs(result, out: Path) -> list[Path]:
    """displacement.csv, modal.json, report.html and (with ground truth) metrics.json."""
    from bladevib_ros.io.modal_json import to_json, write_modal_json
    from bladevib_ros.io.tables import write_table
    from bladevib_ros.report.html import write_report

    out.mkdir(parents=True, exist_ok=True)
    columns, values = result.displacement_table()
    written = [out / "displacement.csv", out / "modal.json", out / "report.html"]
    write_table(written[0], result.t_s, columns, values)
    write_modal_json(written[1], result.modal)
    write_report(result, written[2])
    if result.metrics is not None:
        written.append(out / "metrics.json")
        written[-1].write_text(to_json(result.metrics))
    return written


def run(args) -> int:
    from bladevib_ros.pipeline import PipelineParams, analyze_bag

    baseline = None
    if args.baseline:
        from bladevib_ros.io.modal_json import read_modal_json

        baseline = read_modal_json(args.baseline)
    bar = None
    if sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(unit="frame", desc="analyze", leave=False)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        result = analyze_bag(args.bag, args.points, PipelineParams.from_file(args.params),
                             progress if bar else None, baseline)
    finally:
        if bar is not None:
            bar.close()
    written = write_outputs(result, args.out)
    s = result.stats
    modes = ", ".join(f"{m['frequency_hz']:.3f} Hz (ζ {100 * m['damping_ratio']:.2f} %)" for m in result.modal.get("modes", []))
    print(f"analyze: {s.frames_processed} frames, {s.frames_dropped} dropped, {s.frames_undecodable} undecodable; "
          f"modes: {modes or 'none stable'}")
    print("analyze: wrote " + ", ".join(str(p) for p in written))
    return 0



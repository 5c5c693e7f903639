"""The study's tables on the simulator's sessions, end to end (bag → mm → modes).

Per scene the bag is undistorted and tracked once; the four drift-compensation modes
then run on the same tracks. Figures: displacement RMSE (mm), ρ, R² against
ground_truth.csv along the measure axis (the study's Table 1 metrics), frequency
errors against scene.yaml (Tables 2 and 4), peak displacement per point (Table 3),
and the offline real-time factor (video s per processing s), all as
``bladevib analyze`` runs config/graph.yaml.
"""
from __future__ import annotations

import time

import numpy as np
import yaml

from bladevib_ros.bench.machine import fmt


SCENES = ["ideal", "illumination", "complex_background", "far", "hard_mounted", "ambient"]
NEAR_SCENES = ["near", "near_illumination", "near_complex"]  # the study's 2.5 m stand-off (issue 7's RMSE target)
QUICK = {"duration_s": 12.0}
MODES = ["fixed_point", "highpass", "telemetry", "fused"]


def run(quick: bool = False) -> str:
    from dataclasses import replace

    from bladevib_ros.io.points import load_points
    from bladevib_ros.pipeline import PipelineParams, compensate, result_of, track_bag
    from bladevib_ros.sim import ensure_session

    params = PipelineParams.from_file()
    scenes = (SCENES[:3] + ["hard_mounted"] if quick else SCENES) + NEAR_SCENES
    mode_rows, freq_rows, peak_rows, speed_rows = [], [], [], []
    for scene in scenes:
        bag = ensure_session(scene, **(QUICK if quick else {}))
        points = load_points(bag / "points.yaml")
        mm_per_px = float(yaml.safe_load((bag / "scene.yaml").read_text())["mm_per_px_blade"])
        axis = points.measure_axis
        t0 = time.perf_counter()
        tracked = track_bag(bag, points, params.tracker)
        t_track = time.perf_counter() - t0
        video_s = (tracked.tracks[-1].stamp_ns - tracked.tracks[0].stamp_ns) * 1e-9
        for mode in MODES:
            p = replace(params, drift=replace(params.drift, mode=mode))
            t1 = time.perf_counter()
            disp = compensate(tracked, p.drift)
            t_drift = time.perf_counter() - t1
            res = result_of(tracked, disp, p)
            rows = [r for r in res.metrics["displacement"] if r["axis"] == axis]
            rmse_mm = float(np.mean([r["rmse_mm"] for r in rows]))
            mode_rows.append([scene, mode, rmse_mm, rmse_mm / mm_per_px, float(np.min([r["rho"] for r in rows])),
                              float(np.min([r["r2"] for r in rows])), min(r["n"] for r in rows) / len(tracked.tracks),
                              float(np.mean([r["peak_true_mm"] for r in rows]))])
            freqs = res.metrics.get("frequencies", [])
            if mode == params.drift.mode:
                for r in freqs:
                    freq_rows.append([scene, r["true_hz"], r["identified_hz"], r["relative_error"]])
                for r in rows:
                    peak_rows.append([scene, r["point"], r["peak_measured_mm"], r["peak_true_mm"]])
                speed_rows.append([scene, len(tracked.tracks), video_s, t_track, t_drift, video_s / (t_track + t_drift)])
    out = ["## End to end on the simulator's sessions (`bench/pipeline.py`)",
           f"Sessions: {', '.join(scenes)}" + (f" (quick: {QUICK})" if quick else "") + ". Displacement along the measure axis; "
           "RMSE is the mean over the blade points (in px: over the scene's mm/px at the blade), ρ and R² the worst point, "
           "valid the smallest share of the frames with a displacement of a point. The `near` scenes are at the study's "
           "2.5 m stand-off (issue 7: RMSE ≤ 0.15 mm there, ≤ 0.1 px at any stand-off).", "",
           "### Drift-compensation modes per scene", "",
           "| scene | mode | RMSE [mm] | RMSE [px] | ρ (min) | R² (min) | valid | mean peak [mm] |", "|---|---|---|---|---|---|---|---|"]
    out += [f"| {s} | {m} | {fmt(a, 3)} | {fmt(a_px, 3)} | {fmt(b, 4)} | {fmt(c, 4)} | {v:.0%} | {fmt(d, 1)} |"
            for s, m, a, a_px, b, c, v, d in mode_rows]
    out += ["", f"### Natural frequencies ({params.drift.mode} mode)", "", "| scene | true [Hz] | identified [Hz] | error [%] |", "|---|---|---|---|"]
    out += [f"| {s} | {ft:.3f} | {fmt(fm, 4) if fm is not None else 'missed'} | {fmt(100 * e, 3) if e is not None else '–'} |"
            for s, ft, fm, e in freq_rows]
    out += ["", "### Peak displacement per point", "", "| scene | point | measured [mm] | true [mm] |", "|---|---|---|---|"]
    out += [f"| {s} | {p} | {fmt(a, 2)} | {fmt(b, 2)} |" for s, p, a, b in peak_rows]
    out += ["", "### Speed of the offline path (one core each stage, same run)", "",
            "| scene | frames | video [s] | undistort + track [s] | drift [s] | real-time factor |", "|---|---|---|---|---|---|"]
    out += [f"| {s} | {n} | {v:.1f} | {a:.1f} | {b:.2f} | {r:.2f}× |" for s, n, v, a, b, r in speed_rows]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    from bladevib_ros.bench.machine import standalone

    return standalone("pipeline", "End-to-end benchmark", run, argv)


if __name__ == "__main__":
    raise SystemExit(main())

"""Error budget of the end-to-end displacement: which tracks cost the R².

Per scene the bag is undistorted and tracked once (as ``bladevib analyze``), then
the same drift compensation runs on variants of the tracks in which one source of
error is replaced by the simulator's truth (``track_truth.csv``): measured, fixed
points' first-frame offset removed, fixed points true, blade points true, all true.
With all tracks true what remains is the compensation's own error. Figures along
the measure axis: mean RMSE (mm), worst-point ρ and R², largest mean offset (mm).
"""
from __future__ import annotations

import copy

import numpy as np

from bladevib_ros.bench.machine import fmt
from bladevib_ros.bench.pipeline import NEAR_SCENES

SCENES = ["ideal", "illumination", "complex_background", "hard_mounted"] + NEAR_SCENES
QUICK = {"duration_s": 12.0}
VARIANTS = ["measured", "fixed points' first-frame offset removed", "fixed points true", "blade points true",
            "all tracks true"]


def true_tracks(bag, tracked) -> np.ndarray:
    """[frames, points, 2] true positions of the tracked frames (NaN where the truth has no row)."""
    from bladevib_ros.core.metrics import match_stamps
    from bladevib_ros.io.tables import read_table

    truth = read_table(bag / "track_truth.csv")
    t_s = np.array([tr.stamp_ns for tr in tracked.tracks]) * 1e-9
    idx, matched = match_stamps(truth.t_s, t_s)
    xy = np.full((len(t_s), len(tracked.points.points), 2), np.nan)
    for i, p in enumerate(tracked.points.points):
        for a, axis in enumerate("xy"):
            xy[matched, i, a] = truth.column(f"{p.id}_{axis}")[idx[matched]]
    return xy


def variant(tracked, true_xy: np.ndarray, name: str):
    """A copy of ``tracked`` with the error source of ``name`` replaced by the truth."""
    out = copy.deepcopy(tracked)
    fixed = np.array([p.is_fixed for p in tracked.points.points])
    if name == "measured":
        return out
    if name == "fixed points' first-frame offset removed":
        measured = np.array([np.column_stack([tr.x, tr.y]) for tr in tracked.tracks])
        valid = np.array([tr.valid for tr in tracked.tracks])
        err = np.where(valid[:, :, None], measured - true_xy, np.nan)[1:]
        offset = np.nanmean(err, axis=0)
        for tr in out.tracks[1:]:
            tr.x[fixed] -= offset[fixed, 0]
            tr.y[fixed] -= offset[fixed, 1]
        return out
    which = {"fixed points true": fixed, "blade points true": ~fixed, "all tracks true": np.ones_like(fixed)}[name]
    for tr, xy in zip(out.tracks, true_xy):
        known = which & np.isfinite(xy).all(axis=1)
        tr.x[known], tr.y[known] = xy[known, 0], xy[known, 1]
        tr.valid[known] = True
    return out


def scene_rows(scene: str, params, quick: bool) -> list[list]:
    from bladevib_ros.io.points import load_points
    from bladevib_ros.pipeline import compensate, result_of, track_bag
    from bladevib_ros.sim import ensure_session

    bag = ensure_session(scene, **(QUICK if quick else {}))
    points = load_points(bag / "points.yaml")
    tracked = track_bag(bag, points, params.tracker)
    true_xy = true_tracks(bag, tracked)
    axis = points.measure_axis
    rows = []
    for name in VARIANTS:
        v = variant(tracked, true_xy, name)
        res = result_of(v, compensate(v, params.drift), params)
        metric = [r for r in res.metrics["displacement"] if r["axis"] == axis]
        offsets = [np.nanmean(res.displacement_mm(pid, axis) - res.truth[pid][axis]) for pid in res.blade_ids]
        worst = int(np.argmax(np.abs(offsets)))
        rows.append([scene, name, float(np.mean([r["rmse_mm"] for r in metric])), min(r["rho"] for r in metric),
                     min(r["r2"] for r in metric), f"{res.blade_ids[worst]} {offsets[worst]:+.2f}"])
    return rows


def run(quick: bool = False) -> str:
    from bladevib_ros.pipeline import PipelineParams

    params = PipelineParams.from_file()
    rows = [row for scene in SCENES for row in scene_rows(scene, params, quick)]
    out = ["## Error budget of the end-to-end displacement (`bench/budget.py`)", "",
           f"Sessions: {', '.join(SCENES)}" + (f" (quick: {QUICK})" if quick else "") + f", drift mode "
           f"{params.drift.mode}. One tracking per scene; the same drift compensation on tracks with one error "
           "source replaced by the simulator's truth (module docstring). Measure axis, all frames; RMSE the mean "
           "over the blade points, ρ and R² the worst point; offset: the point with the largest mean error.", "",
           "| scene | tracks | RMSE [mm] | ρ (min) | R² (min) | largest mean offset [mm] |", "|---|---|---|---|---|---|"]
    out += [f"| {s} | {v} | {fmt(a, 3)} | {fmt(b, 4)} | {fmt(c, 4)} | {o} |" for s, v, a, b, c, o in rows]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    from bladevib_ros.bench.machine import standalone

    return standalone("budget", "Error budget", run, argv)


if __name__ == "__main__":
    raise SystemExit(main())

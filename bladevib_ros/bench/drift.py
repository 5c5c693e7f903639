"""Drift-compensation benchmark: the four modes under known 6-DoF hover drift.

Sessions with known truth come from :mod:`bladevib_ros.sim.hover`.

    python -m bladevib_ros.bench.drift [--quick]   # writes docs/bench/drift.md
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from bladevib_ros.core.drift import MODES, DriftCompensator, DriftParams
from bladevib_ros.core.filters import highpass_zero_phase
from bladevib_ros.core.types import DisplacementFrame
from bladevib_ros.sim.hover import CONDITIONS, Session, make_session, sim_session

def replay(session: Session, params: DriftParams) -> list[DisplacementFrame]:
    """:func:`feed` into a new compensator."""
    return feed(session, DriftCompensator(session.points, session.camera, params))


def feed(session: Session, comp: DriftCompensator) -> list[DisplacementFrame]:
    """Feed telemetry (as it would arrive, up to each frame's stamp + latency) and frames into ``comp``."""
    tel = session.telemetry
    j = 0
    out = []
    lead_ns = int(0.1 * 1e9)  # telemetry that arrived by the time the frame is processed
    for fr in session.frames:
        while j < len(tel) and tel[j].stamp_ns <= fr.stamp_ns + lead_ns:
            comp.add_telemetry(tel[j])
            j += 1
        if (frame := comp.update(fr)) is not None:
            out.append(frame)
    return out + comp.flush()


def metrics(session: Session, result: list[DisplacementFrame], axis: int = 0, skip_s: float = 2.0) -> dict:
    """RMSE (mm), Pearson rho and R^2 of the measure axis, all blade points pooled.

    The first ``skip_s`` are excluded (the high-pass filter's start-up); NaN
    outputs count in ``valid_fraction`` only.
    """
    est = np.array([[r.dx_mm, r.dy_mm][axis] for r in result])
    tru = session.truth_mm[:, :, axis]
    t = np.array([f.stamp_ns for f in session.frames]) / 1e9
    keep = t >= skip_s
    e, y = est[keep], tru[keep]
    ok = np.isfinite(e)
    err = e[ok] - y[ok]
    rmse = float(np.sqrt(np.mean(err ** 2))) if ok.any() else float("nan")
    rho = float(np.corrcoef(e[ok], y[ok])[0, 1]) if ok.sum() > 2 else float("nan")
    r2 = float(1 - np.sum(err ** 2) / np.sum((y[ok] - y[ok].mean()) ** 2)) if ok.sum() > 2 else float("nan")
    return {"rmse_mm": rmse, "rho": rho, "r2": r2, "valid_fraction": float(ok.mean())}


def max_step_mm(result: list[DisplacementFrame], session: Session, axis: int = 0) -> float:
    """Largest frame-to-frame jump of the error (estimate - truth), mm: a step detector."""
    est = np.array([[r.dx_mm, r.dy_mm][axis] for r in result])
    err = est - session.truth_mm[:, :, axis]
    d = np.abs(np.diff(err, axis=0))
    return float(np.nanmax(d))


def highpass_offline(session: Session, params: DriftParams = DriftParams()) -> list[DisplacementFrame]:
    """The zero-phase (``sosfiltfilt``) counterpart of the ``highpass`` mode, over the whole record."""
    live = replay(session, replace(params, mode="highpass"))
    blade = [i for i, p in enumerate(session.points.points) if not p.is_fixed]
    xy = np.stack([np.column_stack([f.x[blade], f.y[blade]]) for f in session.frames])  # [n, m, 2]
    raw = (xy - xy[0]).reshape(len(xy), -1)
    fs = 1e9 / float(np.median(np.diff([f.stamp_ns for f in session.frames])))
    hp = highpass_zero_phase(raw, fs, params.highpass).reshape(xy.shape)
    s = np.array([r.mm_per_px for r in live])
    s = np.where(np.isfinite(s), s, np.nanmedian(s))
    return [replace(r, dx_mm=s[i] * hp[i, :, 0], dy_mm=s[i] * hp[i, :, 1], valid=np.ones(len(blade), bool))
            for i, r in enumerate(live)]


SIM_SCENES = ("ideal", "illumination", "complex_background", "far", "ambient", "hard_mounted")


def run_sim(quick: bool = False) -> list[str]:
    """Rows of the four modes on the simulator's scenes (tracker noise 0.02 px)."""
    scenes = ("ideal", "hard_mounted") if quick else SIM_SCENES
    duration = 12.0 if quick else 20.0
    rows = ["| scene | stand-off m | mm/px | max drift px | scale change | mode | RMSE mm | RMSE px | rho | R^2 |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for scene in scenes:
        session, truth = sim_session(scene, duration)
        axis = 0 if truth["measure_axis"] == "x" else 1
        params = DriftParams(depth_ratio=truth["mm_per_px_fixed"] / truth["mm_per_px_blade"], smoothing_lag_frames=0)
        results = {mode: replay(session, replace(params, mode=mode)) for mode in MODES}
        results["highpass offline"] = highpass_offline(session, params)
        for mode, res in results.items():
            m = metrics(session, res, axis=axis)
            rows.append(f"| {scene} | {truth['stand_off_m']:g} | {truth['mm_per_px_blade']:.2f} | "
                        f"{truth['max_image_drift_px']:.0f} | {100 * truth['max_scale_change']:.1f} % | {mode} | "
                        f"{m['rmse_mm']:.3f} | {m['rmse_mm'] / truth['mm_per_px_blade']:.3f} | {m['rho']:.4f} | {m['r2']:.4f} |")
    return rows


def run(quick: bool = False) -> str:
    lines = ["## Drift compensation: the four modes", "",
             "Synthetic hover sessions (no rendering): 3 blade points and 2 fixed points (F1-F2 400 mm) at 2.5 m, "
             "f = 1400 px, 60 fps, tracker noise 0.02 px; blade vibration 2.53 / 6.41 / 11.36 Hz (4 / 1 / 0.5 mm); "
             "hover drift up to ~130 px and 4 % range; telemetry: attitude 50 Hz (0.01 deg noise, 0.5 deg bias), "
             "position 30 Hz (0.5 mm noise + 2 mm/sqrt(s) walk), range 20 Hz (2 mm), all stamped 40 ms late. "
             "Measure axis x, all blade points pooled, first 2 s excluded (high-pass start-up). The modes causal "
             "(`smoothing_lag_frames` 0); the default smooths scale and rotation over a few later "
             "frames too (`smoothing_lag_frames`, its own row).", "",
             "| condition | mode | RMSE mm | rho | R^2 | valid | max error step mm |",
             "|---|---|---|---|---|---|---|"]
    duration = 12.0 if quick else 20.0
    from bladevib_ros.pipeline import PipelineParams

    lag = PipelineParams.from_file().drift.smoothing_lag_frames
    rates: dict[str, list[float]] = {mode: [] for mode in MODES}
    for cond in CONDITIONS:
        c = replace(cond, duration_s=duration) if cond.fixed_lost is None else replace(cond, duration_s=max(duration, 16.0))
        session = make_session(c)
        for mode in MODES:
            t0 = time.perf_counter()
            res = replay(session, DriftParams(mode=mode, smoothing_lag_frames=0))
            rates[mode].append(len(res) / (time.perf_counter() - t0))
            m = metrics(session, res)
            lines.append(f"| {c.name} | {mode} | {m['rmse_mm']:.3f} | {m['rho']:.4f} | {m['r2']:.4f} | "
                         f"{m['valid_fraction']:.2f} | {max_step_mm(res, session):.3f} |")
        res = replay(session, DriftParams(mode="fused", smoothing_lag_frames=lag))
        m = metrics(session, res)
        lines.append(f"| {c.name} | fused, {lag}-frame smoothing lag (config/graph.yaml) | {m['rmse_mm']:.3f} | "
                     f"{m['rho']:.4f} | {m['r2']:.4f} | {m['valid_fraction']:.2f} | {max_step_mm(res, session):.3f} |")
        off = highpass_offline(session)
        m = metrics(session, off)
        lines.append(f"| {c.name} | highpass offline (zero phase) | {m['rmse_mm']:.3f} | {m['rho']:.4f} | "
                     f"{m['r2']:.4f} | {m['valid_fraction']:.2f} | {max_step_mm(off, session):.3f} |")
    med = {mode: float(np.median(r)) for mode, r in rates.items()}
    lines += ["", "Throughput (core only, one process, median over the conditions; ratio to `fixed_point`): "
              + ", ".join(f"{mode} {med[mode]:.0f} frames/s ({med[mode] / med['fixed_point']:.2f})" for mode in MODES)
              + ".", ""]
    lines += ["## The simulator's scenes", "",
              "`bladevib_ros.sim.ensure_session(scene, duration_s=...)`: tracks = the simulator's true rectified "
              "positions (`track_truth.csv`) + 0.02 px white tracker noise; telemetry = its `telemetry.tlog` read "
              "with `io.tlog.read_tlog_telemetry` (autopilot noise 0.05 deg, 2 cm, 3 cm range with 1 cm "
              "quantisation, latency 18 ms + jitter); truth = `ground_truth.csv`. `depth_ratio` = tower / blade "
              "distance from the scene (mm_per_px_fixed / mm_per_px_blade). Measure axis of the scene, all blade "
              "points pooled, first 2 s excluded. RMSE px = RMSE mm / (mm/px at the blade). Targets (issue 7): "
              "RMSE <= 0.1 px equivalent (0.15 mm at 2-3 m), rho >= 0.998, R^2 >= 0.995.", ""]
    lines += run_sim(quick)
    lines += ["", "Reading the tables:", "",
              "- `fixed_point` (the study's Eq. 1 as a similarity) is exact for drift in the image plane but "
              "cannot represent the keystone of pan/tilt nor the parallax between tower and blade; it is good only "
              "where the attitude barely moves (ideal synthetic) and degrades with attitude drift.",
              "- `highpass` (causal) cannot remove drift inside the modal band (attitude jitter) and its phase "
              "(63 ms group delay at 2.5 Hz) alone costs ~2 mm against a 4 mm vibration; even the zero-phase "
              "offline filter removes true content below 0.5 Hz (the simulator's release step, the synthetic "
              "truth's offset from the first frame).",
              "- `telemetry` alone is limited by the autopilot: position noise and walk of millimetres to "
              "centimetres are as many millimetres of displacement error.",
              "- `fused` keeps the precision of the fixed points and adds what only telemetry knows (keystone, "
              "parallax, a bridge through a loss). Through a 5 s loss its error is the telemetry's (position "
              "walk), without a step at loss or recovery (the \"max error step\" column is the largest "
              "frame-to-frame change of the error, noise included).", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from bladevib_ros.bench.machine import standalone

    return standalone("drift", "Drift benchmark", run, argv)


if __name__ == "__main__":
    raise SystemExit(main())

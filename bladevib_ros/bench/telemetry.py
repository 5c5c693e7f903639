"""Telemetry checked before it is fused (``core/telemetry_check.py``): aligned, shifted and foreign logs.

Per session the bag is tracked once; the drift stage then runs with its own telemetry
(with and without the check: same numbers), with its stamps moved by each of
:data:`SHIFTS_S` (a wrong clock), and with other flights' telemetry moved to cover the
session (other sessions, the real logs of ``../shared/data/flightlogs``), which must be
refused. Error: RMSE (mm) against ground_truth.csv, mean over the blade points.
"""
from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bladevib_ros.bench.machine import fmt
from bladevib_ros.core.types import TelemetrySample

SCENES = ["ideal", "hard_mounted", "complex_background", "near", "far", "flapwise", "illumination"]
QUICK_SCENES = ["ideal", "hard_mounted"]
DURATION_S = 12.0
SHIFTS_S = (-2.0, 2.0, 5.0)
FLIGHTLOG_WINDOWS_S = (0.0, 40.0, 80.0, 120.0)  # starts of the foreign windows taken from each real log
SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "data"


def dataflash_telemetry(path: Path) -> list[TelemetrySample]:
    """Attitude (ATT) and EKF position (EKF1) of an ArduPilot DataFlash log, stamped on its boot clock."""
    from pymavlink import DFReader

    from bladevib_ros.core import frames

    log = DFReader.DFReader_binary(str(path))
    out = []
    while (m := log.recv_match(type=["ATT", "EKF1"])) is not None:
        t_ns = int(m.TimeMS) * 1_000_000
        if m.get_type() == "ATT":
            q = frames.quaternion_from_rpy(*np.radians([m.Roll, m.Pitch, m.Yaw]))
            out.append(TelemetrySample(t_ns, orientation=frames.orientation_ned_frd_to_enu_flu(q)))
        else:
            out.append(TelemetrySample(t_ns, position_m=frames.position_ned_to_enu(m.PN, m.PE, m.PD)))
    return sorted(out, key=lambda s: s.stamp_ns)


def moved(samples: list[TelemetrySample], shift_ns: int) -> list[TelemetrySample]:
    return [replace(s, stamp_ns=s.stamp_ns + shift_ns) for s in samples]


def onto(samples: list[TelemetrySample], start_ns: int, skip_s: float = 0.0) -> list[TelemetrySample]:
    """``samples`` from ``skip_s`` after their first, moved to begin at ``start_ns``."""
    first = samples[0].stamp_ns + int(skip_s * 1e9)
    return moved([s for s in samples if s.stamp_ns >= first], start_ns - first)


def _sessions(quick: bool) -> list[tuple[str, Path]]:
    from bladevib_ros.paths import bags_dir
    from bladevib_ros.sim import ensure_session

    out = [("demo bag", bags_dir() / "demo")]
    dev = SHARED / "dev_sessions"
    if dev.is_dir():
        out += [(d.name, d) for d in sorted(dev.iterdir()) if (d / "telemetry.tlog").is_file()][: 1 if quick else None]
    return out + [(s, ensure_session(s, duration_s=DURATION_S)) for s in (QUICK_SCENES if quick else SCENES)]


def _foreign_logs() -> list[tuple[str, list[TelemetrySample], float | None]]:
    """(name, samples, the window's start in them; None: as they are) of the real flight logs."""
    from bladevib_ros.io.tlog import read_tlog_telemetry

    logs = SHARED / "flightlogs"
    out = []
    if (logs / "ardupilot_copter33_pixhawk_cmac_log171.bin").is_file():
        df = dataflash_telemetry(logs / "ardupilot_copter33_pixhawk_cmac_log171.bin")
        out += [(f"ArduCopter log +{w:.0f} s", df, w) for w in FLIGHTLOG_WINDOWS_S]
    if (logs / "sitl_arduplane_quadplane_vtol.tlog").is_file():
        sitl = read_tlog_telemetry(logs / "sitl_arduplane_quadplane_vtol.tlog")
        out += [(f"ArduPlane SITL tlog +{w:.0f} s", sitl, w) for w in FLIGHTLOG_WINDOWS_S]
        out.append(("ArduPlane SITL tlog as it is", sitl, None))
    return out


def _rmse(res) -> float:
    rows = [r for r in res.metrics["displacement"] if r["axis"] == res.points.measure_axis]
    return float(np.mean([r["rmse_mm"] for r in rows]))


def run(quick: bool = False) -> str:
    from bladevib_ros.core.telemetry_check import CheckParams, check_telemetry
    from bladevib_ros.io.points import load_points
    from bladevib_ros.pipeline import PipelineParams, PipelineStats, compensate, result_of, track_bag

    params = PipelineParams.from_file()
    check = CheckParams()
    tracked = {}
    for name, bag in _sessions(quick):
        tracked[name] = track_bag(bag, load_points(bag / "points.yaml"), params.tracker)
    real = _foreign_logs()

    def error(tr, telemetry, checked: bool) -> tuple[float, object]:
        s = replace(tr, telemetry=telemetry, stats=PipelineStats())
        res = result_of(s, compensate(s, params.drift, check if checked else None), params)
        return _rmse(res), s.stats.telemetry_check

    aligned_rows, shift_rows, foreign_rows, timing = [], [], [], []
    for name, tr in tracked.items():
        frame_s = float(np.median(np.diff([t.stamp_ns for t in tr.tracks]))) / 1e9
        plain, _ = error(tr, tr.telemetry, False)
        t0 = time.perf_counter()
        decision = check_telemetry(tr.tracks, tr.telemetry, tr.points, tr.camera, params.drift, check)
        timing.append(time.perf_counter() - t0)
        ok, same = error(tr, tr.telemetry, True)
        images_only, _ = error(tr, [], False)
        aligned_rows.append([name, decision.used, decision.estimated_offset_s, decision.agreement, decision.contrast,
                             plain, ok, images_only])
        for shift in SHIFTS_S:
            before, _ = error(tr, moved(tr.telemetry, int(shift * 1e9)), False)
            after, d = error(tr, moved(tr.telemetry, int(shift * 1e9)), True)
            found = d.estimated_offset_s - shift - decision.estimated_offset_s if d.used else None
            shift_rows.append([name, shift, d.used, d.offset_s, found, frame_s, plain, before, after])
        start = tr.telemetry[0].stamp_ns
        foreign = [(f"{other}'s", onto(o.telemetry, start)) for other, o in tracked.items() if other != name]
        foreign += [(label, s if skip is None else onto(s, start, skip)) for label, s, skip in real]
        for k, (label, samples) in enumerate(foreign):
            d = check_telemetry(tr.tracks, samples, tr.points, tr.camera, params.drift, check)
            before = error(tr, samples, False)[0] if k == 0 else None  # one fused foreign log per session
            foreign_rows.append([name, label, not d.used, d.agreement, d.contrast, d.overlap_fraction, before,
                                 images_only if not d.used else None])
    detected = sum(r[2] for r in foreign_rows)
    aligned_ok = sum(r[1] for r in aligned_rows)
    shifts_ok = sum(1 for r in shift_rows if r[2] and r[4] is not None and abs(r[4]) <= r[5] and r[8] <= 1.1 * r[6])
    out = ["## Telemetry checked before it is fused (`bench/telemetry.py`)", "",
           f"Sessions: {', '.join(tracked)} (simulated scenes {DURATION_S:.0f} s). Check settings: {check}. "
           "RMSE along the measure axis, mean over the blade points.", "",
           f"**Summary**: aligned logs accepted {aligned_ok}/{len(aligned_rows)}; shifted logs found within one "
           f"frame period and back within 10 % of the aligned RMSE {shifts_ok}/{len(shift_rows)}; foreign logs "
           f"refused {detected}/{len(foreign_rows)}. The check takes {fmt(float(np.median(timing)), 2)} s "
           f"(median; max {fmt(max(timing), 2)} s) per session.", "",
           "### The session's own telemetry", "",
           "| session | used | peak offset [s] | agreement R | contrast | RMSE unchecked [mm] | RMSE checked [mm] | "
           "RMSE images only [mm] |", "|---|---|---|---|---|---|---|---|"]
    out += [f"| {n} | {'yes' if u else '**no**'} | {fmt(o, 4)} | {fmt(a, 3)} | {fmt(m, 1)} | {fmt(p, 3)} | "
            f"{fmt(c, 3)} | {fmt(i, 3)} |" for n, u, o, a, m, p, c, i in aligned_rows]
    out += ["", "### Shifted telemetry (stamps moved by the shift)", "",
            "Offset error: the peak's offset minus the shift minus the aligned log's peak offset.", "",
            "| session | shift [s] | used | applied [s] | offset error [ms] | frame [ms] | RMSE aligned [mm] | "
            "RMSE shifted, unchecked [mm] | RMSE shifted, checked [mm] |", "|---|---|---|---|---|---|---|---|---|"]
    out += [f"| {n} | {s:+.1f} | {'yes' if u else '**no**'} | {fmt(a, 3)} | {fmt(None if e is None else 1e3 * e, 1)} | "
            f"{1e3 * f:.1f} | {fmt(p, 3)} | {fmt(b, 3)} | {fmt(c, 3)} |" for n, s, u, a, e, f, p, b, c in shift_rows]
    out += ["", "### Telemetry of another flight", "",
            "Moved to begin where the session's own telemetry begins (the last: as it is). RMSE unchecked: "
            "fused without the check (first foreign log of each session only); checked: the images-only result "
            "that a refusal leaves.", "",
            "| session | foreign telemetry | refused | agreement R | contrast | overlap | RMSE unchecked [mm] | "
            "RMSE checked [mm] |", "|---|---|---|---|---|---|---|---|"]
    out += [f"| {n} | {label} | {'yes' if d else '**no**'} | {fmt(a, 3)} | {fmt(m, 2)} | {fmt(o, 2)} | {fmt(b, 3)} | "
            f"{fmt(c, 3)} |" for n, label, d, a, m, o, b, c in foreign_rows]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    from bladevib_ros.bench.machine import standalone

    return standalone("telemetry", "Telemetry check benchmark", run, argv)


if __name__ == "__main__":
    raise SystemExit(main())

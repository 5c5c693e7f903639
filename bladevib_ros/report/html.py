"""report.html: one self-contained page an inspector reads at a glance.

Plots are inline SVG drawn from the data (:mod:`bladevib_ros.report.svgplot`),
images embedded as base64, so the file can be mailed or archived on its own.
"""
from __future__ import annotations

import base64
import html
from pathlib import Path

import cv2
import numpy as np
from scipy import signal

from bladevib_ros.io.run_json import point_quality, telemetry_summary
from bladevib_ros.pipeline import ALONG_EDGE, MEASURED, AnalysisResult
from bladevib_ros.report.modeshapes import mode_shapes_html
from bladevib_ros.report.svgplot import PALETTE, Axes, Trace, heatmap_png

FRAME_WIDTH_PX = 900  # the first frame is embedded at most this wide

_CSS = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;color:#222}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #bbb;padding:.25em .6em;text-align:right}
th{background:#f0f0f0}img{max-width:100%}.warn{color:#a40}.ok{color:#060}.small{color:#666;font-size:.9em}"""


def _missing(v) -> bool:
    return v is None or v == "" or (isinstance(v, float) and not np.isfinite(v))


def _table(header: list[str], rows: list[list]) -> str:
    """An HTML table; a column with no value in any row is left out (an empty column says nothing)."""
    keep = [j for j in range(len(header)) if not all(_missing(r[j]) for r in rows)] if rows else list(range(len(header)))
    header = [header[j] for j in keep]
    rows = [[r[j] for j in keep] for r in rows]

    def cell(v):
        if isinstance(v, float):
            return "–" if not np.isfinite(v) else f"{v:.4g}"
        return "–" if v is None else html.escape(str(v))
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _first_frame(res: AnalysisResult) -> str:
    """The first frame (a JPEG, at most the page's width) with each point's template box and ID drawn on it."""
    frame = res.first_frame
    h, w = frame.shape[:2]
    k = min(1.0, FRAME_WIDTH_PX / w)
    small = cv2.resize(frame, (round(w * k), round(h * k)), interpolation=cv2.INTER_AREA) if k < 1 else frame
    ok, jpeg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 85])
    href = "data:image/jpeg;base64," + base64.b64encode(jpeg.tobytes()).decode() if ok else ""
    fs = max(12.0, 0.018 * w)
    marks = []
    for p in res.points.points:
        colour = PALETTE[9] if p.is_fixed else PALETTE[1]
        marks.append(f'<rect x="{p.x - p.width_px / 2:.1f}" y="{p.y - p.height_px / 2:.1f}" width="{p.width_px}" '
                     f'height="{p.height_px}" fill="none" stroke="{colour}" stroke-width="{fs / 6:.1f}"/>'
                     f'<text x="{p.x:.1f}" y="{p.y - p.height_px / 2 - 4:.1f}" fill="{colour}" text-anchor="middle" '
                     f'font-size="{fs:.0f}" font-weight="bold">{html.escape(p.id)}</text>')
    return (f'<svg viewBox="0 0 {w} {h}" width="{min(w, FRAME_WIDTH_PX)}" style="max-width:100%;height:auto" '
            f'role="img" aria-label="first rectified frame with the monitoring points" '
            f'xmlns="http://www.w3.org/2000/svg" font-family="system-ui,sans-serif">'
            f'<image href="{href}" width="{w}" height="{h}"/>{"".join(marks)}</svg>')


def _time_histories(res: AnalysisResult) -> str:
    """The drift, then per blade point its raw image motion (grey, right axis) and displacement (and truth)."""
    axis = res.points.measure_axis
    t = res.t_s - res.t_s[0]
    plots = [Axes([Trace(t, res.drift_px(axis), PALETTE[4], 0.9)], ylabel=f"UAV drift {axis} [px]",
                  height_px=170, legend=False).svg("UAV drift")]
    for pid in res.blade_ids:
        raw = res.raw_px(pid, axis)
        raw = raw - raw[np.isfinite(raw)][0] if np.isfinite(raw).any() else raw
        traces = [Trace(t, res.displacement_mm(pid, axis), PALETTE[0], 0.9, "compensated")]
        if res.truth is not None and axis in res.truth.get(pid, {}):  # an axis left empty has no truth row
            traces.append(Trace(t, res.truth[pid][axis], PALETTE[3], 0.8, "truth", opacity=0.7))
        plots.append(Axes(traces, ylabel=f"{pid} d{axis} [mm]", height_px=170, right=[Trace(t, raw, "#b3b3b3", 0.7)],
                          right_label="raw [px]", xlabel="time [s]" if pid == res.blade_ids[-1] else "")
                     .svg(f"{pid} displacement"))
    return '<div data-testid="time-histories">' + "".join(plots) + "</div>"


def _fmax_hz(res: AnalysisResult) -> float:
    """Upper end of the frequency axes: 1.5x the highest mode (a quarter of the sampling rate without modes)."""
    fs = res.sample_rate_hz
    return min(fs / 2, 1.5 * max([m["frequency_hz"] for m in res.modal.get("modes", [])] or [fs / 4]))


def _psd(res: AnalysisResult) -> str:
    fs = res.sample_rate_hz
    fmax = _fmax_hz(res)
    traces = []
    for j, pid in enumerate(res.blade_ids):
        y = res.displacement_mm(pid, res.points.measure_axis)
        y = np.nan_to_num(y - np.nanmean(y))
        f, p = signal.welch(y, fs=fs, nperseg=min(len(y), int(fs * 20)))
        keep = f <= fmax
        traces.append(Trace(f[keep], p[keep], PALETTE[j % len(PALETTE)], 1.0, pid))
    modes = [(m["frequency_hz"], f"{m['frequency_hz']:.3f} Hz") for m in res.modal.get("modes", [])]
    return Axes(traces, "frequency [Hz]", "PSD [mm²/Hz]", logy=True, xlim=(0, fmax), vlines=modes).svg(
        "power spectral density")


def _spectrogram(res: AnalysisResult) -> str:
    """Spectrogram of the most moving blade point, with the modes of every sliding window as white dots."""
    fs = res.sample_rate_hz
    pid = res.blade_ids[int(np.argmax([np.nanstd(res.displacement_mm(p, res.points.measure_axis)) for p in res.blade_ids]))]
    y = np.nan_to_num(res.displacement_mm(pid, res.points.measure_axis))
    nper = min(len(y), int(fs * 8))
    f, tt, s = signal.spectrogram(y - y.mean(), fs=fs, nperseg=nper, noverlap=int(nper * 0.9))
    fmax = _fmax_hz(res)
    keep = f <= fmax
    db = 10 * np.log10(s[keep] + 1e-20)
    # the cells' edges: pcolormesh's "auto" shading centres each cell on its (t, f)
    dt = tt[1] - tt[0] if len(tt) > 1 else nper / fs
    xlim = (tt[0] - dt / 2, tt[-1] + dt / 2)
    df = f[1] - f[0]
    ylim = (f[0] - df / 2, f[keep][-1] + df / 2)
    t0 = res.t_s[0]
    wt = [w["t_end_s"] - t0 for w in res.modal.get("windows", []) for _ in w.get("modes", [])]
    wf = [m["frequency_hz"] for w in res.modal.get("windows", []) for m in w.get("modes", [])]
    dots = Trace(np.array(wt), np.array(wf), "#fff", 0.0, marker_px=2.0)
    return Axes([dots], "time [s]", f"frequency [Hz] ({pid})", xlim=xlim, ylim=ylim, image=heatmap_png(db),
                legend=False).svg("frequency history")


def _shapes(res: AnalysisResult) -> str:
    modes = res.modal.get("modes", [])
    if not modes:
        return '<p class="small">No mode, no shape.</p>'
    ids = res.blade_ids
    x = np.arange(len(ids), dtype=float)
    traces = [Trace(x, np.array([m["shape"].get(p, np.nan) for p in ids], dtype=float), PALETTE[j % len(PALETTE)], 1.5,
                    f"{m['frequency_hz']:.3f} Hz", marker_px=4.0) for j, m in enumerate(modes)]
    return Axes(traces, ylabel="normalised shape", height_px=300, xlim=(-0.3, len(ids) - 0.7), hline=0.0,
                xticks=list(zip(x, ids))).svg("mode shapes along the blade")


def _modes_table(res: AnalysisResult) -> str:
    rows = []
    for m in res.modal.get("modes", []):
        flags = list(m.get("flags") or []) + (["possible alias"] if m.get("possible_alias") else [])
        std = m.get("damping_std")
        rows.append([m["frequency_hz"], m.get("frequency_std_hz"), 100 * m["damping_ratio"],
                     100 * std if std is not None else None, m.get("snr_db"), m.get("method"), ", ".join(flags)])
    if not rows:
        why = res.modal.get("error")
        return f'<p class="warn">No stable mode was identified{": " + html.escape(why) if why else "."}</p>'
    return _table(["frequency [Hz]", "± 1σ [Hz]", "damping [%]", "± 1σ [%]", "SNR [dB]", "method", "flags"], rows)


def _baseline(res: AnalysisResult) -> str:
    rows = [[m["frequency_hz"], m["baseline"]["frequency_hz"], m["baseline"]["shift_pct"], m["baseline"]["mac"],
             "ALARM" if m["baseline"]["alarm"] else "ok"] for m in res.modal.get("modes", []) if m.get("baseline")]
    if not rows:
        return ""
    return "<h2>Comparison with the baseline inspection</h2>" + _table(
        ["now [Hz]", "baseline [Hz]", "shift [%]", "MAC", "alarm"], rows)


def _metrics(res: AnalysisResult) -> str:
    if not res.metrics:
        return ""
    m = res.metrics
    parts = ["<h2>Error against ground truth</h2>"]
    parts.append(_table(["point", "axis", "RMSE [mm]", "ρ", "R²", "peak meas. [mm]", "peak true [mm]"],
                        [[r["point"], r["axis"], r["rmse_mm"], r["rho"], r["r2"], r["peak_measured_mm"], r["peak_true_mm"]]
                         for r in m.get("displacement", [])]))
    if m.get("frequencies"):
        def pct(v):
            return 100 * v if v is not None else None
        parts.append(_table(["true [Hz]", "identified [Hz]", "error [%]", "true ζ [%]", "identified ζ [%]", "ζ error [%]",
                             "MAC"],
                            [[r["true_hz"], r["identified_hz"] if r["identified_hz"] is not None else "missed",
                              pct(r["relative_error"]), pct(r.get("true_damping")), pct(r.get("identified_damping")),
                              pct(r.get("damping_relative_error")), r.get("mac")] for r in m["frequencies"]]))
        parts.append('<p class="small">ζ error is relative to the true damping ratio. Under ambient excitation '
                     "damping is far less certain than frequency (c.o.v. ≈ √(1/(2π ζ f T)), Au): compare it with "
                     "the ± 1σ of the mode table.</p>")
    return "".join(parts)


def _points_quality(res: AnalysisResult) -> str:
    """Per point: how often tracked, the tracker's confidence, the displacement's noise, which axes are measured."""
    q = point_quality(res)
    rows = [[pid, e["role"], 100 * e["tracked_fraction"], e["mean_confidence"], e["noise_mm"],
             ", ".join(a for a, v in (e["axes"] or {}).items() if v == MEASURED) or None]
            for pid, e in q.items()]
    edge = [pid for pid, e in q.items() if e["axes"] and ALONG_EDGE in e["axes"].values()]
    text = ""
    if edge:
        text = (f'<p class="small">{", ".join(edge)} sit on an edge: the tracker measures them across the edge only '
                "(the aperture problem: along an edge the image looks the same, so motion along it cannot be seen). "
                "Their displacement is given on the image axis nearer the edge's normal; the other axis is left "
                "empty in displacement.csv rather than filled with the projection of the same measurement.</p>")
    noise = ('<p class="small">Noise: RMS of the white floor of the displacement spectrum above 1.5× the highest '
             "mode, over the whole band; – when the modes leave no band above them to read it in.</p>")
    return _table(["point", "role", "tracked [%]", "mean confidence", "noise [mm]", "measured axes"], rows) + text + noise


def _telemetry(res: AnalysisResult) -> str:
    t = telemetry_summary(res)
    cls = "ok" if t.get("used") else "warn"
    facts = [f"{k.replace('_', ' ')} {v:.3g}" if isinstance(v, float) else f"{k.replace('_', ' ')} {v}"
             for k, v in t.items() if k not in ("used", "reason", "warning") and v is not None]
    return (f'<p class="{cls}">Telemetry {"fused" if t.get("used") else "not used"}: {html.escape(str(t.get("reason")))}'
            f'{"" if not t.get("warning") else " — " + html.escape(str(t["warning"]))}</p>'
            + (f'<p class="small">{html.escape("; ".join(facts))}</p>' if facts else ""))


def write_report(res: AnalysisResult, path: str | Path) -> None:
    s = res.stats
    flags = [f"{s.frames_processed} frames processed, {s.frames_dropped} dropped (stamp gaps), "
             f"{s.frames_undecodable} undecodable, {s.stamps_backwards} stamps going backwards",
             f"sampling {res.sample_rate_hz:.2f} Hz, record {res.t_s[-1] - res.t_s[0]:.1f} s"]
    flags += res.warnings()
    body = [f"<h1>Blade vibration report — {html.escape(res.bag_dir.name)}</h1>",
            f'<p class="small">{html.escape(str(res.bag_dir))}; drift mode {html.escape(res.drift_mode)}; '
            f"measure axis {res.points.measure_axis}</p>",
            "<h2>Identified modes</h2>", _modes_table(res), _baseline(res),
            _metrics(res),
            "<h2>Drift and telemetry</h2>", _telemetry(res),
            "<h2>Monitoring points (first rectified frame)</h2>", _first_frame(res), _points_quality(res),
            "<h2>Displacement time histories</h2>",
            '<p class="small">Top: estimated UAV-induced image drift. Below, per point: raw image motion (grey, right axis) '
            "and the drift-compensated displacement in mm (blue), with the truth in red where known.</p>",
            _time_histories(res),
            "<h2>Power spectral density</h2>", _psd(res),
            "<h2>Frequency history (sliding windows)</h2>", _spectrogram(res),
            "<h2>Mode shapes along the blade</h2>", _shapes(res), mode_shapes_html(res.first_frame, res.points, res.modal),
            "<h2>What was dropped or flagged</h2><ul>" + "".join(f"<li>{html.escape(f)}</li>" for f in flags) + "</ul>"]
    Path(path).write_text(f"<!doctype html><html><head><meta charset='utf-8'><title>bladevib report</title>"
                          f"<style>{_CSS}</style></head><body>{''.join(body)}</body></html>")

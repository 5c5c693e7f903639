"""Closely spaced modes: a simulated ambient test of a 5-channel frame, through ``bladevib modal``.

Synthetic (no real record with close modes is in ../shared/data): the frame of
sim/modal_records.py (``FRAME``, ``frame_record``), 8 modes between 1.2 and 9.7 Hz, the
first two 0.2 Hz apart with orthogonal shapes, coloured forcing, acceleration output.
"""
from __future__ import annotations

import contextlib
import io
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bladevib_ros.sim.modal_records import FRAME, frame_record


@dataclass
class FrameRun:
    duration_s: float
    seed: int
    freq_hz: list  # identified, matched to each true mode (NaN: missed)
    damping: list
    mac: list
    std_hz: list  # reported frequency_std_hz (model, Au's floor and the segments' spread)
    model_std_hz: list  # the whole record's own: Au's floor and the model-order scatter (core.modal.identify)
    au_std_hz: list  # Au's floor alone
    n_reported: int
    spurious: int  # reported modes in the true modes' band that match no true mode


def run_cli(duration_s: float, seed: int, folder: Path) -> FrameRun:
    """One record written as ``t,x1,..,c2`` and identified by ``bladevib modal`` (no band, no order given)."""
    from bladevib_ros.cli import main
    from bladevib_ros.core.modal import identify
    from bladevib_ros.core.ssi import mac
    from bladevib_ros.io.tables import write_table

    t, acc = frame_record(duration_s, seed)
    csv, out = folder / f"frame_{duration_s:g}s_{seed}.csv", folder / f"frame_{duration_s:g}s_{seed}.json"
    write_table(csv, t, FRAME.channels, acc)
    with contextlib.redirect_stdout(io.StringIO()):
        code = main(["modal", str(csv), "--out", str(out)])
    modes = json.loads(out.read_text())["modes"] if code == 0 else []
    f = np.array([m["frequency_hz"] for m in modes])
    own = identify(t, acc, FRAME.channels).modes  # the same modes, uncertainty before the segments
    own_f = np.array([md.frequency_hz for md in own])
    shapes = [np.array([m["shape"].get(c, np.nan) for c in FRAME.channels]) for m in modes]
    used: set[int] = set()
    got_f, got_z, got_mac, got_std, got_model, got_au = [], [], [], [], [], []
    for k, ft in enumerate(FRAME.freq_hz):
        near = [j for j in range(f.size) if j not in used and abs(f[j] / ft - 1) <= 0.05]
        j = max(near, key=lambda j: mac(shapes[j], FRAME.shapes[k]), default=None)
        if j is None:
            for got in (got_f, got_z, got_mac, got_std, got_model, got_au):
                got.append(np.nan)
            continue
        used.add(j)
        md = modes[j]
        got_f.append(float(f[j])), got_z.append(float(md["damping_ratio"])), got_mac.append(mac(shapes[j], FRAME.shapes[k]))
        got_std.append(float(md["frequency_std_hz"])), got_au.append(float(md["au_frequency_cov"]) * float(f[j]))
        got_model.append(own[int(np.argmin(np.abs(own_f - f[j])))].frequency_std_hz)
    in_band = [j for j in range(f.size) if 0.9 * FRAME.freq_hz[0] <= f[j] <= 1.1 * FRAME.freq_hz[-1]]
    return FrameRun(duration_s, seed, got_f, got_z, got_mac, got_std, got_model, got_au, len(modes), len(set(in_band) - used))


def bench_frame(trials: int, summary: dict, durations_s=(240.0, 60.0)) -> str:
    """The close-mode frame, ``trials`` independent records per length (module docstring)."""
    from bladevib_ros.core.identification import au_cov

    rows, calib = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for T in durations_s:
            runs = [run_cli(T, 7000 + s, Path(tmp)) for s in range(trials)]
            F = np.array([r.freq_hz for r in runs])
            Z = np.array([r.damping for r in runs])
            M = np.array([r.mac for r in runs])
            spur = [r.spurious for r in runs]
            err_hz = F - np.asarray(FRAME.freq_hz)[None, :]
            for name, std in (("Au's floor alone", np.array([r.au_std_hz for r in runs])),
                              ("whole record only (Au's floor, model-order scatter)", np.array([r.model_std_hz for r in runs])),
                              ("reported frequency_std_hz (with the segments)", np.array([r.std_hz for r in runs]))):
                zs = np.abs(err_hz / std)[np.isfinite(err_hz)]
                calib.append(f"| {T:g} | {name} | {np.sqrt(np.mean(zs ** 2)):.2f} | {100 * np.mean(zs <= 1):.0f} | "
                             f"{100 * np.mean(zs <= 2):.0f} | {zs.max():.1f} |")
                summary.setdefault("frame_calibration", []).append((T, name, float(np.mean(zs <= 2))))
            target = 0.3 if T >= 240 else 0.5
            worst_all, ratios = 0.0, []
            for k, (ft, zt) in enumerate(zip(FRAME.freq_hz, FRAME.damping)):
                e = 100 * np.abs(F[:, k] / ft - 1)
                ez = 100 * (Z[:, k] / zt - 1)
                found = np.isfinite(e)
                worst = float(np.nanmax(e)) if found.any() else float("nan")
                worst_all = max(worst_all, worst if found.all() else np.inf)
                au = 100 * au_cov(ft, zt, T)[0]
                rms_au = float(np.sqrt(np.nanmean(e ** 2))) / au if found.any() else float("nan")
                ratios.append(rms_au)
                rows.append(f"| {T:g} | {ft:.2f} | {100 * zt:.1f} | {found.sum()}/{trials} | "
                            f"{float(np.nanmedian(e)) if found.any() else float('nan'):.3f} | **{worst:.3f}** | {au:.3f} | {rms_au:.2f} | "
                            f"{float(np.nanmedian(np.abs(ez))) if found.any() else float('nan'):.0f} | "
                            f"{float(np.nanmin(M[:, k])) if found.any() else float('nan'):.3f} |")
            rows.append(f"| {T:g} | spurious in 1.1–10.6 Hz per record | | | max {max(spur)} (median {int(np.median(spur))}) "
                        f"| | | | | |")
            summary.setdefault("frame", []).append((T, target, worst_all, max(spur), max(ratios)))
    return ("### Closely spaced modes: simulated 5-channel frame (synthetic), through `bladevib modal`\n\n"
            "No real ambient record with closely spaced modes is in ../shared/data: this one is simulated "
            "(bladevib_ros/sim/modal_records.py, `FRAME`). 8 modes 1.20–9.67 Hz, the first two 0.2 Hz apart with "
            "orthogonal shapes, ζ 1.0–1.8 %; 5 acceleration channels at 50 Hz; coloured excitation (5 independent "
            "forces, white noise through a 2 Hz first-order low-pass, entering through the shapes) and pink + white "
            f"measurement noise at 5 % of each channel's RMS; {trials} independent records per length, each written as "
            "a CSV and given to `bladevib modal` with no band, order or window. Errors are absolute, in %; "
            "`Au` is Au's c.o.v. √(ζ/(2πfT)), the floor of any estimator's scatter, and `RMS/Au` the RMS error over the records "
            "in that unit. Targets: every mode within 0.3 % from 240 s, "
            "0.5 % from 60 s, at most 2 spurious modes in the band.\n\n"
            "| T (s) | f (Hz) | ζ (%) | found | median |error| (%) | worst |error| (%) | Au c.o.v. (%) | RMS/Au | "
            "median |ζ error| (% rel.) | min MAC |\n|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n\n"
            "How far to trust the reported uncertainty: |error| / σ over every mode and record (8 modes × "
            f"{trials} records per length), σ Au's floor alone, the whole record's own (the larger of Au's floor and the "
            "model-order scatter: `core.modal.identify`) or the reported `frequency_std_hz` (also at least the spread of "
            "the record's four segments, each identified alone, over √4: core/modal.py `segment_spread`). A calibrated σ has RMS |error|/σ "
            "≈ 1, 68 % within 1σ, 95 % within 2σ.\n\n"
            "| T (s) | σ | RMS |error|/σ | within 1σ (%) | within 2σ (%) | max |error|/σ |\n|---|---|---|---|---|---|\n"
            + "\n".join(calib) + "\n")

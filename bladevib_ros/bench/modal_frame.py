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


def floor_probability(duration_s: float, target_pct: float, records: int) -> tuple[np.ndarray, float]:
    """Probability that an unbiased estimator whose scatter is exactly Au's floor puts every mode of
    :data:`FRAME` within ``target_pct`` in ``records`` independent records: per mode
    ``P_k = 2Φ(target/σ_k) − 1`` (σ_k Au's c.o.v.), every mode of every record ``(∏ P_k)^records``."""
    from scipy.stats import norm

    from bladevib_ros.core.identification import au_cov

    sigma = np.array([100 * au_cov(f, z, duration_s)[0] for f, z in zip(FRAME.freq_hz, FRAME.damping)])
    p_mode = 2 * norm.cdf(target_pct / sigma) - 1
    return p_mode, float(np.prod(p_mode) ** records)


def bench_bias(records: int, durations_s=(240.0, 60.0)) -> str:
    """Signed errors of ``core.modal.identify`` on ``records`` frame records per length: bias or scatter.

    Mean signed error with its standard error (a bias shows as |mean| ≫ s.e. in one sign), and
    RMS/Au with its 90 % interval (χ² with ``n`` degrees of freedom, errors taken Gaussian)."""
    from scipy.stats import chi2

    from bladevib_ros.core.identification import au_cov
    from bladevib_ros.core.modal import identify
    from bladevib_ros.core.ssi import mac

    rows = []
    ten = [float(np.sqrt(10 / chi2.ppf(q, 10))) for q in (0.95, 0.05)]  # the interval of a 10-record RMS/Au
    for T in durations_s:
        err = np.full((records, len(FRAME.freq_hz)), np.nan)
        for s in range(records):
            t, acc = frame_record(T, 9000 + s)
            modes = identify(t, acc, FRAME.channels).modes
            for k, ft in enumerate(FRAME.freq_hz):
                near = [md for md in modes if abs(md.frequency_hz / ft - 1) <= 0.05]
                if near:
                    err[s, k] = 100 * (max(near, key=lambda md: mac(md.shape, FRAME.shapes[k])).frequency_hz / ft - 1)
        target = 0.3 if T >= 240 else 0.5
        p_mode, _ = floor_probability(T, target, 1)
        for k, (ft, zt) in enumerate(zip(FRAME.freq_hz, FRAME.damping)):
            e = err[np.isfinite(err[:, k]), k]
            n, au = e.size, 100 * au_cov(ft, zt, T)[0]
            r = float(np.sqrt(np.mean(e ** 2))) / au
            lo, hi = r * np.sqrt(n / chi2.ppf(0.95, n)), r * np.sqrt(n / chi2.ppf(0.05, n))
            se = float(np.std(e, ddof=1) / np.sqrt(n))
            rows.append(f"| {T:g} | {ft:.2f} | {n}/{records} | {np.mean(e):+.3f} ± {se:.3f} | {np.mean(e) / se:+.1f} | "
                        f"{100 * np.mean(e > 0):.0f} | {au:.3f} | **{r:.2f}** ({lo:.2f}–{hi:.2f}) | "
                        f"{100 * np.mean(np.abs(e) <= target):.0f} | {100 * p_mode[k]:.0f} |")
    return ("Bias or scatter: `core.modal.identify` (the modes `bladevib modal` reports) on "
            f"{records} further records per length (seeds of their own). A bias shows as a mean signed error "
            "many standard errors (t) from zero, one sign in most records; scatter as RMS/Au above 1 with a "
            "mean near zero. RMS/Au with its 90 % interval (χ², errors Gaussian): from 10 records it spans "
            f"{ten[0]:.2f}–{ten[1]:.2f} × the measured value. Last columns: records with the mode within the target (0.3 % at 240 s, 0.5 % "
            "at 60 s), and the probability of that for an unbiased estimator at Au's floor, 2Φ(target/σ) − 1.\n\n"
            "| T (s) | f (Hz) | found | mean error ± s.e. (%) | t | error > 0 (%) | Au c.o.v. (%) | RMS/Au (90 %) | "
            "within target (%) | at Au's floor (%) |\n|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n")


def bench_frame(trials: int, summary: dict, durations_s=(240.0, 60.0), bias_records: int = 100) -> str:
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
            summary.setdefault("frame", []).append((T, target, worst_all, max(spur), max(ratios),
                                                    floor_probability(T, target, trials)[1]))
    return ("### Closely spaced modes: simulated 5-channel frame (synthetic), through `bladevib modal`\n\n"
            "No real ambient record with closely spaced modes is in ../shared/data: this one is simulated "
            "(bladevib_ros/sim/modal_records.py, `FRAME`). 8 modes 1.20–9.67 Hz, the first two 0.2 Hz apart with "
            "orthogonal shapes, ζ 1.0–1.8 %; 5 acceleration channels at 50 Hz; coloured excitation (5 independent "
            "forces, white noise through a 2 Hz first-order low-pass, entering through the shapes) and pink + white "
            f"measurement noise at 5 % of each channel's RMS; {trials} independent records per length, each written as "
            "a CSV and given to `bladevib modal` with no band, order or window. Errors are absolute, in %; "
            "`Au` is Au's c.o.v. √(ζ/(2πfT)), the floor of any estimator's scatter, and `RMS/Au` the RMS error over the records "
            "in that unit. Targets: every mode within 0.3 % from 240 s, "
            "0.5 % from 60 s, at most 2 spurious modes in the band. An unbiased estimator whose scatter is Au's floor "
            f"meets the 240 s target in all {trials} records with probability "
            f"{floor_probability(240.0, 0.3, trials)[1]:.1e}, the 60 s one with {floor_probability(60.0, 0.5, trials)[1]:.1e} "
            "(∏ over modes and records of 2Φ(target/σ) − 1): the two 0.2 Hz-apart modes alone have σ ≈ 0.26 % at 240 s.\n\n"
            "| T (s) | f (Hz) | ζ (%) | found | median |error| (%) | worst |error| (%) | Au c.o.v. (%) | RMS/Au | "
            "median |ζ error| (% rel.) | min MAC |\n|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n\n"
            "How far to trust the reported uncertainty: |error| / σ over every mode and record (8 modes × "
            f"{trials} records per length), σ Au's floor alone, the whole record's own (the larger of Au's floor and the "
            "model-order scatter: `core.modal.identify`) or the reported `frequency_std_hz` (also at least the spread of "
            "the record's four segments, each identified alone, over √4: core/modal.py `segment_spread`). A calibrated σ has RMS |error|/σ "
            "≈ 1, 68 % within 1σ, 95 % within 2σ.\n\n"
            "| T (s) | σ | RMS |error|/σ | within 1σ (%) | within 2σ (%) | max |error|/σ |\n|---|---|---|---|---|---|\n"
            + "\n".join(calib) + "\n\n" + (bench_bias(bias_records, durations_s) if bias_records else ""))

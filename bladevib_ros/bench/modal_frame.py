"""Closely spaced modes: a simulated ambient test of a 5-channel frame, through ``bladevib modal``.

Synthetic (no real record with close modes is in ../shared/data): 8 modes between
1.2 and 9.7 Hz, the first two 0.2 Hz apart with orthogonal shapes; five channels at
50 Hz; forcing is white noise through a first-order 2 Hz low-pass, entering through
the shapes; measurement noise pink plus white (5 % of RMS). Each mode a ZOH
oscillator at 20× the rate; output the acceleration ``q̈ = f − 2ζω q̇ − ω² q``.
"""
from __future__ import annotations

import contextlib
import io
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.signal import cont2discrete, lfilter

FS_HZ = 50.0
FREQ_HZ = np.array([1.20, 1.40, 2.62, 3.45, 4.02, 6.68, 7.62, 9.67])
DAMPING = np.array([0.012, 0.015, 0.010, 0.013, 0.016, 0.011, 0.014, 0.018])
# Channels: x and y at level 1, x and y at level 2, x at a corner of level 2 (torsion moves it).
SHAPES = np.array([
    [0.45, 0.00, 1.00, 0.00, 0.90],    # 1st bending along x
    [0.00, 0.45, 0.00, 1.00, 0.15],    # 1st bending along y, 0.2 Hz above
    [0.10, 0.05, 0.20, 0.10, 1.00],    # 1st torsion
    [1.00, 0.00, -0.55, 0.00, -0.35],  # 2nd bending along x
    [0.00, 1.00, 0.00, -0.55, 0.20],   # 2nd bending along y
    [0.15, 0.10, -0.25, -0.15, 1.00],  # 2nd torsion
    [1.00, 0.00, 0.70, 0.00, -0.80],   # 3rd bending along x
    [0.00, 1.00, 0.00, 0.75, -0.40],   # 3rd bending along y
])
CHANNELS = ["x1", "y1", "x2", "y2", "c2"]


@dataclass
class FrameRun:
    duration_s: float
    seed: int
    freq_hz: list  # identified, matched to each true mode (NaN: missed)
    damping: list
    mac: list
    n_reported: int
    spurious: int  # reported modes in the true modes' band that match no true mode


def frame_record(duration_s: float, seed: int, noise_fraction: float = 0.05,
                 fine_factor: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, acceleration[n, 5]) of the frame under coloured ambient forcing (module docstring)."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / (FS_HZ * fine_factor)
    n = int(round(duration_s * FS_HZ))
    warm = int(5.0 / (2 * np.pi * np.min(DAMPING * FREQ_HZ)) / dt)
    n_fine = n * fine_factor + warm
    a_lp = np.exp(-2 * np.pi * 2.0 * dt)
    F = lfilter([1 - a_lp], [1, -a_lp], rng.normal(0, 1, (n_fine, len(CHANNELS))), axis=0)
    modal_force = F @ SHAPES.T  # [n_fine, K]
    acc = np.zeros((n, len(CHANNELS)))
    for k, (f, z) in enumerate(zip(FREQ_HZ, DAMPING)):
        w = 2 * np.pi * f
        u = modal_force[:, k]
        disp, vel = (cont2discrete((num, [1.0, 2 * z * w, w * w]), dt, method="zoh")[:2] for num in ([1.0], [1.0, 0.0]))
        q = lfilter(disp[0].ravel(), disp[1], u)
        qd = lfilter(vel[0].ravel(), vel[1], u)
        qdd = u - 2 * z * w * qd - w * w * q
        acc += np.outer(qdd[warm::fine_factor][:n], SHAPES[k])
    rms = acc.std(axis=0)
    pink = _pink(rng, n, len(CHANNELS))
    noise = (pink / pink.std(axis=0) + rng.normal(0, 1, acc.shape)) / np.sqrt(2)
    return np.arange(n) / FS_HZ, acc + noise_fraction * rms * noise


def _pink(rng: np.random.Generator, n: int, m: int) -> np.ndarray:
    """1/f noise by shaping white noise in the frequency domain."""
    X = np.fft.rfft(rng.normal(0, 1, (n, m)), axis=0)
    f = np.fft.rfftfreq(n)
    f[0] = f[1]
    return np.fft.irfft(X / np.sqrt(f)[:, None], n, axis=0)


def run_cli(duration_s: float, seed: int, folder: Path) -> FrameRun:
    """One record written as ``t,x1,..,c2`` and identified by ``bladevib modal`` (no band, no order given)."""
    from bladevib_ros.cli import main
    from bladevib_ros.core.ssi import mac
    from bladevib_ros.io.tables import write_table

    t, acc = frame_record(duration_s, seed)
    csv, out = folder / f"frame_{duration_s:g}s_{seed}.csv", folder / f"frame_{duration_s:g}s_{seed}.json"
    write_table(csv, t, CHANNELS, acc)
    with contextlib.redirect_stdout(io.StringIO()):
        code = main(["modal", str(csv), "--out", str(out)])
    modes = json.loads(out.read_text())["modes"] if code == 0 else []
    f = np.array([m["frequency_hz"] for m in modes])
    shapes = [np.array([m["shape"].get(c, np.nan) for c in CHANNELS]) for m in modes]
    used: set[int] = set()
    got_f, got_z, got_mac = [], [], []
    for k, ft in enumerate(FREQ_HZ):
        near = [j for j in range(f.size) if j not in used and abs(f[j] / ft - 1) <= 0.05]
        j = max(near, key=lambda j: mac(shapes[j], SHAPES[k]), default=None)
        if j is None:
            got_f.append(np.nan), got_z.append(np.nan), got_mac.append(np.nan)
            continue
        used.add(j)
        got_f.append(float(f[j])), got_z.append(float(modes[j]["damping_ratio"])), got_mac.append(mac(shapes[j], SHAPES[k]))
    in_band = [j for j in range(f.size) if 0.9 * FREQ_HZ[0] <= f[j] <= 1.1 * FREQ_HZ[-1]]
    return FrameRun(duration_s, seed, got_f, got_z, got_mac, len(modes), len(set(in_band) - used))


def bench_frame(trials: int, summary: dict, durations_s=(240.0, 60.0)) -> str:
    """The close-mode frame, ``trials`` independent records per length (module docstring)."""
    from bladevib_ros.core.identification import au_cov

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for T in durations_s:
            runs = [run_cli(T, 7000 + s, Path(tmp)) for s in range(trials)]
            F = np.array([r.freq_hz for r in runs])
            Z = np.array([r.damping for r in runs])
            M = np.array([r.mac for r in runs])
            spur = [r.spurious for r in runs]
            target = 0.3 if T >= 240 else 0.5
            worst_all, ratios = 0.0, []
            for k, (ft, zt) in enumerate(zip(FREQ_HZ, DAMPING)):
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
            "(bladevib_ros/bench/modal_frame.py). 8 modes 1.20–9.67 Hz, the first two 0.2 Hz apart with "
            "orthogonal shapes, ζ 1.0–1.8 %; 5 acceleration channels at 50 Hz; coloured excitation (5 independent "
            "forces, white noise through a 2 Hz first-order low-pass, entering through the shapes) and pink + white "
            f"measurement noise at 5 % of each channel's RMS; {trials} independent records per length, each written as "
            "a CSV and given to `bladevib modal` with no band, order or window. Errors are absolute, in %; "
            "`Au` is Au's c.o.v. √(ζ/(2πfT)), the floor of any estimator's scatter, and `RMS/Au` the RMS error over the records "
            "in that unit. Targets: every mode within 0.3 % from 240 s, "
            "0.5 % from 60 s, at most 2 spurious modes in the band.\n\n"
            "| T (s) | f (Hz) | ζ (%) | found | median |error| (%) | worst |error| (%) | Au c.o.v. (%) | RMS/Au | "
            "median |ζ error| (% rel.) | min MAC |\n|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n")

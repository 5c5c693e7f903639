"""Modal identification benchmark: simulated records with known truth (sim/modal_records.py) and real ones.

Simulated: a cantilever seen at 5 points, free decay and ambient, one damped sinusoid
against its Cramér–Rao bound, the close-mode frame (bench/modal_frame.py), impacts with a
weak fast-dying mode. Real: ../shared/data (the LADISK beam, fork and compressor videos,
the dev sessions' exact displacement), through ``bladevib modal`` / ``bladevib track``.

Run ``python -m bladevib_ros.bench.modal [--quick]``; writes docs/bench/modal.md.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from bladevib_ros.bench.modal_frame import bench_frame
from bladevib_ros.bench.modal_impact import bench_impact
from bladevib_ros.sim.modal_records import ambient, cantilever, free_decay, stamps

SHARED_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"  # real records, beside the repo
BEAM_DIR = SHARED_DATA / "ladisk_imac2019_beam"  # MIT (ladisk): read in place


def crb_damped_sinusoid(t_s: np.ndarray, amplitude: float, freq_hz: float, damping: float, phase: float,
                        noise_std: float) -> tuple[float, float]:
    """Cramér–Rao bound (std) of the natural frequency and damping ratio of one damped sinusoid
    ``y = A e^{-σt} cos(ω_d t + φ) + w``, w white Gaussian with ``noise_std``.

    Fisher information ``F = JᵀJ / σ_w²`` with J the Jacobian of the model in
    (A, φ, σ, ω_d) (Kay 1993, *Fundamentals of Statistical Signal Processing*
    I, §3.9); the bound on ``f = √(σ² + ω_d²)/2π`` and ``ζ = σ/√(σ² + ω_d²)``
    follows by the delta method ``∇gᵀ F⁻¹ ∇g``.
    """
    wn = 2 * np.pi * freq_hz
    s, wd = damping * wn, wn * np.sqrt(1 - damping ** 2)
    t = t_s - t_s[0]
    e = np.exp(-s * t)
    c, sn = np.cos(wd * t + phase), np.sin(wd * t + phase)
    J = np.column_stack([e * c, -amplitude * e * sn, -amplitude * t * e * c, -amplitude * t * e * sn])
    cov = np.linalg.inv(J.T @ J / noise_std ** 2)[2:, 2:]  # (σ, ω_d)
    gf = np.array([s, wd]) / (wn * 2 * np.pi)
    gz = np.array([wd ** 2, -s * wd]) / wn ** 3
    return float(np.sqrt(gf @ cov @ gf)), float(np.sqrt(gz @ cov @ gz))


# --------------------------------------------------------------------------------------------
# The benchmark


def _fdd_peak_hz(t_s, Y, freq_hz):
    """The study's method as a same-process baseline: the FDD (Welch) peak bin nearest each truth."""
    from bladevib_ros.core import spectral
    from bladevib_ros.core.resample import to_uniform

    u = to_uniform(t_s, Y)
    spec = spectral.welch_csd(u.Y, u.fs_hz, u.Y.shape[0] // 4)
    s1, _ = spectral.fdd(spec)
    out = []
    for f in freq_hz:
        band = np.abs(spec.freq_hz - f) <= 0.1 * f
        out.append(float(spec.freq_hz[band][np.argmax(s1[band])]))
    return np.array(out)


def _match(res, truth):
    f = np.array([m.frequency_hz for m in res.modes])
    idx, spurious = [], 0
    for ft in truth.freq_hz:
        j = int(np.argmin(np.abs(f - ft))) if f.size else -1
        idx.append(j if j >= 0 and abs(f[j] / ft - 1) < 0.05 else None)
    spurious = len(res.modes) - len({j for j in idx if j is not None})
    return idx, spurious


def bench_free_decay(trials: int, summary: dict) -> str:
    from bladevib_ros.core.modal import identify
    from bladevib_ros.core.ssi import mac

    rows = []
    for zetas in [(0.005, 0.01, 0.02), (0.02, 0.05, 0.05)]:
        for snr in (20.0, 30.0):
            truth = cantilever(5, 0.8, zetas)
            ef, ez, mm, eb, miss, spur = [], [], [], [], 0, 0
            for s in range(trials):
                rng = np.random.default_rng(1000 + s)
                t = stamps(30.0, 60.0, rng, jitter_s=0.001, drop_fraction=0.02)
                Y, _ = free_decay(truth, t, snr, 1.0, rng)
                res = identify(t, Y, truth.channels)
                idx, sp = _match(res, truth)
                spur += sp
                eb.append(np.abs(_fdd_peak_hz(t, Y, truth.freq_hz) / truth.freq_hz - 1))
                for k, j in enumerate(idx):
                    if j is None:
                        miss += 1
                        continue
                    md = res.modes[j]
                    ef.append(abs(md.frequency_hz / truth.freq_hz[k] - 1))
                    ez.append(abs(md.damping_ratio / truth.damping[k] - 1))
                    mm.append(mac(md.shape, truth.shapes[k]))
            ok = max(ef) <= 1e-3 and max(ez) <= 0.10 and min(mm) >= 0.99 and miss == 0
            summary["free_decay_ok"] = summary.get("free_decay_ok", True) and ok
            summary["free_decay_max_f_pct"] = max(summary.get("free_decay_max_f_pct", 0), 100 * max(ef))
            summary["free_decay_max_z_pct"] = max(summary.get("free_decay_max_z_pct", 0), 100 * max(ez))
            summary["free_decay_min_mac"] = min(summary.get("free_decay_min_mac", 1), min(mm))
            rows.append(f"| {', '.join(f'{100 * z:g}' for z in zetas)} | {snr:g} | {100 * max(ef):.4f} | "
                        f"{100 * np.max(eb):.2f} | {100 * max(ez):.2f} | {min(mm):.5f} | {miss} | {spur} | "
                        f"{'yes' if ok else '**no**'} |")
    return ("### Free decay, 30 s window\n\n"
            f"5-point cantilever, modes 0.80 / 5.01 / 14.04 Hz, 60 Hz stamps with 1 ms RMS jitter and 2 % dropped "
            f"frames, every mode at the stated SNR (mode energy / noise energy over the window), {trials} trials "
            "each. Worst case over trials and modes. Baseline: the FDD peak bin (the study's peak picking) from "
            "the same Welch spectrum.\n\n"
            "| ζ (%) | SNR (dB) | max freq. error (%) | FDD-peak baseline (%) | max damping error (% rel.) | min MAC | "
            "missed | spurious | meets ≤0.1 % / ≤10 % / ≥0.99 |\n|---|---|---|---|---|---|---|---|---|\n"
            + "\n".join(rows) + "\n")


def bench_ambient(trials: int, summary: dict, windows_s=(30.0, 120.0)) -> str:
    from bladevib_ros.core.identification import au_cov
    from bladevib_ros.core.modal import identify
    from bladevib_ros.core.ssi import mac

    rows = []
    for T in windows_s:
        for zeta in (0.01, 0.02):
            truth = cantilever(5, 0.8, (zeta,) * 3)
            err = [[] for _ in range(3)]
            zerr = [[] for _ in range(3)]
            base = [[] for _ in range(3)]
            macs, miss, spur = [], 0, 0
            for s in range(trials):
                rng = np.random.default_rng(2000 + s)
                t = stamps(T, 60.0, rng, jitter_s=0.001, drop_fraction=0.02)
                Y = ambient(truth, t, 0.05, rng)
                res = identify(t, Y, truth.channels)
                idx, sp = _match(res, truth)
                spur += sp
                fb = _fdd_peak_hz(t, Y, truth.freq_hz)
                for k, j in enumerate(idx):
                    base[k].append(fb[k] / truth.freq_hz[k] - 1)
                    if j is None:
                        miss += 1
                    else:
                        err[k].append(res.modes[j].frequency_hz / truth.freq_hz[k] - 1)
                        zerr[k].append(abs(res.modes[j].damping_ratio / zeta - 1))
                        macs.append(mac(res.modes[j].shape, truth.shapes[k]))
            for k in range(3):
                au = au_cov(truth.freq_hz[k], zeta, T)[0]
                rms = float(np.sqrt(np.mean(np.square(err[k])))) if err[k] else float("nan")
                rb = float(np.sqrt(np.mean(np.square(base[k]))))
                zmed = float(np.median(zerr[k])) if zerr[k] else float("nan")
                summary.setdefault("ambient_ratios", []).append((T, zeta, truth.freq_hz[k], rms / au))
                summary.setdefault("ambient_damping", []).append((T, zeta, truth.freq_hz[k], zmed, au_cov(truth.freq_hz[k], zeta, T)[1]))
                rows.append(f"| {T:g} | {100 * zeta:g} | {truth.freq_hz[k]:.2f} | {2 * np.pi * truth.freq_hz[k] * zeta * T:.1f} | "
                            f"{100 * au:.3f} | {100 * rms:.3f} | **{rms / au:.2f}** | {rb / au:.1f} | "
                            f"{100 * zmed:.0f} | {100 * au_cov(truth.freq_hz[k], zeta, T)[1]:.0f} | "
                            f"{len(err[k])}/{trials} | {spur if k == 0 else ''} | {min(macs):.4f} |" if macs else "")
            summary["ambient_spurious"] = summary.get("ambient_spurious", 0) + spur
            summary["ambient_trials"] = summary.get("ambient_trials", 0) + trials
    return ("### Ambient (white-noise-excited modal model)\n\n"
            f"Same cantilever, equal displacement variance per mode, 2 % noise, 1 ms jitter, 2 % drops; {trials} "
            "independent trials per row. `RMS/Au` is the RMS relative frequency error over the trials divided by "
            "Au's c.o.v. √(ζ/(2πfT)) (target ≤ 1.5). Au's law is asymptotic (2πfζT ≫ 1, column `2πfζT`); "
            "the FDD-peak baseline is in the same unit. `spurious` counts reported modes that are not a true mode "
            "(all trials, per row group); `|ζ err|` is the median relative damping error, beside Au's damping "
            "c.o.v. √(1/(2πζfT)) (target ≤ 30 %; an estimator at that floor has a median |ζ err| of 0.67 × it, "
            "so the target is out of reach of any estimator where Au's ζ c.o.v. exceeds 44 %).\n\n"
            "| T (s) | ζ (%) | f (Hz) | 2πfζT | Au c.o.v. (%) | RMS error (%) | RMS/Au | FDD-peak RMS/Au | median |ζ err| (%) "
            "| Au ζ c.o.v. (%) | found | spurious | min MAC |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n")


def bench_crb(trials: int, summary: dict) -> str:
    from bladevib_ros.core.modal import identify

    rows = []
    for f0, z0, sigma, T in [(2.0, 0.01, 0.3, 20.0), (2.0, 0.01, 0.1, 20.0), (5.0, 0.02, 0.2, 10.0), (0.8, 0.005, 0.3, 30.0)]:
        ef, ez, crbs = [], [], []
        for s in range(trials):
            rng = np.random.default_rng(3000 + s)
            t = stamps(T, 60.0, rng)
            ph = rng.uniform(0, 2 * np.pi)
            wn = 2 * np.pi * f0
            y = np.exp(-z0 * wn * t) * np.cos(wn * np.sqrt(1 - z0 ** 2) * t + ph) + rng.normal(0, sigma, t.size)
            res = identify(t, y[:, None], ["y"])
            crbs.append(crb_damped_sinusoid(t, 1.0, f0, z0, ph, sigma))
            if res.modes:
                md = min(res.modes, key=lambda m: abs(m.frequency_hz - f0))
                ef.append(md.frequency_hz - f0)
                ez.append(md.damping_ratio - z0)
        cf = float(np.sqrt(np.mean([c[0] ** 2 for c in crbs])))
        cz = float(np.sqrt(np.mean([c[1] ** 2 for c in crbs])))
        rf = float(np.sqrt(np.mean(np.square(ef))))
        rz = float(np.sqrt(np.mean(np.square(ez))))
        summary["crb_max_ratio"] = max(summary.get("crb_max_ratio", 0), rf / cf)
        rows.append(f"| {f0:g} | {100 * z0:g} | {sigma:g} | {T:g} | {cf * 1e3:.3f} | {rf * 1e3:.3f} | **{rf / cf:.2f}** | "
                    f"{cz * 1e3:.3f} | {rz * 1e3:.3f} | {rz / cz:.2f} | {len(ef)}/{trials} |")
    return ("### Single damped sinusoid in white noise vs the Cramér–Rao bound\n\n"
            f"Unit initial amplitude, random phase, noise std σ, 60 Hz, {trials} trials per row. CRB from the Fisher "
            "information of (A, φ, σ, ω_d) (Kay 1993), mapped to f and ζ. Target: RMS frequency error ≤ 2 × √CRB.\n\n"
            "| f (Hz) | ζ (%) | σ | T (s) | √CRB f (mHz) | RMS f error (mHz) | ratio | √CRB ζ (×1e-3) | RMS ζ error (×1e-3) | ratio | found |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n")


def bench_timing(repeats: int, summary: dict) -> str:
    from bladevib_ros.core.modal import SlidingModalIdentifier

    out = []
    for name in ("ambient", "free decay"):
        rng = np.random.default_rng(4000)
        truth = cantilever(5, 0.8, (0.01, 0.02, 0.02))
        t = stamps(30.0 + repeats, 60.0, rng, jitter_s=0.001, drop_fraction=0.02)
        Y = ambient(truth, t, 0.05, rng) if name == "ambient" else free_decay(truth, t, 30.0, 1.0, rng)[0]
        sl = SlidingModalIdentifier(truth.channels, window_s=30.0, hop_s=1.0)
        wall, cpu = [], []
        for ti, yi in zip(t, Y):
            w0, c0 = time.perf_counter(), time.process_time()
            r = sl.update(ti, yi)
            if r is not None:
                wall.append(time.perf_counter() - w0)
                cpu.append(time.process_time() - c0)
        summary.setdefault("timing", []).append((name, 1e3 * np.median(wall), 1e3 * np.median(cpu)))
        out.append(f"| {name} | {len(wall)} | {1e3 * np.median(wall):.1f} | {1e3 * np.percentile(wall, 90):.1f} | "
                   f"{1e3 * np.median(cpu):.1f} |")
    threads = os.environ.get("OPENBLAS_NUM_THREADS", "default")
    return ("### Time per window update (5 points, 60 Hz, 30 s window, hop 1 s)\n\n"
            f"`SlidingModalIdentifier.update` on the sample that completes a window (identification of the "
            f"1800-sample window); OPENBLAS_NUM_THREADS={threads}; the machine is shared with other jobs, so the "
            "CPU time (process time, all threads) is quoted too. Target: median ≤ 50 ms.\n\n"
            "| signal | windows | median wall (ms) | p90 wall (ms) | median CPU (ms) |\n|---|---|---|---|---|\n"
            + "\n".join(out) + "\n")


def bench_sessions() -> str:
    """The simulator's free_decay and ambient sessions: their ground_truth.csv (+ tracker-level noise)."""
    import yaml

    from bladevib_ros.core.identification import au_cov
    from bladevib_ros.core.modal import identify
    from bladevib_ros.core.ssi import mac
    from bladevib_ros.io.tables import read_table
    from bladevib_ros.sim import ensure_session

    rows = []
    for scene in ("free_decay", "ambient"):
        bag = ensure_session(scene)
        doc = yaml.safe_load((bag / "scene.yaml").read_text())
        truth = doc.get("truth", doc)  # older sessions nest the truth under "truth"
        table = read_table(bag / "ground_truth.csv")
        axis = truth["measure_axis"]
        cols = [i for i, c in enumerate(table.columns) if c.endswith(f"_d{axis}_mm")]
        ids = [table.columns[i].split("_")[0] for i in cols]
        rng = np.random.default_rng(5)
        noise_mm = 0.05 * truth["mm_per_px_blade"]  # 0.05 px tracker noise
        Y = table.values[:, cols] + rng.normal(0, noise_mm, (table.t_s.size, len(cols)))
        t = table.t_s
        if scene == "free_decay":
            keep = t >= t[0] + 0.6  # after the release
            t, Y = t[keep], Y[keep]
        res = identify(t, Y, ids)
        for tm in truth["modes"]:
            f, z = tm["frequency_hz"], tm["damping_ratio"]
            shape = np.array([tm["shape"][i] for i in ids])
            md = min(res.modes, key=lambda m: abs(m.frequency_hz - f)) if res.modes else None
            if md is None or abs(md.frequency_hz / f - 1) > 0.05:
                why = [r["reason"] for r in res.rejected if abs(r["frequency_hz"] / f - 1) < 0.05]
                rows.append(f"| {scene} | {f:g} | {100 * z:g} | not reported: {why[0] if why else 'no stable pole'} | | | | |")
                continue
            au = au_cov(f, z, res.duration_s)[0]
            rows.append(f"| {scene} ({res.excitation}) | {f:g} | {100 * z:g} | {100 * (md.frequency_hz / f - 1):+.4f} | "
                        f"{100 * (md.damping_ratio / z - 1):+.1f} | {mac(md.shape, shape):.5f} | {100 * au:.3f} | "
                        f"{md.snr_db:.1f} |")
        rows.append(f"| {scene}: reported modes | {len(res.modes)} | | | | | | |")
    return ("### Simulator sessions (bladevib_ros.sim.ensure_session)\n\n"
            "The scenes' `ground_truth.csv` (true displacement at the session's image stamps, drops included) "
            "plus 0.05 px of white tracker noise, truth from `scene.yaml`. Free decay: from 0.1 s after the release.\n\n"
            "| session | f (Hz) | ζ (%) | freq. error (%) | damping error (% rel.) | MAC | Au c.o.v. (%) | SNR (dB) |\n"
            "|---|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n")


def beam_camera_csv(path: Path) -> Path:
    """The real 15 000 fps beam (15 camera points, LK displacement, y = the bending direction) as
    ``t,p0..p14`` in mm."""
    from bladevib_ros.io.tables import write_table

    d = np.load(BEAM_DIR / "displacements_lk.npy")  # [15, 3750, (y, x)] metres
    write_table(path, np.arange(d.shape[1]) / 15000.0, [f"p{i}" for i in range(d.shape[0])], 1e3 * d[:, :, 0].T, 9)
    return path


def beam_accelerometer_csv(path: Path) -> Path:
    """The beam's accelerometer (``acceleration.lvm``, 50 kHz, g) as ``t,acc``."""
    from bladevib_ros.io.lvm import read_lvm
    from bladevib_ros.io.tables import write_table

    lvm = read_lvm(BEAM_DIR / "acceleration.lvm")
    write_table(path, np.arange(lvm.values.shape[0]) * lvm.dt_s, ["acc"], lvm.values[:, :1])
    return path


def _dev_session(name: str):
    import yaml

    d = SHARED_DATA / "dev_sessions" / name
    truth = yaml.safe_load((d / "scene.yaml").read_text())["truth"]["modes"]
    return d / "ground_truth.csv", [(m["frequency_hz"], m["damping_ratio"]) for m in truth]


def bench_real(summary: dict) -> str:
    """``bladevib modal`` on the real beam records and the independent dev sessions' exact displacement."""
    from bladevib_ros.cli import main

    if not BEAM_DIR.is_dir():
        return "### Real and independent records\n\n../shared/data is not beside the repository: not measured.\n"
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        records = [("beam camera, 15 px, 15 kHz, 0.25 s", beam_camera_csv(tmp / "beam.csv"), [],
                    [(696.0, None), (1898.0, None), (3668.0, None)], 5e-4),
                   ("beam accelerometer, 50 kHz, 1 s", beam_accelerometer_csv(tmp / "acc.csv"), [],
                    [(695.6, None), (1897.9, None), (3670.8, None)], 5e-4)]
        for name, tol in (("dev_hardmount_ambient", 5e-3), ("dev_illumination_clutter", 1e-3)):
            csv, truth = _dev_session(name)
            records.append((f"{name} ground_truth.csv", csv, ["--axis", "x"], truth, tol))
        for name, csv, extra, refs, tol in records:
            out = tmp / "modal.json"
            t0 = time.process_time()
            with contextlib.redirect_stdout(io.StringIO()):
                code = main(["modal", str(csv), "--out", str(out), *extra])
            cpu = time.process_time() - t0
            doc = json.loads(out.read_text()) if code == 0 else {"modes": []}
            modes = doc["modes"]
            used = set()
            for f_ref, z_ref in refs:
                near = [k for k, m in enumerate(modes) if abs(m["frequency_hz"] / f_ref - 1) < 0.03]
                if not near:
                    why = [r["reason"] for r in doc.get("rejected", []) if abs(r["frequency_hz"] / f_ref - 1) < 0.03]
                    rows.append(f"| {name} | {f_ref:g} | not reported{': ' + why[0] if why else ''} | | | | |")
                    summary.setdefault("real_missed", []).append((name, f_ref))
                    continue
                k = min(near, key=lambda k: abs(modes[k]["frequency_hz"] - f_ref))
                used.add(k)
                m = modes[k]
                err = m["frequency_hz"] / f_ref - 1
                summary.setdefault("real_errors", []).append((name, f_ref, err, tol))
                z_err = f"{100 * (m['damping_ratio'] / z_ref - 1):+.0f}" if z_ref else ""
                z_truth = f"{100 * z_ref:g}" if z_ref else "—"
                rows.append(f"| {name} | {f_ref:g} | {m['frequency_hz']:.4f} ± {m['frequency_std_hz']:.2g} | "
                            f"**{100 * err:+.3f}** | {100 * m['damping_ratio']:.3f} ({z_truth}) | {z_err} | "
                            f"{', '.join(m['flags']) or '—'} |")
            others = [f"{m['frequency_hz']:.5g}" + (f" ({', '.join(m['flags'])})" if m["flags"] else "")
                      for k, m in enumerate(modes) if k not in used]
            rows.append(f"| {name}: other modes reported ({cpu:.2f} s CPU) | | {'; '.join(others) or 'none'} | | | | |")
    return ("### Real and independent records, through `bladevib modal`\n\n"
            "Real: the LADISK beam (impact test; ../shared/data/ladisk_imac2019_beam, MIT): camera displacement "
            "(`displacements_lk.npy`, y of the 15 points, written as `t,p0..p14`) and the accelerometer "
            "(`acceleration.lvm`), references from that folder's README (FFT peaks; the camera's 3668 Hz is "
            "weak there too, ~3× its background; the camera's 2467 and 4984 Hz lines are not among the "
            "accelerometer's peaks). Independent: the dev sessions' exact `ground_truth.csv` (the modal layer "
            "without tracking), truth from `scene.yaml`. No band, order or window given: all automatic. "
            "ζ column: identified (truth). Targets: real clips ≤ 0.05 %; free decay ≤ 0.1 %, ζ ≤ 10 %; "
            "ambient ≤ 0.5 %, ζ ≤ 30 %.\n\n"
            "| record | reference f (Hz) | identified f (Hz) ± std | error (%) | ζ (%) | ζ error (% rel.) | flags |\n"
            "|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n")


VIDEOS = [  # (name, video, roi file, capture rate, reference Hz): real high-speed clips, MIT (kevinvv)
    ("tuning fork, 500 fps, 3.5 s", "tuning_fork_64hz_500fps/tuning_hz64_fps500_50-1_640x420.mp4",
     "tuning_fork_64hz_500fps/roi.roi", 500.0, 64.041),
    ("compressor (cool), 1000 fps, 3.3 s", "fridge_compressor_video/koolkast-cool-ctrl/fps1000/C0073_compressed.mp4",
     "fridge_compressor_video/koolkast-cool-ctrl/fps1000/roi.roi", 1000.0, 33.87),
]


def video_signals(video: Path, roi: Path, fps: float, folder: Path) -> Path:
    """A real clip through ``bladevib track`` (frames as a numbered folder at the true capture rate,
    three 24 px points on the ROI's box), written as ``t,<point>_x,<point>_y`` for ``bladevib modal``."""
    import cv2
    import yaml

    from bladevib_ros.cli import main
    from bladevib_ros.io.tables import read_table, write_table

    frames = folder / "frames"
    frames.mkdir(parents=True, exist_ok=True)
    cap = cv2.VideoCapture(str(video))
    k = 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        cv2.imwrite(str(frames / f"{k:05d}.png"), cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
        k += 1
    x, y, w, h = (float(v) for v in roi.read_text().split()[:4])
    pts = [(x + w / 4, y + h / 4), (x + 3 * w / 4, y + h / 4), (x + w / 2, y + 3 * h / 4)]
    (folder / "points.yaml").write_text(yaml.safe_dump({"measure_axis": "x", "mm_per_px": 1.0, "points": [
        {"id": f"P{i + 1}", "role": "blade", "x": px, "y": py, "size": 24} for i, (px, py) in enumerate(pts)]}))
    with contextlib.redirect_stdout(io.StringIO()):
        main(["track", str(frames), "--fps", f"{fps:g}", "--points", str(folder / "points.yaml"),
              "--out", str(folder / "tracks.csv")])
    tab = read_table(folder / "tracks.csv")
    cols = [c for c in tab.columns if c.endswith(("_x", "_y"))]
    write_table(folder / "signals.csv", tab.t_s, cols, np.column_stack([tab.column(c) for c in cols]), 5)
    return folder / "signals.csv"


def bench_videos(summary: dict) -> str:
    """Real high-speed clips: tracked by ``bladevib track``, identified by ``bladevib modal``."""
    from bladevib_ros.cli import main

    rows = []
    for name, video, roi, fps, ref in VIDEOS:
        if not (SHARED_DATA / video).is_file():
            continue
        with tempfile.TemporaryDirectory() as tmp:
            sig = video_signals(SHARED_DATA / video, SHARED_DATA / roi, fps, Path(tmp))
            out = Path(tmp) / "modal.json"
            with contextlib.redirect_stdout(io.StringIO()):
                main(["modal", str(sig), "--out", str(out)])
            doc = json.loads(out.read_text())
        modes = doc["modes"]
        near = [m for m in modes if abs(m["frequency_hz"] / ref - 1) < 0.03]
        others = "; ".join(f"{m['frequency_hz']:.5g}" + (f" ({', '.join(m['flags'])})" if m["flags"] else "")
                           for m in modes if not near or m is not near[0]) or "none"
        if near:
            m = near[0]
            err = m["frequency_hz"] / ref - 1
            summary.setdefault("real_errors", []).append((name, ref, err, 5e-4))
            rows.append(f"| {name} | {ref:g} | {m['frequency_hz']:.4f} ± {m['frequency_std_hz']:.2g} | **{100 * err:+.3f}** | "
                        f"{100 * m['damping_ratio']:.3f} | {doc['excitation']} | {others} |")
        else:
            summary.setdefault("real_missed", []).append((name, ref))
            rows.append(f"| {name} | {ref:g} | not reported | | | {doc['excitation']} | {others} |")
    if not rows:
        return ""
    return ("### Real high-speed clips, `bladevib track` then `bladevib modal`\n\n"
            "../shared/data (MIT, kevinvv): frames at the true capture rate (the container's rate is wrong), "
            "three 24 px points on the folder's ROI, x and y of each as channels. References from the folders' "
            "READMEs (fork: damped-sine fit 64.041 Hz; compressor body: 33.87 Hz, no synchronous truth). "
            "Target ≤ 0.05 %, no spurious mode.\n\n"
            "| clip | reference (Hz) | identified (Hz) ± std | error (%) | ζ (%) | excitation | other modes reported |\n"
            "|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n")


MEDIAN_ABS_NORMAL = 0.6745  # median of |x| for x ~ N(0, 1): an estimator at Au's floor σ has median |error| 0.67 σ


def _summary(s: dict) -> str:
    amb = s["ambient_ratios"]
    worst = max(amb, key=lambda r: r[3])
    over = [r for r in amb if r[3] > 1.5]
    lines = [
        "### Summary against the targets\n",
        "| target | result |", "|---|---|",
        f"| free decay, 30 s, SNR ≥ 20 dB: f ≤ 0.1 %, ζ ≤ 10 % (ζ 0.5–5 %), MAC ≥ 0.99 | "
        f"{'met' if s['free_decay_ok'] else '**not met**'}: worst {s['free_decay_max_f_pct']:.4f} %, "
        f"{s['free_decay_max_z_pct']:.2f} %, MAC {s['free_decay_min_mac']:.5f} |",
        f"| ambient: within 1.5 × Au, no spurious modes | {len(amb) - len(over)}/{len(amb)} rows ≤ 1.5 "
        f"(worst {worst[3]:.2f} at f = {worst[2]:.2f} Hz, ζ = {100 * worst[1]:g} %, T = {worst[0]:g} s"
        + (", where 2πfζT is only " + f"{2 * np.pi * worst[2] * worst[1] * worst[0]:.1f}: Au's law is asymptotic"
           if over and 2 * np.pi * worst[2] * worst[1] * worst[0] < 5 else "")
        + f"); {s['ambient_spurious']} spurious modes in {s['ambient_trials']} trials |",
        "| ambient: ζ ≤ 30 % (median relative error) | " + "; ".join(
            f"{f:.2f} Hz ζ {100 * z:g} % T {T:g} s: {100 * e:.0f} % (Au {100 * a:.0f} %, median at Au's floor "
            f"{100 * MEDIAN_ABS_NORMAL * a:.0f} %)"
            for T, z, f, e, a in s["ambient_damping"] if e > 0.3) + (" over; every other row ≤ 30 %" if any(
                r[3] > 0.3 for r in s["ambient_damping"]) else "met in every row") + " |",
        f"| damped sinusoid: ≤ 2 × √CRB | worst ratio {s['crb_max_ratio']:.2f} |",
        "| close modes (simulated frame, synthetic): every mode ≤ 0.3 % (240 s), ≤ 0.5 % (60 s), ≤ 2 spurious | " + "; ".join(
            f"{T:g} s: worst {w:.2f} % ({'met' if w <= tgt else '**not met**'}; RMS ≤ {r:.1f} × Au), spurious ≤ {sp}"
            f" (at Au's floor, met with probability {pf:.0e})"
            for T, tgt, w, sp, r, pf in s.get("frame", [])) + " |",
        "| uncertainty (close-mode frame): errors within 2σ, ≈ 95 % when σ is calibrated | " + "; ".join(
            f"{T:g} s, {name}: {100 * c:.0f} %" for T, name, c in s.get("frame_calibration", [])) + " |",
        "| impacts, weak fast-dying mode (synthetic): false leading-window modes ≤ 1 % of records | " + "; ".join(
            f"{m} ch, amplitude {a:g}: found {n}/{tr if a else 0}, false {fa}" for m, a, n, tr, fa in s.get("impact", [])) + " |",
        "| real records and dev sessions, automatic | " + "; ".join(
            f"{n.split(',')[0].split(' ground')[0]} {f:g} Hz {100 * e:+.3f} %{'' if abs(e) <= tol else ' (**over**)'}"
            for n, f, e, tol in s.get("real_errors", [])) + "".join(
            f"; {n.split(',')[0].split(' ground')[0]} {f:g} Hz **not reported**" for n, f in s.get("real_missed", [])) + " |",
        "| window update ≤ 50 ms (5 points, 60 Hz) | " + "; ".join(
            f"{n}: median {w:.0f} ms wall, {c:.0f} ms CPU" for n, w, c in s["timing"]) + " |",
    ]
    return "\n".join(lines) + "\n"


def run(quick: bool) -> str:
    summary: dict = {}
    parts = [bench_free_decay(3 if quick else 10, summary),
             bench_ambient(10 if quick else 40, summary, (30.0,) if quick else (30.0, 120.0)),
             bench_crb(20 if quick else 100, summary),
             bench_timing(15 if quick else 60, summary)]
    parts.append(bench_frame(3 if quick else 10, summary, bias_records=10 if quick else 100))
    parts.append(bench_impact(3 if quick else 10, summary))
    parts.append(bench_real(summary))
    parts.append(bench_videos(summary))
    if not quick:
        parts.append(bench_sessions())
    head = ("## Modal identification\n\n"
            "Automatic pipeline of `bladevib_ros.core.modal.identify` (no hand picking, no band, order or window "
            "to choose): the record is analysed from the frequency at which it holds 10 cycles (a shorter record "
            "is analysed where it can be, with a warning; refused in one line only when no mode fits below "
            "0.95 × Nyquist), in bands decimated so that SSI-cov's block rows reach a quarter period of each "
            "band's lowest frequency (core/bands.py); stabilisation diagram per band, hierarchical clustering of "
            "the stable poles on frequency, damping and MAC (core/clustering.py), Welch/FDD cross-check, free-decay "
            "least-squares refinement at the raw stamps, Whittle refinement for ambient data (with more modes than "
            "channels instead: each mode identified again by SSI-cov in a band [f/1.6, 1.6 f], reported at the mean of "
            "both estimates); in an impact record, "
            "modes only its leading quarter shows (an onset-matched test against the later quarters, false-alarm "
            "probability ≤ 1 %, then band-limited SSI-cov on that quarter; core/transient.py); per-mode `flags` "
            "(near_nyquist, possible_alias, few_cycles, weak, single_channel, fdd_only, harmonic, leading_window) and "
            "`frequency_std_hz` / `damping_std` (`bladevib modal` without `--window`: at least the spread of a long "
            "record's four segments, each identified alone, over √4). Signals with "
            "known truth are generated by `bladevib_ros/sim/modal_records.py`; real records are read from "
            "../shared/data; every number below is measured in this run.\n")
    return "\n".join([head, _summary(summary)] + parts)


def main(argv: list[str] | None = None) -> int:
    from bladevib_ros.bench.machine import standalone

    return standalone("modal", "Modal identification benchmark", run, argv)


if __name__ == "__main__":
    raise SystemExit(main())

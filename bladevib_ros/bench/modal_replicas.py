"""How far one short ambient record can say its modes: the dev sessions' modal model, replicated.

The dev sessions' modal model (``scene.yaml``: frequencies, damping, shapes, per-mode
RMS) is simulated again with independent forcing, 0.05 px tracker noise, the session's
length and rate, and identified by the same pipeline; Au's c.o.v. is the scatter floor
for that length. The recorded realisation's exact modal coordinates are fitted too
(single-mode Whittle; NExT: damped cosine on 3 cycles of the autocorrelation).

Run ``python -m bladevib_ros.bench.modal_replicas``; writes docs/bench/modal_replicas.md.
"""
from __future__ import annotations

import numpy as np

from bladevib_ros.bench.modal import SHARED_DATA
from bladevib_ros.sim.modal_records import ModalTruth, SessionReplica

SESSIONS = ("dev_hardmount_ambient", "dev_illumination_clutter")
MM_PER_PX = 9.25  # the sessions' blade scale at 10.5-13 m (scene.yaml truth.mm_per_px_at_blade_t0)


def _scene(name: str):
    import yaml

    doc = yaml.safe_load((SHARED_DATA / "dev_sessions" / name / "scene.yaml").read_text())
    tm = doc["truth"]["modes"]
    ids = list(tm[0]["shape"])
    truth = ModalTruth(np.array([m["frequency_hz"] for m in tm]), np.array([m["damping_ratio"] for m in tm]),
                  np.array([[m["shape"][i] for i in ids] for m in tm]), ids)
    rms = np.array([m.get("ambient_rms_mm", 1.0) or 1.0 for m in doc["modes"]])
    return truth, rms, float(doc["duration_s"]), float(doc["fps"])


def _errors(res, truth: ModalTruth) -> tuple[np.ndarray, np.ndarray]:
    f = np.array([m.frequency_hz for m in res.modes])
    z = np.array([m.damping_ratio for m in res.modes])
    ef, ez = np.full(truth.freq_hz.size, np.nan), np.full(truth.freq_hz.size, np.nan)
    for k, ft in enumerate(truth.freq_hz):
        if f.size and abs(f[np.argmin(np.abs(f - ft))] / ft - 1) < 0.05:
            j = int(np.argmin(np.abs(f - ft)))
            ef[k], ez[k] = f[j] / ft - 1, z[j] / truth.damping[k] - 1
    return ef, ez


def _realisation(name: str, truth: ModalTruth) -> list[str]:
    """Whittle and NExT fits of the recorded realisation's exact modal coordinates."""
    from scipy.optimize import curve_fit

    from bladevib_ros.core import spectral
    from bladevib_ros.core.modal import identify
    from bladevib_ros.core.resample import to_uniform
    from bladevib_ros.io.tables import read_table

    table = read_table(SHARED_DATA / "dev_sessions" / name / "ground_truth.csv")
    cols = [table.columns.index(f"{i}_dx_mm") for i in truth.channels]
    t = table.t_s - table.t_s[0]
    Y = table.values[:, cols]
    pipe_f, pipe_z = _errors(identify(t, Y, truth.channels), truth)
    uni = to_uniform(t, Y)
    Z = np.where(np.isfinite(uni.Y), uni.Y - np.nanmean(uni.Y, axis=0), 0.0)
    Q = Z @ np.linalg.pinv(truth.shapes)
    rows = []
    for k, (f0, z0) in enumerate(zip(truth.freq_hz, truth.damping)):
        w = spectral.whittle_sdof(Q[:, k], uni.fs_hz, f0, z0)
        q = Q[:, k] - Q[:, k].mean()
        r = np.correlate(q, q, "full")[q.size - 1:] / np.arange(q.size, 0, -1)
        lags = np.arange(int(3 * uni.fs_hz / f0)) / uni.fs_hz

        def decay(tt, a, f, z, ph):
            return a * np.exp(-z * 2 * np.pi * f * tt) * np.cos(2 * np.pi * f * np.sqrt(1 - z * z) * tt + ph)

        a = curve_fit(decay, lags, r[:lags.size], p0=[r[0], f0, z0, 0.0])[0]
        rows.append(f"| {name} (recorded) | {f0:g} | {100 * pipe_f[k]:+.3f} / {100 * pipe_z[k]:+.0f} | "
                    f"{100 * (w.freq_hz / f0 - 1):+.3f} / {100 * (w.damping / z0 - 1):+.0f} | "
                    f"{100 * (a[1] / f0 - 1):+.3f} / {100 * (a[2] / z0 - 1):+.0f} |")
    return rows


def run(quick: bool) -> str:
    from bladevib_ros.core.identification import au_cov
    from bladevib_ros.core.modal import identify

    trials = 8 if quick else 30
    rep_rows, real_rows = [], []
    for name in SESSIONS:
        if not (SHARED_DATA / "dev_sessions" / name).is_dir():
            continue
        truth, rms, T, fps = _scene(name)
        E, Zr = [], []
        replica = SessionReplica(truth, rms, T, fps, 0.05 * MM_PER_PX)
        for s in range(trials):
            t, Y = replica.record(500 + s)
            ef, ez = _errors(identify(t, Y, truth.channels), truth)
            E.append(ef), Zr.append(ez)
        E, Zr = np.array(E), np.array(Zr)
        for k, (f0, z0) in enumerate(zip(truth.freq_hz, truth.damping)):
            au_f, au_z = au_cov(f0, z0, T)
            rep_rows.append(f"| {name} | {T:g} | {f0:g} | {100 * z0:g} | {np.isfinite(E[:, k]).sum()}/{trials} | "
                            f"{100 * np.sqrt(np.nanmean(E[:, k] ** 2)):.3f} | {100 * au_f:.3f} | "
                            f"{100 * np.nanmedian(np.abs(Zr[:, k])):.0f} | {100 * np.sqrt(np.nanmean(Zr[:, k] ** 2)):.0f} | "
                            f"{100 * au_z:.0f} |")
        real_rows += _realisation(name, truth)
    return ("## The dev sessions' modal model, replicated\n\n"
            "What an 18 s (hardmount) or 12 s (illumination) random response can say about its modes. Each row: "
            f"{trials} independent simulations of the session's modal model (frequencies, damping, exact shapes and "
            "per-mode RMS from its scene.yaml; forcing: white noise, as an ambient-only session; 0.05 px tracker noise "
            "at 9.25 mm/px; the session's length and frame rate), identified by the automatic pipeline "
            "(`core.modal.identify`, as `bladevib modal`). Au's c.o.v. is the floor of any estimator's scatter for "
            "that length. Targets for ambient data: frequency ≤ 0.5 %, damping ≤ 30 %.\n\n"
            "| session model | T (s) | f (Hz) | ζ (%) | found | RMS f error (%) | Au f c.o.v. (%) | median |ζ error| (%) "
            "| RMS ζ error (%) | Au ζ c.o.v. (%) |\n|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rep_rows)
            + "\n\n### The recorded realisations\n\n"
            "The sessions' own `ground_truth.csv` (exact displacement, no tracking). Pipeline: `identify` on the 5 "
            "channels. Whittle and NExT: fitted to the exact modal coordinates (the truth projected on the true "
            "shapes; the residual is ~1e-8), i.e. with the separation of the modes given. Each cell: frequency "
            "error (%) / damping error (% rel.). The replicas above give the scatter to expect from the record's "
            "length; an error within it is the realisation's, not a fault of tracking or of the method. "
            "dev_illumination_clutter is mostly a free decay, where NExT's premise (a stationary response) "
            "does not hold.\n\n"
            "| record | f (Hz) | pipeline | Whittle, true shapes | NExT, true shapes |\n|---|---|---|---|---|\n"
            + "\n".join(real_rows) + "\n")


def main(argv: list[str] | None = None) -> int:
    from bladevib_ros.bench.machine import standalone

    return standalone("modal_replicas", "Modal identification: what one short ambient record holds", run, argv)


if __name__ == "__main__":
    raise SystemExit(main())

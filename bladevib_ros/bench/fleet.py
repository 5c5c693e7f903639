"""Fleet: batch throughput on Dask, alarm detection and false alarms, the 10 000-inspection report.

- throughput: 8 short sessions through ``bladevib fleet analyze`` on a LocalCluster
  of 1 and 2 workers (wall time per batch);
- alarms: simulated three-blade turbines, healthy and with blade C's first frequency
  1 % lower (:mod:`bladevib_ros.sim.damage`), compared by :mod:`bladevib_ros.fleet.alarms`;
- conditions: a blade's baseline over seasons of −5…27 °C, raw and temperature-corrected;
- report: the fleet document of a synthetic catalogue of 10 020 inspections.

``python -m bladevib_ros.bench.fleet [--quick]`` writes docs/bench/fleet.md.
"""
from __future__ import annotations

import os
import resource
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sqlalchemy import text

from bladevib_ros.fleet import alarms as al
from bladevib_ros.fleet.catalogue import Catalogue

NOISE_MM = 0.5  # displacement noise of a tracked point at 10 m (~0.05 px at 9 mm/px)
THROUGHPUT_SESSION = dict(duration_s=5.0, fps=30.0, width=640, height=360)


def one_percent_damage():
    """Stiffness loss over 5 % of the span at 20 % from the root that lowers the first mode by 1 %."""
    from bladevib_ros.sim.damage import Damage, stiffness_loss_for_drop

    return Damage(0.2, stiffness_loss_for_drop(1.0, 0.2, 0.05))


def identified_modes(seed: int, duration_s: float, damage=None, scene: str = "ideal",
                     temperature_c: float | None = None) -> list[al.ModeEstimate]:
    """A simulated blade's modes as the analysis identifies them from its points' displacement
    (at ``temperature_c``, :func:`~bladevib_ros.sim.damage.at_temperature`, when given)."""
    from bladevib_ros.core.modal import identify_record
    from bladevib_ros.pipeline import PipelineParams
    from bladevib_ros.sim.damage import at_temperature, damaged_scene
    from bladevib_ros.sim.dynamics import ModalResponse
    from bladevib_ros.sim.scene import load_scene

    s = load_scene(scene, seed=seed, duration_s=duration_s)
    if damage is not None:
        s = damaged_scene(s, damage)
    if temperature_c is not None:
        s = at_temperature(s, temperature_c)
    rng = np.random.default_rng([seed, 99])
    response = ModalResponse(s["modes"], s["excitation"], duration_s, rng)
    t_s = np.arange(int(duration_s * s["fps"])) / s["fps"]
    xi = np.asarray(s["points"]["blade_spans_m"]) / s["blade"]["length_m"]
    y_mm = response.deflection_mm(t_s, xi) + rng.normal(0, NOISE_MM, (len(t_s), len(xi)))
    modal = PipelineParams.from_file().modal
    # the analysis' windows, not overlapping (their spread, not their number, sets σ)
    ident = identify_record(t_s, y_mm, [f"P{i + 1}" for i in range(len(xi))], modal.params, modal.window_s,
                            modal.window_s)
    return [al.ModeEstimate.from_modal(m) for m in ident.result.to_dict()["modes"]]


def turbine_trial(seed: int, duration_s: float, damage) -> dict:
    """Seed ``seed``: blades A, B, C healthy, then C damaged; sister alarms of both turbines."""
    healthy = {b: identified_modes(3 * seed + k, duration_s) for k, b in enumerate("ABC")}
    damaged = {**healthy, "C": identified_modes(3 * seed + 2, duration_s, damage)}
    alarms = {name: [(b, c) for b, cs in al.sister_comparisons(blades).items() for c in al.alarms_of(cs)]
              for name, blades in (("healthy", healthy), ("damaged", damaged))}
    c1 = next((c for c in al.sister_comparisons(damaged)["C"] if c.mode == 1), None)
    return {"false": alarms["healthy"], "damaged": alarms["damaged"], "c1": c1,
            "flagged": any(b == "C" and c.mode == 1 for b, c in alarms["damaged"]),
            "sisters_flagged": [(b, c) for b, c in alarms["damaged"] if b != "C"]}


#: one blade's history: one inspection a year at these air temperatures (°C), then one more at ``COLD_C``
SEASONS_C = (22.0, 3.0, 15.0, -2.0, 27.0, 9.0, 18.0, 6.0)
COLD_C = -5.0


def blade_catalogue(db, inspections: list[list[al.ModeEstimate]], temperatures_c) -> Catalogue:
    """A catalogue of one blade (T0/A), one inspection a year from 2017 with these modes, at these
    temperatures (None: not recorded)."""
    cat = Catalogue(db)
    for k, (modes, temperature_c) in enumerate(zip(inspections, temperatures_c)):
        ins, _ = cat.add_inspection(Path(f"/bags/{k}"), "T0", "A", f"{2017 + k}-06-01", sha256=f"h{k}",
                                    temperature_c=temperature_c)
        modal = {"modes": [{"frequency_hz": m.frequency_hz, "frequency_std_hz": m.std_hz, "flags": list(m.flags)}
                           for m in modes]}
        cat.store_result(ins, "0.1.0", {"error": None, "out_dir": f"/r/{k}", "modal": modal})
    return cat


def latest_baseline(cat: Catalogue, folder: Path) -> dict:
    """Mode 1 of the blade's latest inspection against its baseline, from the fleet document."""
    from bladevib_ros.fleet.report import fleet_document

    blade = fleet_document(cat.report_rows(), folder)["turbines"][0]["blades"][0]
    return next(c for c in blade["inspections"][-1]["baseline"] if c["mode"] == 1)


def seasonal_trial(seed: int, duration_s: float, damage, folder: Path) -> dict[str, dict]:
    """A blade identified at the ``SEASONS_C`` temperatures, then at ``COLD_C`` healthy and (the same
    record) damaged: mode 1 of the latest against the baseline, temperature-corrected and raw."""
    history = [identified_modes(100 * seed + k, duration_s, temperature_c=t) for k, t in enumerate(SEASONS_C)]
    out = {}
    for case, hurt in (("healthy", None), ("damaged", damage)):
        latest = identified_modes(100 * seed + 50, duration_s, hurt, temperature_c=COLD_C)
        db = folder / f"seasons-{seed}-{case}.sqlite"
        db.unlink(missing_ok=True)
        with blade_catalogue(db, history + [latest], SEASONS_C + (COLD_C,)) as cat:
            out[case] = latest_baseline(cat, folder)
    return out


def synthetic_catalogue(db, n_turbines: int, inspections_per_blade: int,
                        damaged: tuple[str, str] = ("T0003", "B")) -> Catalogue:
    """A catalogue (a path or URL) written straight into its tables: turbines × 3 blades × yearly inspections,
    three modes each with σ = 0.2 %, ±0.05 % scatter; the last inspection of ``damaged`` 1 % low on mode 1."""
    rows = {"turbines": [], "blades": [], "inspections": [], "results": [], "modes": []}
    ins_id = 0
    for t in range(n_turbines):
        rows["turbines"].append({"id": t + 1, "name": f"T{t:04d}"})
        for k, blade in enumerate("ABC"):
            blade_id = 3 * t + k + 1
            rows["blades"].append({"id": blade_id, "turbine_id": t + 1, "name": blade})
            for year in range(inspections_per_blade):
                ins_id += 1
                rows["inspections"].append({"id": ins_id, "blade_id": blade_id, "bag": f"/bags/{ins_id}",
                                            "sha": f"h{ins_id}", "date": f"{2015 + year}-06-{1 + k:02d}"})
                rows["results"].append({"id": ins_id, "out_dir": f"/r/{ins_id}"})
                drop = 0.99 if (f"T{t:04d}", blade) == damaged and year == inspections_per_blade - 1 else 1.0
                jitter = 1 + 0.0005 * (((ins_id * 7919) % 11) - 5) / 5
                for number, f0 in enumerate((2.58, 11.36, 22.3), start=1):
                    f = f0 * jitter * (drop if number == 1 else 1.0)
                    rows["modes"].append({"r": ins_id, "k": number, "f": f, "f_std": 0.002 * f})
    insert = {"turbines": "INSERT INTO turbines (id, site_id, name) VALUES (:id, 1, :name)",
              "blades": "INSERT INTO blades (id, turbine_id, name) VALUES (:id, :turbine_id, :name)",
              "inspections": "INSERT INTO inspections (id, blade_id, bag, content_sha256, date, added_unix_s) "
                             "VALUES (:id, :blade_id, :bag, :sha, :date, 0)",
              "results": "INSERT INTO results (id, inspection_id, version, status, out_dir, analysed_unix_s) "
                         "VALUES (:id, :id, '0.1.0', 'ok', :out_dir, 0)",
              "modes": "INSERT INTO modes (result_id, number, frequency_hz, frequency_std_hz, damping_ratio, "
                       "damping_std, flags) VALUES (:r, :k, :f, :f_std, 0.01, 0.001, '[]')"}
    cat = Catalogue(db)
    with cat.transaction() as conn:
        conn.execute(text("INSERT INTO sites (id, name) VALUES (1, 'farm')"))
        for table, sql in insert.items():
            conn.execute(text(sql), rows[table])
    return cat


def bench_alarms(seeds: int, durations_s: tuple[float, ...]) -> str:
    damage = one_percent_damage()
    rows = []
    for duration in durations_s:
        trials = [turbine_trial(seed, duration, damage) for seed in range(seeds)]
        z = [t["c1"].sigma for t in trials if t["c1"] is not None]
        drops = [t["c1"].change_pct for t in trials if t["c1"] is not None]
        rows.append(f"| {duration:g} | {sum(t['flagged'] for t in trials)}/{seeds} | "
                    f"{np.median(drops):+.2f} | {np.median(z):+.1f} ({min(z):+.1f} … {max(z):+.1f}) | "
                    f"{sum(len(t['sisters_flagged']) for t in trials)} | {sum(len(t['false']) for t in trials)} |")
    return ("## Alarms: a 1 % drop of the first frequency\n\n"
            f"Blade C of each seed loses {100 * damage.stiffness_loss:.1f} % of its bending stiffness over 5 % of the "
            f"span at {100 * damage.span_frac:g} % from the root (finite-element beam: mode 1 −1.00 %, higher modes "
            "< 0.8 %); scene `ideal` (2.58 / 11.36 / 22.3 Hz, free decay + ambient), 5 points, "
            f"{NOISE_MM} mm noise, {seeds} seeds (blades A, B, C of seed s are simulated with seeds 3s, 3s+1, 3s+2). "
            f"Alarm: ≥ {al.Z_ALARM:g} σ and ≥ {al.MIN_CHANGE_PCT:g} % from the nearer sister.\n\n"
            "| record (s) | damaged blade flagged on mode 1 | its median change (%) | its z: median (min … max) | "
            "alarms on its healthy sisters | alarms in the healthy turbines (any mode) |\n|---|---|---|---|---|---|\n"
            + "\n".join(rows) + "\n")


def bench_conditions(seeds: int, duration_s: float) -> str:
    from bladevib_ros.sim.damage import MODULUS_PER_C, REFERENCE_C

    damage = one_percent_damage()
    with tempfile.TemporaryDirectory() as tmp:
        trials = [seasonal_trial(seed, duration_s, damage, Path(tmp)) for seed in range(seeds)]

    def raw_alarm(c: dict) -> bool:
        return abs(c["raw"]["sigma"]) >= al.Z_ALARM and abs(c["raw"]["change_pct"]) >= al.MIN_CHANGE_PCT

    rows = []
    for case in ("healthy", "damaged"):
        cs = [t[case] for t in trials]
        z = [c["sigma"] for c in cs]
        rows.append(f"| {case} | {np.median([c['raw']['change_pct'] for c in cs]):+.2f} | "
                    f"{np.median([c['raw']['sigma'] for c in cs]):+.1f} | {sum(map(raw_alarm, cs))}/{seeds} | "
                    f"{np.median([c['change_pct'] for c in cs]):+.2f} | {np.median(z):+.1f} ({min(z):+.1f} … "
                    f"{max(z):+.1f}) | {sum(c['alarm'] for c in cs)}/{seeds} |")
    seasons = ", ".join(f"{t:g}" for t in SEASONS_C)
    modulus = [1 - MODULUS_PER_C * (t - REFERENCE_C) for t in (SEASONS_C[0], COLD_C)]
    return ("## Alarms under temperature: a blade's baseline over the seasons\n\n"
            f"One blade inspected once a year at {seasons} °C (the first is the baseline), then once more at "
            f"{COLD_C:g} °C, healthy and — the same record — with the 1 % damage above. Temperature alone: the "
            f"laminate's modulus falls {100 * MODULUS_PER_C:g} %/°C (`sim.damage.at_temperature`, frequencies × "
            f"√(1 − α (T − {REFERENCE_C:g} °C))), so {SEASONS_C[0]:g} → {COLD_C:g} °C raises every frequency by "
            f"{100 * (np.sqrt(modulus[1] / modulus[0]) - 1):.2f} %. "
            f"Each record {duration_s:g} s identified as above; `fleet report`'s baseline comparison of mode 1, raw "
            "and corrected by the blade's regression of frequency on temperature over its earlier inspections "
            f"(`fleet.conditions`), {seeds} seeds.\n\n"
            "| latest inspection | raw change (%) | raw z | raw alarms | corrected change (%) | corrected z: median "
            "(min … max) | corrected alarms |\n|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n")


def bench_report() -> str:
    with tempfile.TemporaryDirectory() as tmp:
        cat = synthetic_catalogue(Path(tmp) / "f.sqlite", 334, 10)
        from bladevib_ros.fleet.html import write_fleet_html
        from bladevib_ros.fleet.report import fleet_document

        runs = []
        for _ in range(5):
            wall, cpu = time.perf_counter(), time.process_time()
            rows = list(cat.report_rows())
            sql = (time.perf_counter() - wall, time.process_time() - cpu)
            doc = fleet_document(iter(rows), Path(tmp))
            runs.append((*sql, time.perf_counter() - wall, time.process_time() - cpu))
        html = Path(tmp) / "fleet.html"
        write_fleet_html(doc, html)
        size_mb = html.stat().st_size / 1e6
        cat.close()
    med = np.median(np.array(runs), axis=0)
    return ("## Report of 10 020 inspections\n\n"
            "334 turbines × 3 blades × 10 yearly inspections, 3 modes each (synthetic rows, "
            "`synthetic_catalogue`); median of 5 runs.\n\n"
            "| step | wall (s) | CPU (s) |\n|---|---|---|\n"
            f"| SQL query (newest result per inspection, its modes) | {med[0]:.2f} | {med[1]:.2f} |\n"
            f"| query + fleet document with every baseline and sister comparison | {med[2]:.2f} | {med[3]:.2f} |\n\n"
            f"Alarms found: {len(doc['alarms'])} (the one damaged blade: sister and baseline). "
            f"fleet.html {size_mb:.1f} MB, every blade's history folded.\n")


@dataclass
class BatchRun:
    workers: int
    command_s: float  # wall time of the whole command, cluster start-up included
    batch_s: float  # first task's start to the last result stored (from the catalogue)
    cpu_s: float  # CPU of the command and every process it started (scheduler, workers)
    load: float  # mean of the 1-min load average at start and end


def _catalogue(bags: list[Path], folder: Path) -> Path:
    """A catalogue of ``bags`` (one ``fleet add``: the inspections of one blade), made once for every batch."""
    folder.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-m", "bladevib_ros.cli", "fleet", "add", *map(str, bags), "--turbine", "T0",
                    "--blade", "A", "--date", "2024-06-01"], cwd=folder, check=True, capture_output=True)
    return folder / "fleet.sqlite"


def _batch(catalogue: Path, workers: int, work: Path) -> BatchRun:
    """``fleet analyze --workers N`` on a fresh copy of ``catalogue``."""
    folder = work / f"w{workers}"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    shutil.copy(catalogue, folder / "fleet.sqlite")
    cpu0 = _children_cpu_s()
    start, load = time.perf_counter(), os.getloadavg()[0]
    subprocess.run([sys.executable, "-m", "bladevib_ros.cli", "fleet", "analyze", "--workers", str(workers)],
                   cwd=folder, check=True, capture_output=True)
    command_s, cpu_s = time.perf_counter() - start, _children_cpu_s() - cpu0
    with sqlite3.connect(folder / "fleet.sqlite") as db:
        first, last = db.execute("SELECT MIN(analysed_unix_s - elapsed_s), MAX(analysed_unix_s) FROM results "
                                 "WHERE status = 'ok'").fetchone()
    return BatchRun(workers, command_s, last - first, cpu_s, (load + os.getloadavg()[0]) / 2)


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)  # the command and its processes, once they have ended
    return ru.ru_utime + ru.ru_stime


def bench_throughput(n_sessions: int, repeats: int) -> str:
    from bladevib_ros.sim import ensure_session

    bags = [ensure_session("ideal", seed=100 + k, **THROUGHPUT_SESSION) for k in range(n_sessions)]
    runs: list[BatchRun] = []
    with tempfile.TemporaryDirectory() as tmp:
        catalogue = _catalogue(bags, Path(tmp) / "base")
        for _ in range(repeats):  # back to back, so that both see the same load
            runs += [_batch(catalogue, 1, Path(tmp)), _batch(catalogue, 2, Path(tmp))]
    spec = ", ".join(f"{k} {v:g}" for k, v in THROUGHPUT_SESSION.items())
    rows = "\n".join(f"| {r.workers} | {r.command_s:.1f} | {r.batch_s:.1f} | {r.cpu_s:.1f} | {r.load:.1f} |" for r in runs)
    med = {w: np.median([[r.command_s, r.batch_s, r.cpu_s] for r in runs if r.workers == w], axis=0) for w in (1, 2)}
    pairs = [(a.command_s / b.command_s, a.batch_s / b.batch_s) for a, b in zip(runs[::2], runs[1::2])]
    ratio = np.median(np.array(pairs), axis=0)
    return ("## Throughput on a LocalCluster\n\n"
            f"`bladevib fleet analyze --workers N` on {n_sessions} sessions of `ideal` ({spec}), 1 and 2 workers back to "
            f"back, {repeats} times. *command*: wall time of the whole command (cluster start-up included); *batch*: "
            "from the first task's start to the last result stored; *CPU*: the command and every process it "
            "started; load: the mean of the 1-min load average at start and end (the machine's "
            f"{os.cpu_count()} cores are shared).\n\n"
            "| workers | command (s) | batch (s) | CPU (s) | load |\n|---|---|---|---|---|\n" + rows + "\n\n"
            f"Medians: 1 worker {med[1][0]:.1f} s command / {med[1][1]:.1f} s batch / {med[1][2]:.1f} s CPU; "
            f"2 workers {med[2][0]:.1f} / {med[2][1]:.1f} / {med[2][2]:.1f}. Ratio 1 / 2 workers, median of the "
            f"back-to-back pairs: **{ratio[0]:.2f}×** on the command, **{ratio[1]:.2f}×** on the batch.\n")


PARTS = ("report", "alarms", "conditions", "throughput")


def run(quick: bool, parts=PARTS) -> str:
    bench = {"report": bench_report,
             "alarms": lambda: bench_alarms(3 if quick else 10, (480.0,) if quick else (240.0, 480.0)),
             "conditions": lambda: bench_conditions(2 if quick else 10, 480.0),
             "throughput": lambda: bench_throughput(4 if quick else 8, 1 if quick else 3)}
    return "\n".join(bench[p]() for p in parts)


def main(argv: list[str] | None = None) -> int:
    import argparse

    from bladevib_ros.bench.machine import standalone

    ap = argparse.ArgumentParser(add_help=False)
    ap.add_argument("--only", help=f"comma-separated parts of {', '.join(PARTS)} (default: all)")
    known, rest = ap.parse_known_args(argv)
    parts = known.only.split(",") if known.only else PARTS
    if not set(parts) <= set(PARTS):
        ap.error(f"--only: parts are {', '.join(PARTS)}")
    return standalone("fleet", "Fleet benchmark", lambda quick: run(quick, parts), rest)


if __name__ == "__main__":
    raise SystemExit(main())

"""Proposed points against the truth: ``bladevib points``, then ``bladevib analyze`` with its file.

The blade bends in cantilever modes, ``u(s, t) = Σ_k φ_k(s/L) q_k(t)``
(:func:`~bladevib_ros.sim.dynamics.cantilever_shape`); ``q_k`` follow by least squares
from the truth points, giving the truth (mm) at any span. A proposed point's span is
a linear fit along the truth points' principal axis; leave-one-out shows its error
(``loo_rmse_mm``). Sessions: the dev sessions, the demo, the scenes ideal and
complex_background, as proposed and with ``reference_length_mm`` set.

``python -m bladevib_ros.bench.points [--quick]`` writes docs/bench/points.md.
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

from bladevib_ros.core.metrics import agreement, match_stamps
from bladevib_ros.io.points import load_points
from bladevib_ros.io.tables import read_table
from bladevib_ros.sim.dynamics import cantilever_shape


def truth_spans(session: Path) -> tuple[dict[str, tuple[float, float, float]], float, list[int]]:
    """Truth blade points (id → x, y, span m), the blade length (m) and the mode orders of a session."""
    doc = yaml.safe_load((session / "scene.yaml").read_text())
    if "truth" in doc:  # the independent renderer's sessions
        pts = {p["id"]: (p["x"], p["y"], p["s_m"]) for p in doc["truth"]["points"] if p["role"] == "blade"}
        betas = [m["beta_L_used"] for m in doc["truth"]["modes"]]
        orders = [int(np.argmin([abs(b - c) for c in (1.8751, 4.6941, 7.8548, 10.9955)])) + 1 for b in betas]
        return pts, float(doc["turbine"]["blade_length_m"]), orders
    scene = doc["scene"]  # the project's simulator
    spans = scene["points"]["blade_spans_m"]
    cfg = load_points(session / "points.yaml")
    pts = {p.id: (p.x, p.y, s) for p, s in zip(cfg.blade, spans)}
    orders = [int(m.get("order", k + 1)) for k, m in enumerate(scene["modes"])]
    return pts, float(scene["blade"]["length_m"]), orders


def truth_at(session: Path, xy: dict[str, tuple[float, float]], axis: str = "x") -> tuple[np.ndarray, dict, float]:
    """Truth stamps (s), the truth displacement (mm, along ``axis``) at each point of ``xy``, and the
    leave-one-out RMSE (mm) of the reconstruction at the truth points."""
    pts, length_m, orders = truth_spans(session)
    gt = read_table(session / "ground_truth.csv")
    ids = list(pts)
    p = np.array([pts[i][:2] for i in ids], float)
    s = np.array([pts[i][2] for i in ids], float)
    centre = p.mean(axis=0)
    w, vec = np.linalg.eigh((p - centre).T @ (p - centre))
    along = vec[:, np.argmax(w)]
    fit = np.polyfit((p - centre) @ along, s, 1)

    def span(q):
        return float(np.polyval(fit, (np.asarray(q, float) - centre) @ along))

    def basis(spans):
        return np.column_stack([cantilever_shape(k, np.asarray(spans) / length_m) for k in orders])

    d = np.column_stack([gt.column(f"{i}_d{axis}_mm") for i in ids])  # (t, points)
    loo = []
    for j in range(len(ids)):
        rest = [i for i in range(len(ids)) if i != j]
        q, *_ = np.linalg.lstsq(basis(s[rest]), d[:, rest].T, rcond=None)
        loo.append(basis([span(p[j])]) @ q - d[:, j])
    q, *_ = np.linalg.lstsq(basis(s), d.T, rcond=None)
    out = {pid: (basis([span(v)]) @ q)[0] for pid, v in xy.items()}
    return gt.t_s, out, float(np.sqrt(np.mean(np.square(loo))))


ROOT = Path(__file__).resolve().parents[2]
DEV_SESSIONS = ROOT.parent / "shared" / "data" / "dev_sessions"


def true_reference_mm(session: Path, points_file: Path) -> float:
    """The true F1–F2 distance (mm) of a points file on a project scene: their pixel distance times the
    tower plane's scale in the first frame, the session's own F1–F2 ``reference_length_mm`` over their
    first-frame pixel distance (the scene's ``mm_per_px_fixed`` is that of the camera's nominal place, which
    the hover has left by the first frame: complex_background's is 1.7 % off)."""
    def spacing_px(cfg):
        f1, f2 = cfg.fixed[:2]
        return float(np.hypot(f1.x - f2.x, f1.y - f2.y))

    own = load_points(session / "points.yaml")
    return spacing_px(load_points(points_file)) * own.reference_length_mm / spacing_px(own)


def evaluate(session: Path, work: Path, with_reference: bool = False, label: str | None = None) -> list[dict]:
    """Propose points for ``session`` into ``work``, analyse with them, ρ per blade point against the truth.

    ``with_reference``: the one edit the file asks for, the true F1–F2 distance (:func:`true_reference_mm`)
    written in as ``reference_length_mm`` before the analysis. ``label``: the session's name in the rows
    (default: its folder's).
    """
    work.mkdir(parents=True, exist_ok=True)
    bladevib = [sys.executable, "-m", "bladevib_ros.cli"]
    points_file = work / "points.yaml"
    subprocess.run(bladevib + ["points", str(session), "--out", str(points_file)], check=True, capture_output=True)
    reference_mm = true_reference_mm(session, points_file) if with_reference else None
    if reference_mm is not None:
        text = points_file.read_text().replace("measure_axis:", f"reference_length_mm: {reference_mm}\nmeasure_axis:", 1)
        points_file.write_text(text)
    subprocess.run(bladevib + ["analyze", str(session), "--points", str(points_file), "--out", str(work / "out")],
                   check=True, capture_output=True)
    cfg = load_points(points_file)
    t_truth, truth, loo = truth_at(session, {p.id: (p.x, p.y) for p in cfg.blade}, cfg.measure_axis)
    disp = read_table(work / "out" / "displacement.csv")
    idx, matched = match_stamps(t_truth, disp.t_s)
    rows = []
    for p in cfg.blade:
        true = np.full(len(idx), np.nan)
        true[matched] = truth[p.id][idx[matched]]
        a = agreement(disp.column(f"{p.id}_d{cfg.measure_axis}_mm"), true)
        rows.append({"session": (label or session.name) + ("" if reference_mm is None else f" + reference {reference_mm:.0f} mm"),
                     "point": p.id, "x": p.x, "y": p.y, "rho": a.rho, "rmse_mm": a.rmse,
                     "peak_true_mm": a.peak_true, "n": a.n, "loo_rmse_mm": loo})
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| session | point | x, y (px) | ρ | RMSE (mm) | peak truth (mm) | frames | truth LOO RMSE (mm) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['session']} | {r['point']} | {r['x']:.0f}, {r['y']:.0f} | {r['rho']:.4f} | "
                     f"{r['rmse_mm']:.3f} | {r['peak_true_mm']:.1f} | {r['n']} | {r['loo_rmse_mm']:.3f} |")
    return "\n".join(lines)


SCENES = ("ideal", "complex_background")  # the project's simulated scenes (bladevib simulate), SCENE_S long
SCENE_S = 20.0


def run(quick: bool = False) -> str:
    from bladevib_ros.sim import ensure_session

    sessions = [DEV_SESSIONS / "dev_illumination_clutter"] + ([] if quick else [DEV_SESSIONS / "dev_hardmount_ambient"])
    simulated = {"demo": ROOT / "bags" / "demo"} | {s: ensure_session(s, duration_s=SCENE_S)
                                                    for s in SCENES[:1 if quick else None]}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for s in sessions:
            if s.is_dir():
                rows += evaluate(s, Path(tmp) / s.name)
        for name, s in simulated.items():
            rows += evaluate(s, Path(tmp) / name, label=name)
            rows += evaluate(s, Path(tmp) / f"{name}_ref", with_reference=True, label=name)
    return ("## Proposed points against the truth\n\n"
            "`bladevib points SESSION --out points.yaml`, then `bladevib analyze SESSION --points points.yaml`; "
            "ρ, RMSE along measure_axis against the cantilever-mode truth at each proposed point (module docstring); "
            "LOO: the truth reconstruction's own error at the truth points. Simulated scenes "
            f"({', '.join(SCENES)}: {SCENE_S:g} s) and the demo also with the one edit the file asks for, "
            "`reference_length_mm` (the true distance of the proposed F1 and F2, from the tower's scale in the "
            "first frame): without it the scale comes from the rangefinder and the tower-to-blade depth ratio from "
            "the motion parallax, applied from the first frame (`core/drift/record.py`).\n\n" + table(rows) + "\n")


def main(argv: list[str] | None = None) -> int:
    from bladevib_ros.bench.machine import standalone

    return standalone("points", "Proposed points", run, argv)


if __name__ == "__main__":
    sys.exit(main())

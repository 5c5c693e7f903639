"""``bladevib points``: the proposal on a session with known geometry, its files, and bad input."""
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from bladevib_ros.cli import main
from bladevib_ros.io.points import load_points

ROOT = Path(__file__).resolve().parents[1]
DEV = ROOT.parent / "shared" / "data" / "dev_sessions"
HARDMOUNT = DEV / "dev_hardmount_ambient"
needs_dev = pytest.mark.skipif(not HARDMOUNT.is_dir(), reason="../shared/data/dev_sessions not beside the repo")


@needs_dev
def test_proposal_on_the_blade(tmp_path, capsys):
    out = tmp_path / "points.yaml"
    assert main(["points", str(HARDMOUNT), "--out", str(out)]) == 0
    assert capsys.readouterr().out.startswith("points: ")
    cfg = load_points(out)
    assert "reference_length_mm" in out.read_text().split("measure_axis")[0]  # the header says to set it
    assert cfg.reference_length_mm is None and cfg.measure_axis == "x"
    truth = yaml.safe_load((HARDMOUNT / "scene.yaml").read_text())["truth"]["points"]
    blade = np.array([[p["x"], p["y"]] for p in truth if p["role"] == "blade"])
    assert 3 <= len(cfg.blade) <= 5
    axis = np.polyfit(blade[:, 1], blade[:, 0], 1)  # the blade's mid line (truth points on both edges)
    for p in cfg.blade:  # on the blade: within half its largest chord (65 px) of the mid line, plus 10 px
        assert abs(p.x - np.polyval(axis, p.y)) < 43, p
    ys = [p.y for p in cfg.blade]
    assert max(ys) - min(ys) > 200  # spread over the span
    assert len(cfg.fixed) == 2
    f1, f2 = ([p.x, p.y] for p in cfg.fixed)
    assert np.hypot(*np.subtract(f1, f2)) > 150  # a long reference length
    for p in cfg.fixed:  # off the blade (beyond its root, the hub is static structure too)
        assert not blade[:, 1].min() <= p.y <= blade[:, 1].max() or abs(p.x - np.polyval(axis, p.y)) > 100, p
    png = cv2.imread(str(tmp_path / "points.png"))
    assert png.shape == (720, 1280, 3)


@pytest.mark.parametrize("case", ["missing", "not_a_bag", "out_folder", "seconds", "port", "host"])
def test_bad_input_is_one_line(tmp_path, capsys, case):
    bag = HARDMOUNT if HARDMOUNT.is_dir() else ROOT / "bags" / "demo"
    argv = {"missing": ["points", str(tmp_path / "nope")],
            "not_a_bag": ["points", str(tmp_path)],
            "out_folder": ["points", str(bag), "--out", str(tmp_path / "no" / "points.yaml")],
            "seconds": ["points", str(bag), "--seconds", "0"],
            "port": ["points", str(bag), "--serve", "--port", "70000"],
            "host": ["points", str(bag), "--serve", "--host", "192.0.2.1", "--seconds", "0.5"]}[case]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bladevib points: error: "), err


@pytest.mark.slow
@needs_dev
@pytest.mark.parametrize("session", ["dev_hardmount_ambient", "dev_illumination_clutter"])
def test_proposed_points_rho(tmp_path, session):
    """End to end: proposed points, then analyze; ρ against the modal truth at their spans (bench.points)."""
    from bladevib_ros.bench.points import evaluate

    rows = evaluate(DEV / session, tmp_path)
    assert rows and min(r["rho"] for r in rows) >= 0.99, rows
    assert rows[0]["loo_rmse_mm"] < 0.1  # the truth at a proposed point is exact to this


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["ideal", "complex_background"])
def test_proposed_points_rho_on_the_projects_scenes(tmp_path, scene):
    """The project's scenes (20 s) as proposed, no edit: a textured blade (ideal), a cluttered backdrop moving by
    parallax (complex_background). Without reference_length_mm the tower's 0.25 m behind the blade is measured
    by the motion parallax and applied from the first frame (core/drift/record.py)."""
    from bladevib_ros.bench.points import SCENE_S, evaluate
    from bladevib_ros.sim import ensure_session

    session = ensure_session(scene, duration_s=SCENE_S)
    rows = evaluate(session, tmp_path)
    assert len(rows) >= 3 and min(r["rho"] for r in rows) >= 0.99, rows

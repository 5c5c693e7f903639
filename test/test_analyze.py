"""bladevib analyze on a simulated session: outputs per interfaces §2, and the live graph agrees."""
from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from bladevib_ros.graph import DEFAULT_NODES, POINTS_NODES, GraphSpec, run_graph
from bladevib_ros.paths import config_dir
from bladevib_ros.pipeline import PipelineParams, analyze_bag, result_from_recording
from bladevib_ros.sim import ensure_session

SESSION = {"duration_s": 8.0, "fps": 30.0}


@pytest.fixture(scope="module")
def session():
    return ensure_session("ideal", **SESSION)


@pytest.fixture(scope="module")
def offline(session):
    return analyze_bag(session)


def test_analyze_cli_writes_the_interface_files(session, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "bladevib_ros.cli", "analyze", str(session), "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.reader((out / "displacement.csv").open()))
    blade = ["P1", "P2", "P3", "P4", "P5"]
    assert rows[0] == ["t"] + [f"{p}_d{a}_mm" for p in blade for a in ("x", "y")]
    truth = list(csv.reader((session / "ground_truth.csv").open()))
    assert rows[0] == truth[0]
    assert len(rows) > 0.9 * len(truth)
    modal = json.loads((out / "modal.json").read_text())
    freqs = [m["frequency_hz"] for m in modal["modes"]]
    assert freqs == sorted(freqs)
    for m in modal["modes"]:
        assert set(m["shape"]) == set(blade)
        assert max(abs(v) for v in m["shape"].values()) == pytest.approx(1.0)
    metrics = json.loads((out / "metrics.json").read_text())
    assert {r["point"] for r in metrics["displacement"]} == set(blade)
    assert all(r["true_damping"] is not None for r in metrics["frequencies"])
    html = (out / "report.html").read_text()
    assert "<script" not in html and "<img" not in html  # every plot is inline SVG (test_report_svg checks them)
    assert "true ζ [%]" in html and "Telemetry" in html and "aperture problem" in html
    assert "<th></th>" not in html
    summary = json.loads((out / "run.json").read_text())
    assert set(summary) >= {"frames", "topics", "points", "telemetry", "warnings"}
    assert set(summary["frames"]) >= {"read", "used", "dropped", "bad"} and summary["frames"]["used"] == len(rows) - 1
    assert set(summary["points"]) == {*blade, "F1", "F2"}
    assert all(0.9 <= q["tracked_fraction"] <= 1 for q in summary["points"].values())
    assert "used" in summary["telemetry"] and "reason" in summary["telemetry"]


def test_edge_points_leave_the_unobservable_axis_empty(session, offline, tmp_path):
    """Interfaces §2: an edge point is measured across its edge only; the other axis is empty, not a projection."""
    from bladevib_ros.commands.analyze import write_outputs

    edge = [pid for pid in offline.blade_ids if offline.observed_axes(pid) != ("x", "y")]
    assert edge, "the ideal scene's blade points sit on its edges"
    write_outputs(offline, tmp_path)
    rows = list(csv.DictReader((tmp_path / "displacement.csv").open()))
    for pid in edge:
        (missing,) = {"x", "y"} - set(offline.observed_axes(pid))
        assert all(r[f"{pid}_d{missing}_mm"] == "" for r in rows)
        assert sum(r[f"{pid}_d{offline.observed_axes(pid)[0]}_mm"] != "" for r in rows) > 0.9 * len(rows)
        assert not [m for m in offline.metrics["displacement"] if m["point"] == pid and m["axis"] == missing]
    points = json.loads((tmp_path / "run.json").read_text())["points"]
    assert points[edge[0]]["axes"][missing].startswith("not observable")


def test_offline_displacement_follows_the_truth(offline):
    """The first mode (2.58 Hz) is found and the edgewise displacement correlates with the truth."""
    rows = [r for r in offline.metrics["displacement"] if r["axis"] == "x"]
    assert min(r["rho"] for r in rows) > 0.9
    found = [r for r in offline.metrics["frequencies"] if r["identified_hz"] is not None]
    assert any(abs(r["true_hz"] - 2.58) < 1e-6 and r["relative_error"] < 0.01 and r["mac"] > 0.95 for r in found)


def test_every_processed_frame_is_scored_against_its_truth_row(offline):
    measured = np.isfinite(offline.displacement_mm("P1", "x")).sum()
    assert {r["n"] for r in offline.metrics["displacement"]} == {measured}


def _with_truth(session, tmp_path, lines):
    """The session's bag with ``lines`` as its ground_truth.csv (the other files linked)."""
    bag = tmp_path / "bag"
    bag.mkdir()
    for f in session.iterdir():
        if f.name != "ground_truth.csv":
            (bag / f.name).symlink_to(f)
    (bag / "ground_truth.csv").write_text("\n".join(lines) + "\n")
    return bag


@pytest.mark.parametrize("rows", ["none", "reversed"])
def test_truth_without_rows_or_out_of_order_keeps_the_analysis(session, offline, tmp_path, rows):
    """A header-only ground_truth.csv leaves the figures empty; one in reverse time order scores as in order."""
    lines = (session / "ground_truth.csv").read_text().splitlines()
    res = analyze_bag(_with_truth(session, tmp_path, [lines[0]] + ([] if rows == "none" else lines[:0:-1])))
    assert len(res.displacement) == len(offline.displacement)
    if rows == "none":
        assert {r["n"] for r in res.metrics["displacement"]} == {0}
    else:
        assert res.metrics["displacement"] == offline.metrics["displacement"]


def test_unreadable_truth_is_a_note_not_a_lost_analysis(session, offline, tmp_path):
    lines = (session / "ground_truth.csv").read_text().splitlines()
    lines[3] = lines[3].replace(",", ",garbage", 1)
    res = analyze_bag(_with_truth(session, tmp_path, lines))
    assert len(res.displacement) == len(offline.displacement)
    assert [m["frequency_hz"] for m in res.modal["modes"]] == [m["frequency_hz"] for m in offline.modal["modes"]]
    assert not res.metrics
    assert any("no error figures" in n and "not a number" in n for n in res.stats.notes)


def test_bad_bag_is_one_line_error(tmp_path):
    (tmp_path / "metadata.yaml").write_text("not: a bag\n")
    proc = subprocess.run([sys.executable, "-m", "bladevib_ros.cli", "analyze", str(tmp_path), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "error" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.ros
def test_live_graph_in_lockstep_gives_the_offline_numbers(session, offline, tmp_path):
    """Interfaces §2: the same processing as the live node graph — here to 1e-6 mm."""
    recording = tmp_path / "live"
    overrides = {name: {"points_file": str(session / "points.yaml")} for name in POINTS_NODES if name in DEFAULT_NODES}
    overrides["bag_player"] = {"bag": str(session)}
    overrides["bag_recorder"] = {"output": str(recording), "topics": ["/tracks", "/displacement", "/drift"]}
    graph = run_graph(GraphSpec(params_file=config_dir() / "graph.yaml", nodes=(*DEFAULT_NODES, "bag_recorder"),
                                overrides=overrides))
    assert graph.exit_code == 0, graph.summary()
    live = result_from_recording(session, recording, PipelineParams.from_file())
    assert live.stats.frames_processed == offline.stats.frames_processed
    from bladevib_ros.commands.analyze import write_outputs  # what bladevib demo writes of a live run

    write_outputs(live, tmp_path / "demo_out")
    summary = json.loads((tmp_path / "demo_out" / "run.json").read_text())
    assert summary["topics"]["used"] == json.loads(json.dumps(offline.stats.topics.used))
    assert summary["frames"]["read"] == offline.stats.frames_read
    np.testing.assert_array_equal(live.t_s, offline.t_s)
    for pid in offline.blade_ids:
        for axis in ("x", "y"):
            np.testing.assert_allclose(live.displacement_mm(pid, axis), offline.displacement_mm(pid, axis),
                                       atol=1e-6, rtol=0, equal_nan=True)
    assert [m["frequency_hz"] for m in live.modal["modes"]] == pytest.approx(
        [m["frequency_hz"] for m in offline.modal["modes"]], abs=1e-9)

"""``bladevib analyze`` with a telemetry.tlog of the wrong clock or of another flight (interfaces §2 run.json)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bladevib_ros.io.tlog import TlogRecord, iter_tlog, write_tlog
from bladevib_ros.paths import bags_dir
from bladevib_ros.sim import ensure_session

SESSION = {"duration_s": 8.0, "fps": 30.0}  # test_analyze's
FLIGHTLOGS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "flightlogs"


@pytest.fixture(scope="module")
def session():
    return ensure_session("ideal", **SESSION)


def _with_tlog(session: Path, folder: Path, records: list[TlogRecord] | None) -> Path:
    """The session's bag beside another telemetry.tlog (None: without one)."""
    folder.mkdir()
    for f in session.iterdir():
        if f.name != "telemetry.tlog":
            (folder / f.name).symlink_to(f)
    if records is not None:
        write_tlog(folder / "telemetry.tlog", records)
    return folder


def _analyze(bag: Path, out: Path) -> tuple[subprocess.CompletedProcess, dict, dict]:
    proc = subprocess.run([sys.executable, "-m", "bladevib_ros.cli", "analyze", str(bag), "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    run = json.loads((out / "run.json").read_text())
    return proc, run, json.loads((out / "metrics.json").read_text())


def _rmse(metrics: dict) -> float:
    rows = [r["rmse_mm"] for r in metrics["displacement"] if r["axis"] == "x"]
    return sum(rows) / len(rows)


@pytest.fixture(scope="module")
def aligned(session, tmp_path_factory):
    return _analyze(session, tmp_path_factory.mktemp("aligned") / "out")


def test_the_sessions_own_tlog_is_fused_without_a_warning(aligned):
    proc, run, _ = aligned
    t = run["telemetry"]
    assert t["used"] and t["reason"] == "aligned" and t["offset_s"] == 0.0 and t["overlap_fraction"] > 0.95
    assert t["agreement"] > 0.4 and "telemetry" not in proc.stderr


@pytest.mark.parametrize("shift_s", [2.0, -2.0])
def test_a_tlog_shifted_by_2_s_is_corrected(session, aligned, tmp_path, shift_s):
    records = [TlogRecord(r.recv_ns + int(shift_s * 1e9), r.msg) for r in iter_tlog(session / "telemetry.tlog")]
    proc, run, metrics = _analyze(_with_tlog(session, tmp_path / "bag", records), tmp_path / "out")
    t, frame_s = run["telemetry"], 1 / SESSION["fps"]
    assert t["used"] and t["reason"] == "clock offset corrected"
    assert abs(t["offset_s"] - shift_s - aligned[1]["telemetry"]["estimated_offset_s"]) < frame_s
    warnings = [line for line in proc.stderr.splitlines() if "telemetry clock corrected" in line]
    assert len(warnings) == 1 and warnings[0].startswith("bladevib analyze: warning: ")
    assert _rmse(metrics) <= 1.1 * _rmse(aligned[2])


def test_a_tlog_of_another_flight_is_refused_and_the_images_alone_used(session, tmp_path):
    demo = list(iter_tlog(bags_dir() / "demo" / "telemetry.tlog"))  # another flight of the same hour
    proc, run, metrics = _analyze(_with_tlog(session, tmp_path / "foreign", demo), tmp_path / "out")
    t = run["telemetry"]
    assert not t["used"] and "does not match the camera motion" in t["reason"] and t["overlap_fraction"] > 0.95
    refused = [line for line in proc.stderr.splitlines() if "telemetry not fused" in line]
    assert len(refused) == 1 and refused[0] in [f"bladevib analyze: warning: {w}" for w in run["warnings"]]
    _, _, alone = _analyze(_with_tlog(session, tmp_path / "no_tlog", None), tmp_path / "out_alone")
    assert (tmp_path / "out" / "displacement.csv").read_text() == (tmp_path / "out_alone" / "displacement.csv").read_text()
    assert metrics == alone


@pytest.mark.skipif(not (FLIGHTLOGS / "sitl_arduplane_quadplane_vtol.tlog").is_file(), reason="../shared absent")
def test_a_tlog_of_years_before_is_refused_for_no_overlap(session, tmp_path):
    sitl = list(iter_tlog(FLIGHTLOGS / "sitl_arduplane_quadplane_vtol.tlog"))
    proc, run, _ = _analyze(_with_tlog(session, tmp_path / "bag", sitl), tmp_path / "out")
    t = run["telemetry"]
    assert not t["used"] and t["reason"].startswith("no time overlap") and t["overlap_fraction"] == 0.0
    assert sum("telemetry not fused: no time overlap" in line for line in proc.stderr.splitlines()) == 1

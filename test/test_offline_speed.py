"""The offline path's speed work changes nothing it measures; the OpenCV-LK peer of bench/offline runs."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from faults import points_yaml, session, tiny_bag
from test_rectified import _decoder_children

from bladevib_ros.bench import offline
from bladevib_ros.core import tracker as tracker_module
from bladevib_ros.core.tracker import MultiPointTracker, to_float_image
from bladevib_ros.io.bag import SessionBag
from bladevib_ros.io.points import load_points
from bladevib_ros.io.rectified import DecoderWorker, bag_frames
from bladevib_ros.io.tables import read_table
from bladevib_ros.pipeline import PipelineParams, analyze_bag
from bladevib_ros.errors import InputError


def test_float_conversion_into_a_buffer_is_the_same_bits():
    rng = np.random.default_rng(1)
    for img, scale in ((rng.integers(0, 256, (37, 53), dtype=np.uint8), 255),
                       (rng.integers(0, 65536, (37, 53), dtype=np.uint16), 65535)):
        buf = np.full(img.shape, np.nan, np.float32)
        got = to_float_image(img, buf)
        assert got is buf
        assert np.array_equal(got.view(np.uint32), (img.astype(np.float32) * np.float32(1 / scale)).view(np.uint32))
    assert to_float_image(img, np.empty((2, 2), np.float32)).shape == img.shape  # another shape: a new array


def test_tracker_with_its_reused_frame_buffer_tracks_as_with_fresh_frames(monkeypatch):
    """Nothing the tracker keeps may be a view of a frame's float image: each frame overwrites it."""
    bag = session()
    points = load_points(bag / "points.yaml")
    with SessionBag(bag) as s:
        frames = [f for _, f in zip(range(40), bag_frames(s))]
    reused = MultiPointTracker(points)
    a = [reused.update(g, t) for t, g in frames]
    monkeypatch.setattr(tracker_module, "to_float_image", lambda img, out=None: to_float_image(img))
    fresh = MultiPointTracker(points)
    b = [fresh.update(g, t) for t, g in frames]
    for x, y in zip(a, b):
        assert np.array_equal(x.x, y.x, equal_nan=True) and np.array_equal(x.y, y.y, equal_nan=True)
        assert np.array_equal(x.valid, y.valid) and np.array_equal(x.confidence, y.confidence)


def test_a_decoder_started_before_bad_input_is_stopped(tmp_path):
    bag = tiny_bag(tmp_path / "bag", n_frames=5)
    decoder = DecoderWorker(bag)
    with pytest.raises(InputError):
        analyze_bag(bag, tmp_path / "missing.yaml", PipelineParams(), decoder=decoder)
    assert _decoder_children() == []


def test_analyze_command_leaves_no_decoder_after_bad_points(tmp_path):
    bag = tiny_bag(tmp_path / "bag", n_frames=5)
    bad = points_yaml(tmp_path / "points.yaml", [{"id": "P1", "role": "blade", "x": 9999.0, "y": 5.0, "size": 16}])
    r = subprocess.run([sys.executable, "-m", "bladevib_ros.cli", "analyze", str(bag), "--points", str(bad),
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120, env=dict(os.environ))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert r.stderr.startswith("bladevib analyze: error:")


def test_lk_peer_writes_displacement_and_peaks(tmp_path):
    bag = session()
    doc = offline.peer(bag, tmp_path)
    table = read_table(tmp_path / "displacement.csv")
    blade = [p.id for p in load_points(bag / "points.yaml").blade]
    assert table.columns == [f"{p}_d{a}_mm" for p in blade for a in "xy"]
    assert doc["frames"] == len(table.t_s) > 100
    assert np.isfinite(table.values).mean() > 0.9
    assert all(offline.PEER_MIN_HZ <= f for f in doc["peaks_hz"])
    rmse = offline.rmse_against_truth(bag, tmp_path / "displacement.csv", "x")
    assert rmse is not None and np.isfinite(rmse)


def test_page_section_has_every_method_and_ratios():
    times = {"bladevib analyze": [(2.0, 2.5), (3.0, 3.5), (2.5, 3.0)], "OpenCV-LK peer": [(4.0, 4.0), (6.0, 6.0), (5.0, 5.0)]}
    text = offline._section(Path("bag"), 600, 10.0, times, {"bladevib analyze": 0.1, "OpenCV-LK peer": None}, None, None, 3)
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.strip("|").split("|")] for line in text.splitlines()
            if line.startswith("| bladevib") or line.startswith("| OpenCV")}
    assert rows["bladevib analyze"][1:3] == ["2.50", "4.00×"] and rows["bladevib analyze"][5:7] == ["0.50", "0.60"]
    assert rows["OpenCV-LK peer"][5:7] == ["1.00", "1.00"] and rows["OpenCV-LK peer"][7] == "–"


def test_tlog_telemetry_is_what_the_player_publishes_without_the_message_layer():
    """The offline path splits a tlog's samples as the bag player's mavros messages carry them (core types
    only): the same samples as through those messages, and nodes.telemetry_msgs is not imported for it."""
    bag = session()
    probe = ("import sys\nfrom pathlib import Path\nfrom bladevib_ros.io.bag import SessionBag\n"
             "from bladevib_ros.pipeline import _telemetry\n"
             f"with SessionBag(Path({str(bag)!r})) as s: n = len(_telemetry(s))\n"
             "print(n, 'bladevib_ros.nodes.telemetry_msgs' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, env=dict(os.environ))
    assert r.returncode == 0, r.stderr
    n, imported = r.stdout.split()
    assert int(n) > 0 and imported == "False"
    from bladevib_ros.io.tlog import read_tlog_telemetry
    from bladevib_ros.nodes.telemetry_msgs import msg_to_telemetry, samples_to_msgs
    from bladevib_ros.pipeline import _as_published

    samples = read_tlog_telemetry(bag / "telemetry.tlog")
    through_messages = [msg_to_telemetry(topic, msg) for _, topic, msg in samples_to_msgs(samples)]
    assert list(_as_published(samples)) == through_messages
    assert any(s.range_m is not None for s in through_messages)  # the float32 rounding is exercised


def test_page_says_when_the_tree_is_not_the_commit():
    times = {"bladevib analyze": [(2.0, 2.0)], "OpenCV-LK peer": [(4.0, 4.0)]}
    rmse = {"bladevib analyze": None, "OpenCV-LK peer": None}
    assert "not as committed" not in offline._section(Path("bag"), 600, 10.0, times, rmse, None, None, 1)
    assert "3 files of bladevib_ros/ not as committed" in offline._section(Path("bag"), 600, 10.0, times, rmse, None,
                                                                           None, 1, uncommitted=3)


def test_bladevib_bench_writes_the_offline_page_too(tmp_path, monkeypatch):
    """``bladevib bench --only offline``: the section in the combined page and docs/bench/offline.md beside it."""
    import argparse

    from bladevib_ros.commands import bench

    monkeypatch.setattr(offline, "run", lambda quick=False: "## the offline section")
    out = tmp_path / "docs" / "benchmarks.md"
    assert bench.run(argparse.Namespace(only="offline", quick=True, out=str(out))) == 0
    page = (tmp_path / "docs" / "bench" / "offline.md").read_text()
    assert "## the offline section" in page and "bladevib bench --only offline --quick" in page
    assert "## the offline section" in out.read_text()


def test_bladevib_bench_only_leaves_the_page_of_all_areas(tmp_path, monkeypatch):
    """``--only`` without ``--out`` writes the area's own page, never a docs/benchmarks.md of that area alone."""
    import argparse

    from bladevib_ros.commands import bench

    monkeypatch.setattr(offline, "run", lambda quick=False: "## the offline section")
    monkeypatch.setattr(bench, "DOCS", tmp_path / "docs")
    assert bench.run(argparse.Namespace(only="offline", quick=False, out=None)) == 0
    assert "## the offline section" in (tmp_path / "docs" / "bench" / "offline.md").read_text()
    assert not (tmp_path / "docs" / "benchmarks.md").exists()


def test_cpu_breakdown_of_a_short_bag_has_every_stage_and_the_tracker_inside_tracking(tmp_path):
    bag = tiny_bag(tmp_path / "bag", n_frames=12)
    shutil.copy(session() / "points.yaml", bag / "points.yaml")
    doc = offline.breakdown(bag)
    assert doc["frames"] == 12
    assert set(doc["stages"]) == {"imports", "undistorted frames in, tracking", "drift compensation",
                                  "modal identification, outputs", "decoding, undistortion (decoder process)"}
    assert doc["stages"]["decoding, undistortion (decoder process)"] > 0
    update, sample = doc["functions"]["MultiPointTracker.update"], doc["functions"]["sample_patch"]
    assert doc["calls"]["MultiPointTracker.update"] == 12 and doc["calls"]["sample_patch"] > 12
    assert 0 < sample < update <= doc["stages"]["undistorted frames in, tracking"]
    text = "\n".join(offline._breakdown_section(doc))
    assert "| `sample_patch` |" in text and "| imports |" in text and "per frame of 12" in text
    assert tracker_module.to_float_image is to_float_image  # the timed functions are put back
    assert MultiPointTracker.update.__name__ == "update" and not hasattr(MultiPointTracker.update, "__wrapped__")

"""Points changed at run time, applied offline: the recorded changes read from a bag, the tracker switching at
their stamps as the tracker node does, the record padded to the last set."""
import numpy as np
import pytest
from rosbags.typesys.stores.ros2_jazzy import std_msgs__msg__String as String

from bladevib_ros.core.tracker import TrackerParams
from bladevib_ros.core.types import DisplacementFrame, TrackFrame
from bladevib_ros.io.bag import TYPESTORE, open_writer
from bladevib_ros.io.points import PointsError, change_text, parse_change, parse_points, recorded_changes
from bladevib_ros.points_replay import SwitchingTracker, _padded_displacement, _padded_tracks

from tracker_data import fork_frame, fourier_shift

KNOBS = [(305.0, 110.0), (365.0, 110.0)]  # the two textured knobs of the fork (tracker_data)


def _points(xy):
    return parse_points({"points": [{"id": f"P{i + 1}", "x": x, "y": y, "size": 32} for i, (x, y) in enumerate(xy)]})


def _bag(path, texts):
    writer = open_writer(path)
    conn = writer.add_connection("/bladevib/points", "std_msgs/msg/String", typestore=TYPESTORE)
    for k, text in enumerate(texts):
        writer.write(conn, k + 1, TYPESTORE.serialize_cdr(String(data=text), "std_msgs/msg/String"))
    writer.close()
    return path


def test_recorded_changes_are_read_in_stamp_order_and_a_bad_one_is_refused(tmp_path):
    one, two = _points(KNOBS[:1]), _points(KNOBS)
    bag = _bag(tmp_path / "bag", [change_text(two, 900, ("P1",)), change_text(one, 500)])
    changes = recorded_changes(bag)
    assert [(c.from_stamp_ns, c.points.ids, c.moved) for c in changes] == [(500, ["P1"], ()), (900, ["P1", "P2"], ("P1",))]
    assert recorded_changes(_bag(tmp_path / "none", [])) == []
    with pytest.raises(PointsError, match="/bladevib/points"):
        recorded_changes(_bag(tmp_path / "bad", ["points: ["]))


def test_switching_tracker_adds_and_moves_points_at_their_stamps():
    img = fork_frame()
    start = _points(KNOBS[:1])
    added = _points(KNOBS)  # P2 added
    moved = _points([KNOBS[0], (KNOBS[1][0] + 4.0, KNOBS[1][1])])  # then P2 put 4 px to the right
    from bladevib_ros.io.points import PointsChange

    tracker = SwitchingTracker(start, TrackerParams(), [PointsChange(moved, 4, ("P2",)), PointsChange(added, 2)])
    frames = [tracker.update(fourier_shift(img, 0.5 * k, 0.0), k) for k in range(6)]
    assert [len(f.x) for f in frames] == [1, 1, 2, 2, 2, 2]
    assert [s.start_ns for s in tracker.stretches] == [0, 2, 4]
    # P1 carries on from where it is tracked: at frame 2 it has moved 1 px with the image
    assert tracker.stretches[1].tracked.points[0].x == pytest.approx(KNOBS[0][0] + 0.5, abs=0.05)
    # P2 moved: restarted where it was put (not where it was tracked), then follows the image
    assert tracker.stretches[2].tracked.points[1].x == KNOBS[1][0] + 4.0
    # the drift compensator restarts with the change's own set
    assert tracker.stretches[2].configured == moved
    assert frames[5].x[1] == pytest.approx(KNOBS[1][0] + 4.0 + 0.5, abs=0.05)


def test_padding_to_the_last_set():
    tr = TrackFrame(7, np.array([1.0]), np.array([2.0]), np.ones(1), np.full(1, 0.9), np.ones(1, bool))
    padded = _padded_tracks(tr, 3)
    assert padded.valid.tolist() == [True, False, False] and np.isnan(padded.x[1:]).all() and padded.x[0] == 1.0
    d = DisplacementFrame(7, ["P1"], np.array([0.5]), np.array([0.25]), np.ones(1, bool), mm_per_px=2.0)
    out = _padded_displacement(d, ["P1", "P6"])
    assert out.ids == ["P1", "P6"] and out.valid.tolist() == [True, False] and out.dx_mm[0] == 0.5
    assert np.isnan(out.dy_mm[1]) and out.mm_per_px == 2.0
    assert _padded_displacement(d, ["P1"]) is d


@pytest.mark.slow  # a lockstep console run of the demo with --record, then analyze: 1-3 min on the loaded machine
@pytest.mark.ros
def test_analyze_of_a_recorded_console_run_gives_the_live_displacements(tmp_path):
    """Issue target: a point added and one moved at run time; analyze of the recorded inputs within 1e-6 mm of live.

    The console's ``lead_s`` is 0: each click asks for the newest frame the console has seen, which the
    tracker has already tracked, so it takes the change at a later image (as a click does on a loaded
    machine) and the recorded changes must say which."""
    import subprocess
    import sys
    import time
    from pathlib import Path

    import yaml

    from bladevib_ros.bench.console import _address, click, compare_analyze, midpoints, records, session_inputs, state
    from bladevib_ros.io.bag import SessionBag

    root = Path(__file__).resolve().parents[1]
    demo = root / "bags" / "demo"
    params = root / "config" / "graph.yaml"
    late_clicks = tmp_path / "graph.yaml"
    late_clicks.write_text(yaml.safe_dump({**yaml.safe_load(params.read_text()),
                                           "/**/console": {"ros__parameters": {"lead_s": 0.0}}}))
    live = tmp_path / "live"
    out = tmp_path / "console.txt"
    with out.open("w") as log:
        proc = subprocess.Popen([sys.executable, "-m", "bladevib_ros.cli", "console", str(demo), "--rate", "0",
                                 "--params", str(late_clicks), "--record", str(live), "--duration", "300"],
                                stdout=log, stderr=subprocess.STDOUT)
        try:
            url = _address(out, proc)
            while len(state(url)["samples"]) < 30 and proc.poll() is None:
                time.sleep(0.2)
            x, y = midpoints(url)[0]
            added = click(url, x, y)
            n = len(state(url)["samples"])
            while len(state(url)["samples"]) < n + 30 and proc.poll() is None:
                time.sleep(0.2)
            x, y = midpoints(url)[2]
            assert click(url, x, y, "P2") == "P2"
            assert proc.wait(300) == 0
        finally:
            proc.kill()
    with SessionBag(live) as bag:
        asked = sorted(parse_change(bag.deserialize(raw, c.msgtype).data).from_stamp_ns
                       for _, _, raw, c in bag.messages(["/bladevib/points"]))
    taken = [c.from_stamp_ns for c in recorded_changes(live)]
    displacement = records(live, "/displacement")
    assert len(asked) == len(taken) == 2 and all(t > a for a, t in zip(asked, taken)) and set(taken) <= set(displacement)
    result = compare_analyze(displacement, session_inputs(live, tmp_path / "inputs", demo), params)
    assert added == "P6" and result["changes"] == 2
    assert result["common"] == result["live"] > 100 and result["valid_differs"] == 0
    assert result["max_diff_mm"] <= 1e-6, result

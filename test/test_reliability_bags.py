"""Bag and points faults: `bladevib track` / `bladevib analyze` and the bag_player console script.

Expected for input that cannot be used: a clear one-line error, a non-zero exit,
no traceback. Expected for input that can be used in part (service-event or
unknown topics next to the images): success, the stray topics skipped.
"""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bladevib_ros.cli import main as cli
from faults import (RECORD_ALL_EXTRA, SERVICE_EVENTS, copy_bag, points_yaml, record_all_bag, session, sqlite_bag_missing_db,
                    storage_files, tiny_bag, truncate_file)


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    """In-process CLI run: an uncaught exception (a traceback) fails the test by itself."""
    code = cli([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code: int, err: str, command: str, *words: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code != 0
    assert len(lines) == 1, f"expected one line, got: {err!r}"
    assert lines[0].startswith(f"bladevib {command}: error: "), lines[0]
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], lines[0]


@pytest.fixture(scope="module")
def good_bag(tmp_path_factory):
    return tiny_bag(tmp_path_factory.mktemp("bags") / "good", n_frames=20)


def tracks_rows(path: Path) -> list[str]:
    return path.read_text().splitlines()


def test_good_bag_baseline(good_bag, tmp_path, capsys):
    code, _, err = run_cli(capsys, "track", good_bag, "--out", tmp_path / "t.csv")
    assert code == 0, err
    rows = tracks_rows(tmp_path / "t.csv")
    assert len(rows) == 21 and rows[0].startswith("t,P1_x,P1_y,P1_scale,P1_valid")


def test_truncated_mcap(good_bag, tmp_path, capsys):
    bag = copy_bag(good_bag, tmp_path / "truncated")
    truncate_file(storage_files(bag)[0], 0.6)
    code, _, err = run_cli(capsys, "track", bag, "--out", tmp_path / "t.csv")
    assert_one_line_error(code, err, "track", str(bag))


def test_truncated_mcap_analyze(good_bag, tmp_path, capsys):
    bag = copy_bag(good_bag, tmp_path / "truncated")
    truncate_file(storage_files(bag)[0], 0.6)
    code, _, err = run_cli(capsys, "analyze", bag, "--out", tmp_path / "out")
    assert_one_line_error(code, err, "analyze", str(bag))


def test_sqlite3_bag_with_missing_db(tmp_path, capsys):
    bag = sqlite_bag_missing_db(tmp_path / "nodb")
    code, _, err = run_cli(capsys, "track", bag, "--out", tmp_path / "t.csv")
    assert_one_line_error(code, err, "track")


def test_sqlite3_bag_readable(tmp_path, capsys):
    """The same content in sqlite3 storage tracks like the mcap bag (both storages must be readable)."""
    bag = tiny_bag(tmp_path / "sq", n_frames=10, storage="sqlite3")
    code, _, err = run_cli(capsys, "track", bag, "--out", tmp_path / "t.csv")
    assert code == 0, err
    assert len(tracks_rows(tmp_path / "t.csv")) == 11


@pytest.mark.parametrize("kind", ["service_events", "unknown_type"])
def test_stray_topics_are_skipped(tmp_path, capsys, kind):
    bag = tiny_bag(tmp_path / kind, n_frames=10, **{kind: True})
    code, _, err = run_cli(capsys, "track", bag, "--out", tmp_path / "t.csv")
    assert code == 0, err
    assert "Traceback" not in err
    assert len(tracks_rows(tmp_path / "t.csv")) == 11


def run_json(out: Path) -> dict:
    import json
    return json.loads((out / "run.json").read_text())


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_record_all_bag_is_analyzed_with_its_camera(tmp_path, capsys, storage):
    """A `ros2 bag record -a` bag (service events as rosbag2 writes them, /parameter_events, /rosout,
    /tf, a vendor type, a second camera): rosbags' AnyReader refuses it; analyze reads the /camera
    pair of interfaces §1 and counts every other topic as ignored."""
    from rosbags.highlevel import AnyReader

    from bladevib_ros.io.bag import TYPESTORE

    bag = record_all_bag(tmp_path / "all", n_frames=60, storage=storage)
    with pytest.raises(Exception):  # the bag is one that the whole-bag reader cannot open
        with AnyReader([bag], default_typestore=TYPESTORE):
            pass
    code, out, err = run_cli(capsys, "analyze", bag, "--out", tmp_path / "out")
    assert code == 0, err
    assert "Traceback" not in err
    summary = run_json(tmp_path / "out")
    assert summary["topics"]["used"] == {"/camera/image_raw/compressed": 60, "/camera/camera_info": 60}
    ignored = summary["topics"]["ignored"]
    assert set(ignored) == {*RECORD_ALL_EXTRA, *SERVICE_EVENTS, "/vendor/status",
                            "/gimbal_cam/image_raw/compressed", "/gimbal_cam/camera_info"}
    assert ignored["/gimbal_cam/image_raw/compressed"] == 60 and ignored["/camera_driver/get_parameters/_service_event"] == 12
    assert summary["frames"]["used"] == summary["frames"]["read"] == 60
    assert any("/gimbal_cam/image_raw/compressed" in w for w in summary["warnings"])


def test_several_cameras_are_named_then_chosen(tmp_path, capsys):
    bag = record_all_bag(tmp_path / "two", cameras=("/front", "/down"), n_frames=30)
    code, _, err = run_cli(capsys, "analyze", bag, "--out", tmp_path / "out")
    assert_one_line_error(code, err, "analyze", "/front/image_raw/compressed", "/down/image_raw/compressed",
                          "--image-topic", "/down/camera_info")
    code, _, err = run_cli(capsys, "analyze", bag, "--out", tmp_path / "out", "--image-topic", "/down/image_raw/compressed")
    assert code == 0, err
    assert set(run_json(tmp_path / "out")["topics"]["used"]) == {"/down/image_raw/compressed", "/down/camera_info"}
    code, _, err = run_cli(capsys, "analyze", bag, "--out", tmp_path / "out", "--camera-info-topic", "/front/camera_info")
    assert code == 0, err  # the camera of that camera_info
    assert set(run_json(tmp_path / "out")["topics"]["used"]) == {"/front/image_raw/compressed", "/front/camera_info"}
    code, _, err = run_cli(capsys, "analyze", bag, "--out", tmp_path / "out", "--image-topic", "/side/image_raw")
    assert_one_line_error(code, err, "analyze", "/side/image_raw", "/front/image_raw/compressed")


def test_empty_bag(tmp_path, capsys):
    bag = tiny_bag(tmp_path / "empty", empty=True)
    code, _, err = run_cli(capsys, "track", bag, "--out", tmp_path / "t.csv")
    assert_one_line_error(code, err, "track")


def test_not_a_bag(tmp_path, capsys):
    (tmp_path / "nobag").mkdir()
    (tmp_path / "nobag" / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    code, _, err = run_cli(capsys, "track", tmp_path / "nobag", "--out", tmp_path / "t.csv")
    assert_one_line_error(code, err, "track")


def good_points():
    import yaml
    return yaml.safe_load((session() / "points.yaml").read_text())["points"]


@pytest.mark.parametrize("fault", ["outside", "duplicate"])
def test_bad_points_yaml(good_bag, tmp_path, capsys, fault):
    pts = good_points()
    if fault == "outside":
        pts[0] = {**pts[0], "x": 700.0}  # the image is 640 px wide
        words = ["P1"]
    else:
        pts[1] = {**pts[1], "id": pts[0]["id"]}
        words = ["P1"]
    f = points_yaml(tmp_path / "points.yaml", pts, reference_length_mm=3500.0)
    for command, extra in (("track", ["--out", tmp_path / "t.csv"]), ("analyze", ["--out", tmp_path / "out"])):
        code, _, err = run_cli(capsys, command, good_bag, "--points", f, *extra)
        assert_one_line_error(code, err, command, *words)


def run_player(bag: Path, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    """bag_player as its console script would run it (main()), unpaced, no subscribers needed."""
    code = "import sys; from bladevib_ros.nodes.bag_player import main; sys.exit(main())"
    return subprocess.run([sys.executable, "-c", code, "--ros-args", "-p", f"bag:={bag}", "-p", "rate:=50.0",
                           "-p", "min_subscribers:=0", "-p", "wait_timeout_s:=0.1", "-p", "settle_s:=0.0",
                           "-p", "end_grace_s:=0.1"],
                          capture_output=True, text=True, timeout=timeout_s, env=dict(os.environ))


@pytest.mark.ros
def test_bag_player_truncated_mcap(good_bag, tmp_path):
    bag = copy_bag(good_bag, tmp_path / "truncated")
    truncate_file(storage_files(bag)[0], 0.6)
    r = run_player(bag)
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("bag_player: error:")]
    assert len(errors) == 1 and str(bag) in errors[0], r.stderr


@pytest.mark.ros
def test_bag_player_missing_sqlite_db(tmp_path):
    r = run_player(sqlite_bag_missing_db(tmp_path / "nodb"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert [ln for ln in r.stderr.splitlines() if ln.startswith("bag_player: error:")], r.stderr


@pytest.mark.ros
def test_bag_player_plays_bag_with_service_events(tmp_path):
    """A Jazzy `ros2 bag record -a` bag carries service-event topics: played without them, exit 0."""
    r = run_player(tiny_bag(tmp_path / "svc", n_frames=10, service_events=True))
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr


# ---- security: how inputs are parsed, and file paths given as parameters --------------------------
PACKAGE = Path(__file__).resolve().parents[1] / "bladevib_ros"
UNSAFE = [  # (pattern, why): nothing from a bag, a parameter or a file may reach these
    (r"\byaml\.load\(", "yaml.load without SafeLoader can build arbitrary objects"),
    (r"\byaml\.(unsafe_load|full_load|load_all)\(", "unsafe YAML loaders"),
    (r"Loader\s*=\s*yaml\.(Loader|UnsafeLoader|FullLoader)", "unsafe YAML loader"),
    (r"\bimport pickle\b|\bpickle\.|\bimport dill\b|\bmarshal\.loads", "pickle-like deserialisation executes code"),
    (r"(?<![\w.])eval\(|(?<![\w.])exec\(", "eval/exec of text"),
    (r"allow_pickle\s*=\s*True", "numpy pickles"),
    (r"shell\s*=\s*True", "shell command lines built from inputs"),
]


def test_no_unsafe_deserialisation_in_the_package():
    import re

    hits = []
    for path in PACKAGE.rglob("*.py"):
        for n, line in enumerate(path.read_text().splitlines(), 1):
            for pattern, why in UNSAFE:
                if re.search(pattern, line):
                    hits.append(f"{path.relative_to(PACKAGE.parent)}:{n}: {why}: {line.strip()}")
    assert not hits, "\n".join(hits)
    assert any("yaml.safe_load(" in p.read_text() for p in PACKAGE.rglob("*.py"))  # YAML is read, safely


def test_yaml_with_python_tags_is_rejected(tmp_path, good_bag, capsys):
    """A points.yaml carrying a Python object tag is refused by the safe loader (one line), never run."""
    evil = tmp_path / "points.yaml"
    marker = tmp_path / "pwned"
    evil.write_text(f"!!python/object/apply:os.system ['touch {marker}']\n")
    code, _, err = run_cli(capsys, "track", good_bag, "--points", evil, "--out", tmp_path / "t.csv")
    assert_one_line_error(code, err, "track")
    assert not marker.exists()


def run_node_main(name: str, *params: str) -> subprocess.CompletedProcess:
    code = f"import sys; from bladevib_ros.nodes.{name} import main; sys.exit(main())"
    args = [sys.executable, "-c", code, "--ros-args"]
    for p in params:
        args += ["-p", p]
    return subprocess.run(args, capture_output=True, text=True, timeout=60, env=dict(os.environ))


@pytest.mark.ros
@pytest.mark.parametrize("name,param", [
    ("tracker", "points_file:=/nonexistent/points.yaml"),
    ("undistort", "camera_info_file:=/nonexistent/camera.yaml"),
    ("mavlink_bridge", "signing_key_file:=/nonexistent/key"),
    ("mavlink_bridge", "connection:=/nonexistent/telemetry.tlog"),
    ("bag_player", "bag:=/nonexistent/bag"),
    ("bag_recorder", "output:=/proc/forbidden/bag"),
])
def test_parameter_paths_validated(name, param):
    """A file path parameter that does not work stops the node at start with one line, exit != 0."""
    r = run_node_main(name, param)
    assert r.returncode != 0
    assert "Traceback" not in r.stderr, r.stderr
    path = param.split(":=", 1)[1]
    assert any(path in ln for ln in r.stderr.splitlines() if "error" in ln.lower()), r.stderr


def test_readme_states_dds_exposure():
    text = (PACKAGE.parent / "README.md").read_text()
    for word in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"):
        assert word in text


def _connections_only(path: Path, topics: dict[str, str]) -> Path:
    from bladevib_ros.io.bag import TYPESTORE, open_writer

    writer = open_writer(path)
    for topic, msgtype in topics.items():
        writer.add_connection(topic, f"sensor_msgs/msg/{msgtype}", typestore=TYPESTORE)
    writer.close()
    return path


@pytest.mark.parametrize("topics, chosen", [
    ({"/cam/image_raw": "Image", "/cam/image_raw/compressed": "CompressedImage", "/cam/image_rect": "Image",
      "/cam/camera_info": "CameraInfo"}, ("/cam/image_raw", "/cam/camera_info")),  # one camera: the raw image
    ({"/a/image_raw/compressed": "CompressedImage", "/a/camera_info": "CameraInfo",
      "/camera/image_raw/compressed": "CompressedImage", "/camera/camera_info": "CameraInfo"},
     ("/camera/image_raw/compressed", "/camera/camera_info")),  # interfaces §1's /camera among several
    ({"/a/image_raw": "Image", "/b/image_raw": "Image", "/b/camera_info": "CameraInfo"},
     ("/b/image_raw", "/b/camera_info")),  # the one camera that can be rectified
    ({"/a/image_raw": "Image", "/calib/camera_info": "CameraInfo"}, ("/a/image_raw", "/calib/camera_info")),
    ({"/a/image_raw": "Image", "/b/image_raw": "Image"}, "several cameras"),
])
def test_camera_choice(tmp_path, topics, chosen):
    from bladevib_ros.io.bag import BagError, SessionBag

    with SessionBag(_connections_only(tmp_path / "b", topics)) as bag:
        if isinstance(chosen, str):
            with pytest.raises(BagError, match=chosen):
                bag.image_topic
        else:
            assert (bag.image_topic, bag.camera_info_topic) == chosen

"""``bladevib graph``: launch-free start/stop in one process and in several, signals, dead nodes, bad input."""
from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import pytest
from session_bags import PERIOD_NS, STAMP0_NS, read_messages, write_session
from test_bag_recorder import _mcap_stamps

from bladevib_ros.graph import GraphError, GraphSpec, run_graph
from bladevib_ros.io.bag import CAMERA_INFO_TOPIC, IMAGE_TOPIC, BagError, SessionBag
from bladevib_ros.paths import config_dir

pytestmark = pytest.mark.ros
STAMPS = [STAMP0_NS + i * PERIOD_NS for i in range(30)]


def _params(tmp_path, out, **player) -> object:
    player = {"rate": 0.0, "lockstep_topic": "", "settle_s": 0.3, "end_grace_s": 0.3, **player}
    lines = ["/**/bag_player:", "  ros__parameters:"] + [f"    {k}: {_yaml(v)}" for k, v in player.items()]
    lines += ["/**/bag_recorder:", "  ros__parameters:", f"    output: {out}",
              f"    topics: [{IMAGE_TOPIC}, {CAMERA_INFO_TOPIC}]"]
    path = tmp_path / "graph.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _yaml(value) -> str:
    return ("true" if value else "false") if isinstance(value, bool) else f'"{value}"' if isinstance(value, str) else str(value)


def _spec(tmp_path, src, processes=False, **player):
    return GraphSpec(_params(tmp_path, tmp_path / "out", **player), nodes=("bag_player", "bag_recorder"),
                     overrides={"bag_player": {"bag": str(src)}}, processes=processes)


def test_graph_in_one_process_plays_a_bag_into_the_recorder_and_stops_by_itself(tmp_path):
    src = write_session(tmp_path / "src", 30, "mcap")
    result = run_graph(_spec(tmp_path, src))
    assert (result.reason, result.exit_code) == ("finished", 0), result.summary()
    assert read_messages(tmp_path / "out") == read_messages(src)
    line = result.summary()
    assert "\n" not in line and line.startswith("graph: finished after ")
    assert [(n.name, n.alive, n.messages, n.drops) for n in result.nodes] == [
        ("bag_player", True, 60, 0), ("bag_recorder", True, 60, 0)]


def test_graph_in_processes_plays_a_bag_into_the_recorder_and_stops_by_itself(tmp_path):
    # A fresh interpreter, as a user runs it: Fast DDS reads the SHM profile at a process's first participant.
    src = write_session(tmp_path / "src", 30, "mcap")
    params = _params(tmp_path, tmp_path / "out")
    proc = subprocess.run([sys.executable, "-m", "bladevib_ros.cli", "graph", "--params", str(params), "--bag", str(src),
                           "--nodes", "bag_player,bag_recorder", "--processes"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert read_messages(tmp_path / "out") == read_messages(src)
    (line,) = proc.stdout.splitlines()
    assert line.startswith("graph: finished after ")
    assert line.endswith("| bag_player: exited 0, 60 msgs, 0 drops | bag_recorder: alive, 60 msgs, 0 drops")


def _graph_cli(tmp_path, src, *extra):
    params = _params(tmp_path, tmp_path / "out", rate=1.0, loop=True)
    return subprocess.Popen([sys.executable, "-m", "bladevib_ros.cli", "graph", "--params", str(params), "--bag", str(src),
                             "--nodes", "bag_player,bag_recorder", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize("extra", [(), ("--processes",)], ids=["one_process", "processes"])
def test_sigterm_stops_promptly_and_leaves_a_readable_bag(tmp_path, extra):
    src = write_session(tmp_path / "src", 30, "mcap")
    proc = _graph_cli(tmp_path, src, *extra)
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 15
        while not any(f"recording {IMAGE_TOPIC}" in line for line in lines) and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(1.5)  # the looping player is mid-bag
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        stdout, _ = proc.communicate(timeout=30)
        stop_s = time.monotonic() - sent
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 0, "".join(lines)
    # STOP_GRACE_S bounds the stop at ~2 s on a quiet machine; on a loaded one only a stop that hangs (no
    # SIGKILL after the grace) takes many times that
    assert stop_s < 15.0
    assert stdout.startswith("graph: signal after ") and "bag_recorder: alive" in stdout
    got = [s for s, _ in read_messages(tmp_path / "out")[IMAGE_TOPIC]]
    assert len(got) >= 20 and got == [STAMPS[i % 30] for i in range(len(got))]  # every frame, in order, looping
    assert _mcap_stamps(tmp_path / "out") == got


def test_duration_stops_the_graph(tmp_path):
    src = write_session(tmp_path / "src", 30, "mcap")
    spec = _spec(tmp_path, src, rate=1.0, loop=True)
    spec.duration_s = 1.0
    result = run_graph(spec)
    assert (result.reason, result.exit_code) == ("duration", 0)
    assert 1.0 <= result.elapsed_s < 5.0  # stopped, not run to the end of a looping bag


def test_a_node_that_dies_makes_the_graph_fail(tmp_path, monkeypatch):
    real = SessionBag.messages

    def truncated_midway(self, topics=None):
        for k, message in enumerate(real(self, topics)):
            if k == 10:
                raise BagError(f"bag {self.path} is corrupt or truncated: unexpected end of chunk")
            yield message

    monkeypatch.setattr(SessionBag, "messages", truncated_midway)
    src = write_session(tmp_path / "src", 30, "mcap")
    result = run_graph(_spec(tmp_path, src))
    assert (result.reason, result.exit_code) == ("node died", 1)
    player = next(n for n in result.nodes if n.name == "bag_player")
    assert not player.alive and "truncated" in player.error
    assert [s for s, _ in read_messages(tmp_path / "out")[IMAGE_TOPIC]] == STAMPS[:5]  # what came before is kept


def test_bad_bag_in_a_node_process_fails_the_graph(tmp_path):
    spec = _spec(tmp_path, tmp_path / "nope", processes=True)
    result = run_graph(spec)
    assert (result.reason, result.exit_code) == ("node died", 1)
    assert "bag_player: exited 2" in result.summary()


def test_bad_bag_one_process_cli_one_line_error(tmp_path):
    params = _params(tmp_path, tmp_path / "out")
    proc = subprocess.run([sys.executable, "-m", "bladevib_ros.cli", "graph", "--params", str(params),
                           "--bag", str(tmp_path / "nope"), "--nodes", "bag_player"],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"bladevib graph: error: bag_player: bag directory not found: {tmp_path / 'nope'}"]


@pytest.mark.parametrize("nodes, params, match", [
    (("bag_player", "nonsense"), "graph.yaml", "unknown node 'nonsense'"),
    (("bag_player",), "missing.yaml", "parameter file not found"),
    (("bag_player",), "bad.yaml", "not a ROS 2 parameter file"),
])
def test_bad_graph_requests(tmp_path, nodes, params, match):
    (tmp_path / "bad.yaml").write_text("bag_player:\n  rate: 1.0\n")
    path = config_dir() / params if params == "graph.yaml" else tmp_path / params
    with pytest.raises(GraphError, match=match):
        GraphSpec(path, nodes=nodes)


def test_shipped_files():
    import xml.etree.ElementTree as ET

    import yaml

    from bladevib_ros.graph import NODES, check_params_file, shm_profile

    check_params_file(config_dir() / "graph.yaml")
    keys = yaml.safe_load((config_dir() / "graph.yaml").read_text())
    assert all(k == "/**" or k.removeprefix("/**/") in NODES for k in keys)
    ns = {"d": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.parse(shm_profile()).getroot()
    shm = next(t for t in root.iterfind(".//d:transport_descriptor", ns) if t.findtext("d:type", namespaces=ns) == "SHM")
    assert int(shm.findtext("d:segment_size", namespaces=ns)) >= 16 * 2**20
    assert int(shm.findtext("d:maxMessageSize", namespaces=ns)) >= 4 * 2**20
    assert root.findtext(".//d:useBuiltinTransports", namespaces=ns) == "false"
    assert {t.findtext("d:type", namespaces=ns) for t in root.iterfind(".//d:transport_descriptor", ns)} == {"SHM", "UDPv4"}


POINTS_YAML = """measure_axis: x
reference_length_mm: 800.0
points:
  - {id: P1, role: blade, x: 100.0, y: 60.0, size: 16}
  - {id: F1, role: fixed, x: 30.0, y: 30.0, size: 16}
  - {id: F2, role: fixed, x: 30.0, y: 90.0, size: 16}
"""


def _pipeline(tmp_path, processes, **player):
    from bladevib_ros.graph import DEFAULT_NODES, POINTS_NODES

    src = write_session(tmp_path / "src", 30, "mcap", width=160, height=120)
    (src / "points.yaml").write_text(POINTS_YAML)
    overrides = {"bag_player": {"bag": str(src), **player},
                 **{n: {"points_file": str(src / "points.yaml")} for n in POINTS_NODES if n in DEFAULT_NODES}}
    return run_graph(GraphSpec(config_dir() / "graph.yaml", nodes=DEFAULT_NODES, overrides=overrides, processes=processes))


def test_full_pipeline_in_lockstep_in_one_process(tmp_path):
    """config/graph.yaml as shipped: every image goes through undistort, tracker, drift and modal, none dropped."""
    result = _pipeline(tmp_path, processes=False)
    assert (result.reason, result.exit_code) == ("finished", 0), result.summary()
    assert [(n.name, n.alive, n.messages, n.drops) for n in result.nodes] == [
        ("bag_player", True, 60, 0), ("undistort", True, 30, 0), ("tracker", True, 30, 0),
        ("drift_compensator", True, 30, 0), ("modal_identifier", True, 30, 0)]


@pytest.mark.slow
def test_full_pipeline_in_processes_with_a_late_tracker(tmp_path, monkeypatch):
    """The tracker process starts 5 s after the others (it imports longest; more so on a loaded machine).
    The player waits until every link's publisher has matched its subscribers (graph.pipeline_subscribers),
    so the first image is not lost between undistort and the tracker (without the wait: tracker 29 msgs,
    drift 29, one lockstep stall)."""
    from bladevib_ros.graph import ProcessGraph

    command = ProcessGraph.command
    monkeypatch.setattr(ProcessGraph, "command", lambda self, name: [
        arg if i != 2 or name != "tracker" else "import time; time.sleep(5); " + arg
        for i, arg in enumerate(command(self, name))])
    result = _pipeline(tmp_path, processes=True, wait_timeout_s=60.0)
    assert (result.reason, result.exit_code) == ("finished", 0), result.summary()
    assert [(n.name, n.alive, n.messages, n.drops) for n in result.nodes] == [
        ("bag_player", False, 60, 0), ("undistort", True, 30, 0), ("tracker", True, 30, 0),
        ("drift_compensator", True, 30, 0), ("modal_identifier", True, 30, 0)], result.summary()


def test_pipeline_subscribers_count_the_started_consumers_of_each_link(tmp_path):
    from bladevib_ros.graph import DEFAULT_NODES, pipeline_subscribers

    def links(nodes, **overrides):
        return pipeline_subscribers(GraphSpec(config_dir() / "graph.yaml", nodes=nodes, overrides=overrides))

    assert links(DEFAULT_NODES) == ["/camera/image_rect:1", "/tracks:1", "/displacement:1"]
    assert links(("bag_player", "undistort", "drift_compensator")) == []  # no tracker: nothing between them
    assert links(("bag_player", "tracker", "drift_compensator", "bag_recorder"), bag_recorder={"topics": ["/tracks", "/x"]}) == [
        "/tracks:2"]
    assert links(("bag_player", "tracker", "bag_recorder")) == ["/tracks:1"]  # the recorder's topics unset: all
    spec = GraphSpec(config_dir() / "graph.yaml", nodes=DEFAULT_NODES)
    assert spec.node_overrides("bag_player") == {"wait_for_subscribers": links(DEFAULT_NODES), "telemetry_lead_s": 0.1,
                                                 "lockstep_ahead": 3}
    given = GraphSpec(config_dir() / "graph.yaml", nodes=DEFAULT_NODES, overrides={
        "bag_player": {"wait_for_subscribers": ["/a:1"], "telemetry_lead_s": 0.2, "lockstep_ahead": 0}})
    assert given.node_overrides("bag_player") == {"wait_for_subscribers": ["/a:1"], "telemetry_lead_s": 0.2,
                                                  "lockstep_ahead": 0}
    assert given.node_overrides("tracker") == {}
    # the player's telemetry lead is the drift compensator's (one value for player, node and analyze), and it
    # plays as many images ahead as the compensator holds back
    drift = GraphSpec(config_dir() / "graph.yaml", nodes=DEFAULT_NODES, overrides={
        "drift_compensator": {"telemetry_lead_s": 0.07, "smoothing_lag_frames": 5}})
    assert drift.node_overrides("bag_player")["telemetry_lead_s"] == 0.07
    assert drift.node_overrides("bag_player")["lockstep_ahead"] == 5
    assert "lockstep_ahead" not in GraphSpec(config_dir() / "graph.yaml", nodes=("bag_player", "undistort", "tracker")
                                             ).node_overrides("bag_player")
    params = tmp_path / "p.yaml"  # the recorder's topics from the parameter file, the node's section first
    params.write_text("/**:\n  ros__parameters:\n    topics: [/a]\n/**/bag_recorder:\n  ros__parameters:\n    topics: [/tracks]\n")
    assert pipeline_subscribers(GraphSpec(params, nodes=("tracker", "drift_compensator", "bag_recorder"))) == ["/tracks:2"]

"""The console's parts without ROS or a browser: overlay drawing, points changes, state, the server's security."""
import json
import threading
import urllib.error
import urllib.request

import numpy as np
import pytest

from bladevib_ros.core.types import DisplacementFrame, PointsConfig, PointSpec, TrackFrame
from bladevib_ros.errors import InputError
from bladevib_ros.report.overlay import GREEN, RED, OverlayStyle, confidence_colour, draw_overlay, scale_bar_mm
from bladevib_ros.web.console_server import address_line, make_server
from bladevib_ros.web.console_state import ConsoleState

POINTS = PointsConfig(points=(PointSpec("P1", "blade", 100.0, 50.0, 32, 32), PointSpec("F1", "fixed", 30.0, 30.0, 16, 16),
                              PointSpec("F2", "fixed", 30.0, 150.0, 16, 16)), reference_length_mm=1000.0)


def test_confidence_colours_and_scale_bar():
    assert confidence_colour(0.2) == RED and confidence_colour(float("nan")) == RED
    assert confidence_colour(0.9) == GREEN and confidence_colour(0.75) == GREEN
    assert confidence_colour(0.6) not in (RED, GREEN)
    assert scale_bar_mm(10.0, 640) == 1000  # 1 m = 100 px fits in 160 px, 2 m does not
    assert scale_bar_mm(float("nan"), 640) is None


def test_overlay_draws_points_in_their_colour_at_their_place():
    img = np.full((200, 320), 90, np.uint8)
    tracks = TrackFrame(0, np.array([100.0, 30.0, 30.0]), np.array([50.0, 30.0, 150.0]), np.ones(3),
                        np.array([0.9, 0.2, 0.9]), np.array([True, False, True]))
    out = draw_overlay(img, POINTS, tracks, 5.0, OverlayStyle(width_px=160))
    assert out.shape == (100, 160, 3)
    # P1 (valid, 0.9): a green square of side 16 px centred on (50, 25) in the half-size overlay
    assert tuple(out[25 - 8, 50]) == GREEN and tuple(out[25, 50]) == (90, 90, 90)
    assert tuple(out[15 - 4, 15]) == RED  # F1 (lost): the top of its red diamond
    assert (out[90:, :40] == 255).any()  # the scale bar (1 m = 100 px at full size, 50 here)


def _state():
    state = ConsoleState(POINTS, clock=lambda: 10.0)
    state.set_image_size(320, 200)
    state.set_tracks(1_000_000_000, np.array([100.0, 30.0, 30.0]), np.array([50.0, 30.0, 150.0]), np.ones(3, bool))
    return state


def test_add_point_validates_and_names():
    state = _state()
    change = state.apply_click({"x": 200.0, "y": 100.0, "role": "blade"}, lead_ns=200_000_000)
    assert change.points.ids == ["P1", "F1", "F2", "P2"] and change.from_stamp_ns == 1_200_000_000 and change.moved == ()
    assert state.apply_click({"x": 250, "y": 100, "role": "fixed"}, 0).points.ids[-1] == "F3"
    for x, y, role in ((5.0, 100.0, "blade"), (float("nan"), 1.0, "blade"), ("1", 2, "blade"), (True, 2, "blade"),
                       (100.0, 100.0, "tower")):
        with pytest.raises((ValueError, InputError)):
            state.apply_click({"x": x, "y": y, "role": role}, 0)
    assert state.points.ids == ["P1", "F1", "F2", "P2", "F3"]  # the bad ones changed nothing
    with pytest.raises(ValueError, match="no frame"):
        ConsoleState(POINTS).apply_click({"x": 100.0, "y": 100.0}, 0)


def test_move_point_keeps_its_id_and_is_validated():
    state = _state()
    change = state.apply_click({"id": "P1", "x": 150.0, "y": 60.0}, lead_ns=0)
    assert change.moved == ("P1",) and change.points.ids == ["P1", "F1", "F2"]
    assert (change.points.points[0].x, change.points.points[0].y, change.points.points[0].width_px) == (150.0, 60.0, 32)
    for doc in ({"id": "P9", "x": 150.0, "y": 60.0}, {"id": "P1", "x": 2.0, "y": 60.0}, {"id": "P1", "x": None, "y": 1}):
        with pytest.raises((ValueError, InputError)):
            state.apply_click(doc, 0)
    assert state.points == change.points  # the bad ones changed nothing
    assert state.clicks[-1].point_id == "P1"
    state.add_displacement(DisplacementFrame(999_000_000, ["P1"], np.ones(1), np.zeros(1), np.ones(1, bool)))
    assert state.clicks[-1].latency_s is None  # a value from before the move is not the moved point's


def test_traces_spectrum_and_click_latency():
    state = _state()
    state.apply_click({"x": 200.0, "y": 100.0}, 0)
    fps, f_hz = 50.0, 4.0
    for k in range(500):
        t_ns = 1_000_000_000 + round(k / fps * 1e9)
        state.add_displacement(DisplacementFrame(t_ns, ["P1"], np.array([3.0 * np.sin(2 * np.pi * f_hz * k / fps)]),
                                                 np.zeros(1), np.array([True])))
    u = state.update(0)
    assert u["cursor"] == 500 and len(u["samples"]) == 500 and u["trace_ids"] == ["P1"]
    assert state.update(u["cursor"])["samples"] == []  # nothing new since
    spec = u["spectrum"]
    peak = spec["freq_hz"][int(np.argmax(spec["amplitude_mm"]["P1"]))]
    assert abs(peak - f_hz) < 0.2 and abs(max(spec["amplitude_mm"]["P1"]) - 3.0) < 0.5
    assert u["clicks"][0]["latency_s"] is None  # P2 is not in the displacement yet


@pytest.fixture
def server():
    def serve(token):
        state = _state()
        stop = threading.Event()
        clicks = []
        def on_click(doc):
            clicks.append(doc)
            change = state.apply_click(doc, 0)
            return {"moved": change.moved[0]} if change.moved else {"added": change.points.ids[-1]}

        srv = make_server(state, on_click, stop, "127.0.0.1", 0, token)
        threading.Thread(target=srv.serve_forever, daemon=True).start()
        started.append((srv, stop))
        return f"http://127.0.0.1:{srv.server_address[1]}", clicks

    started = []
    yield serve
    for srv, stop in started:
        stop.set()
        srv.shutdown()
        srv.server_close()


def _request(url, body=None, headers=None):
    req = urllib.request.Request(url, data=None if body is None else body.encode(), headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as resp:
            return resp.status, json.loads(resp.read() or b"null")
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def test_token_is_required_for_everything(server):
    base, clicks = server("s3cret")
    for path in ("/", "/api/state", "/frame.jpg", "/events"):
        assert _request(base + path)[0] == 403, path
    assert _request(base + "/api/state?token=wrong")[0] == 403
    assert _request(base + "/api/state?token=s3cret")[0] == 200
    json_body = {"Content-Type": "application/json"}
    assert _request(base + "/api/points", '{"x": 200, "y": 100}', json_body)[0] == 403
    assert clicks == []
    status, doc = _request(base + "/api/points", '{"x": 200, "y": 100}', {**json_body, "X-Token": "s3cret"})
    assert (status, doc) == (200, {"added": "P2"}) and clicks == [{"x": 200, "y": 100}]
    status, doc = _request(base + "/api/points", '{"id": "P2", "x": 210, "y": 100}', {**json_body, "X-Token": "s3cret"})
    assert (status, doc) == (200, {"moved": "P2"})


def test_bad_posts_are_refused_with_a_reason(server):
    base, clicks = server("")
    json_body = {"Content-Type": "application/json"}
    assert _request(base + "/api/points", '{"x": 200, "y": 100}', {"Content-Type": "text/plain"})[0] == 415
    assert _request(base + "/api/points", '{"x": 200, "y": 100}', {**json_body, "Origin": "http://evil.example"})[0] == 403
    for body in ("[1, 2]", "{", '{"x": 1e400, "y": 1}', '{"x": 2, "y": 100}', '{"x": 200, "y": 100, "role": 7}',
                 '{"id": "P7", "x": 200, "y": 100}', '{"id": ["P1"], "x": 200, "y": 100}'):
        status, doc = _request(base + "/api/points", body, json_body)
        assert status == 400 and doc["error"], body
    assert _request(base + "/api/points", "x" * 5000, json_body)[0] == 400
    assert _request(base + "/api/points", '{"x": 200, "y": 100}', json_body)[0] == 200
    assert _request(base + "/api/state")[1]["points"][-1]["id"] == "P2"


def test_address_line():
    class S:
        server_address = ("0.0.0.0", 8123)
    assert address_line(S, "") == "console: http://0.0.0.0:8123/"
    assert address_line(S, "abc") == "console: http://0.0.0.0:8123/?token=abc"


def test_points_changes_apply_at_their_stamp():
    from std_msgs.msg import String

    from bladevib_ros.nodes.points_topic import PointsChange, PointsUpdates, change_text, parse_change

    class FakeNode:
        def create_subscription(self, msg_type, topic, callback, qos):
            self.deliver = callback

    two = PointsConfig(points=POINTS.points + (PointSpec("P2", "blade", 200.0, 100.0, 32, 32),),
                       reference_length_mm=1000.0)
    assert parse_change(change_text(two, 123)) == PointsChange(two, 123, ())
    assert parse_change(change_text(two, 123, ("P2",))).moved == ("P2",)
    with pytest.raises(InputError, match="moved"):
        parse_change(change_text(two, 123) + "moved: [P7]\n")
    errors, node = [], FakeNode()
    updates = PointsUpdates(node, errors.append)
    node.deliver(String(data=change_text(two, 2_000)))
    assert updates.take(1_000) is None and updates.take(2_000) == two and updates.take(3_000) is None
    node.deliver(String(data=change_text(POINTS, 2_500)))  # already passed: applies at the next message, counted
    assert updates.late == 1 and updates.take(3_001) == POINTS
    node.deliver(String(data=change_text(two, 4_000, ("P1",))))
    node.deliver(String(data=change_text(two, 4_100)))  # due together: the newest set, every move
    assert updates.take_change(5_000) == PointsChange(two, 4_100, ("P1",))
    for bad in ("points: [", change_text(two, 5).replace("from_stamp_ns: 5", "from_stamp_ns: soon"), "a: 1"):
        node.deliver(String(data=bad))
    assert len(errors) == 3 and updates.take(10_000) is None


def test_layouts_open_topics_that_the_graph_publishes(tmp_path):
    """Every topic in the Foxglove and PlotJuggler layouts is published by the overlay node or the pipeline."""
    import re
    import xml.etree.ElementTree as ET
    from pathlib import Path

    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from bladevib_ros.nodes.overlay import OverlayNode

    root = Path(__file__).resolve().parents[1]
    context = Context()
    rclpy.init(args=[], context=context)
    try:
        node = OverlayNode(context=context, parameter_overrides=[
            Parameter("points_file", value=str(root / "bags" / "demo" / "points.yaml"))])
        published = {p.topic_name for p in node.publishers} | {"/drift", "/modes/json"}  # drift_compensator, modal_identifier
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    layout = json.loads((root / "config" / "foxglove_layout.json").read_text())
    fox = set()
    for panel in layout["configById"].values():
        for path in [p["value"] for p in panel.get("paths", [])] + [panel.get("topicPath"), panel.get("topicToRender"),
                                                                   panel.get("imageMode", {}).get("imageTopic")]:
            if path:
                fox.add(re.match(r"(/[\w/]+?)(\.|$)", path).group(1))
    assert {"/overlay/compressed", "/plot/displacement", "/diagnostics"} <= fox and fox <= published, fox - published
    xml = ET.parse(root / "config" / "plotjuggler_layout.xml").getroot()
    subscribed = {t.get("name") for t in xml.iter("topic")}
    assert subscribed <= published, subscribed - published
    for curve in xml.iter("curve"):  # PlotJuggler names a JointState entry /<topic>/<name>/position
        assert any(curve.get("name").startswith(t + "/") for t in subscribed), curve.get("name")


def test_points_carry_on_from_where_the_tracker_has_them():
    from bladevib_ros.core.points_change import continue_from

    changed = PointsConfig(points=POINTS.points + (PointSpec("P2", "blade", 200.0, 100.0, 32, 32),),
                           reference_length_mm=1000.0)
    pos = np.array([[104.5, 52.0], [np.nan, np.nan], [31.0, 151.0]])  # F1 lost: it stays where configured
    out = continue_from(POINTS, pos, changed)
    assert [(p.id, p.x, p.y) for p in out.points] == [("P1", 104.5, 52.0), ("F1", 30.0, 30.0), ("F2", 31.0, 151.0),
                                                      ("P2", 200.0, 100.0)]
    assert out.reference_length_mm == 1000.0


def test_the_view_takes_the_graph_in_batches_by_reference_and_draws_only_what_is_wanted(tmp_path):
    """GraphView in one process: the pipeline's messages handed (nothing over DDS for it), one turn feeds the
    console's state, a frame is drawn only while a page wants one, and not again for the same tracks."""
    import rclpy
    from rclpy.context import Context
    from std_msgs.msg import Header

    from bladevib_ros.io.points import dump_points
    from bladevib_ros.nodes.common import LeanNode
    from bladevib_ros.nodes.inbox import LocalPublisher
    from bladevib_ros.nodes.messages import displacement_to_msg, image_to_msg, ns_to_stamp, tracks_to_msg
    from bladevib_ros.nodes.view import GraphView, ViewSettings
    from sensor_msgs.msg import Image, PointCloud2

    (tmp_path / "points.yaml").write_text(dump_points(POINTS))
    context = Context()
    rclpy.init(args=[], context=context)
    try:
        node = LeanNode("viewer", context=context, start_parameter_services=False, poll_services=False)
        producer = LeanNode("pipeline", context=context)
        view = GraphView(node, ViewSettings(str(tmp_path / "points.yaml"), 5.0, OverlayStyle(width_px=160)))
        state = ConsoleState(view.points)
        view.listener = state
        pubs = {t: LocalPublisher(producer, m, t, 10) for t, m in (("camera/image_rect", Image), ("tracks", PointCloud2),
                                                                  ("displacement", PointCloud2))}
        over_dds = []
        for pub in pubs.values():
            pub._pub.publish = over_dds.append
        header = Header(stamp=ns_to_stamp(1_000_000_000), frame_id="camera")
        tracks = TrackFrame(1_000_000_000, np.array([100.0, 30.0, 30.0]), np.array([50.0, 30.0, 150.0]), np.ones(3),
                            np.full(3, 0.9), np.ones(3, bool))
        pubs["camera/image_rect"].publish(image_to_msg(header, np.full((200, 320), 90, np.uint8)))
        pubs["tracks"].publish(tracks_to_msg(header, tracks))
        pubs["displacement"].publish(displacement_to_msg(header, DisplacementFrame(
            1_000_000_000, ["P1"], np.array([1.5]), np.zeros(1), np.ones(1, bool)), [0]))
        assert over_dds == []  # the view's taps are in this process (and nothing else listens in this test's domain)
        view._turn()
        assert state.frame_seq == 0  # no page has read the state: nothing drawn
        u = state.update(0)
        assert u["image_size"] == (320, 200) and u["tracked"][0] == [100.0, 50.0] and u["samples"] == [[0.0, 1.5]]
        view._turn()
        assert state.frame_seq == 1 and state.frame_jpeg.startswith(b"\xff\xd8")  # a page read it: drawn
        view._next_overlay_s = 0.0
        view._turn()
        assert state.frame_seq == 1  # no new tracks: not drawn again
        for n in (producer, node):
            n.destroy_node()
        view.close()
    finally:
        rclpy.try_shutdown(context=context)

"""The drift_compensator node checks its telemetry as the offline path does (core/telemetry_gate.py), on
/diagnostics: another flight's stream is refused, a shifted clock corrected (callbacks called directly, in
the order a live graph delivers them), the check in a worker thread beside the frames' callback."""
import time
from dataclasses import replace

import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Header

from bladevib_ros.io.points import dump_points
from bladevib_ros.nodes.drift_compensator import DriftCompensatorNode
from bladevib_ros.nodes.messages import tracks_to_msg
from bladevib_ros.nodes.telemetry_msgs import ns_to_stamp, telemetry_to_msgs
from bladevib_ros.sim.hover import Condition, make_session
from test_drift_node import _camera_info

HOVER = Condition("hover", duration_s=14.0, fps=30.0, jitter_deg=0.3)


@pytest.fixture(scope="module")
def hover():
    return make_session(HOVER)


def _node(ros_context, tmp_path, session):
    points_file = tmp_path / "points.yaml"
    points_file.write_text(dump_points(session.points))
    node = DriftCompensatorNode(context=ros_context, parameter_overrides=[
        Parameter("points_file", value=str(points_file)), Parameter("mode", value="fused"),
        Parameter("smoothing_lag_frames", value=0), Parameter("telemetry_lead_s", value=0.0)])
    node._on_camera_info(_camera_info(session))
    node._pub.publish = lambda msg: None
    return node


def _events(session, telemetry):
    """(stamp, kind 0 tracks / 1 telemetry, topic, message) in the order a live graph delivers them."""
    events = [(s.stamp_ns, 1, topic, msg) for s in telemetry for topic, msg in telemetry_to_msgs(s)]
    events += [(f.stamp_ns, 0, None, tracks_to_msg(Header(stamp=ns_to_stamp(f.stamp_ns), frame_id="camera"), f))
               for f in session.frames]
    return sorted(events, key=lambda e: e[:2])


def _run(ros_context, tmp_path, session, telemetry):
    """Every message in order; a check started waits for its worker before the next message, as in real time
    (a check of tenths of a second against recheck_s of 10 s)."""
    node = _node(ros_context, tmp_path, session)
    fused_before = None
    for stamp, kind, topic, msg in _events(session, telemetry):
        if kind == 0:
            node._on_tracks(msg)
            if node._running is not None:
                node._running[2].result()
            if fused_before is None and node._gate.decision is not None:
                fused_before = len(node._pending_telemetry)
        else:
            node._on_telemetry(topic, msg)
    node.close()
    return node, fused_before


def test_another_flights_telemetry_is_refused_on_diagnostics_and_no_longer_fused(ros_context, tmp_path, hover):
    other = make_session(replace(HOVER, seed=3))
    node, fused_before = _run(ros_context, tmp_path, hover, other.telemetry)
    values = node.diag.values
    assert values["telemetry_check"].startswith("refused: telemetry does not match the camera motion")
    assert float(values["telemetry_agreement"]) < 0.75
    assert node.diag.counters["telemetry_check_warnings"] == 1
    assert len(node._pending_telemetry) == fused_before  # nothing fused after the decision
    assert node.diag.counters["telemetry_in"] > fused_before + 100
    node.destroy_node()


def test_a_shifted_telemetry_clock_is_corrected_on_diagnostics(ros_context, tmp_path, hover):
    shift_ns = 2_000_000_000
    node, _ = _run(ros_context, tmp_path, hover, [replace(s, stamp_ns=s.stamp_ns + shift_ns) for s in hover.telemetry])
    values = node.diag.values
    assert values["telemetry_check"] == "fused: clock offset corrected"
    assert abs(float(values["telemetry_offset_s"]) - 2.0 - HOVER.latency_s) < 1.0 / HOVER.fps
    newest = node._pending_telemetry[-1].stamp_ns  # fused on the images' clock
    assert abs(newest - hover.telemetry[-1].stamp_ns) < 0.1e9
    node.destroy_node()


def test_the_check_runs_beside_the_frames_callback(ros_context, tmp_path, hover, monkeypatch):
    """A check made slow (1 s more) does not hold up the frame that brings it due: every tracks callback
    returns within a fraction of it, the decision is pending meanwhile and taken at a frame after it ends."""
    from bladevib_ros.core import telemetry_gate

    real = telemetry_gate.check_telemetry

    def slow(*args, **kwargs):
        time.sleep(1.0)
        return real(*args, **kwargs)

    monkeypatch.setattr(telemetry_gate, "check_telemetry", slow)
    node = _node(ros_context, tmp_path, hover)
    events = iter(_events(hover, hover.telemetry))
    callback_s = []
    for _, kind, topic, msg in events:
        if kind == 1:
            node._on_telemetry(topic, msg)
            continue
        start = time.perf_counter()
        node._on_tracks(msg)
        callback_s.append(time.perf_counter() - start)
        if node._running is not None:
            break
    assert node._running is not None, "no check fell due"
    assert max(callback_s) < 0.5 and node._gate.decision is None, max(callback_s)
    future = node._running[2]
    future.result(timeout=30)
    assert node._gate.decision is None  # taken in the node's thread, at its next message
    for _, kind, topic, msg in events:
        if kind == 0:
            node._on_tracks(msg)
        else:
            node._on_telemetry(topic, msg)
    assert node.diag.values["telemetry_check"] == "fused: aligned" and node._gate.checks == 1
    node.close()
    node.destroy_node()

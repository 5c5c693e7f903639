"""The live telemetry check (core/telemetry_gate.py): frames and samples fed in arrival order, as the drift node does.

Sessions from bladevib_ros.sim.hover.make_session (telemetry stamped 40 ms late), 23 s at 30 fps: the first
decision comes after 12 s of frames, the next 10 s later.
"""
from __future__ import annotations

from dataclasses import replace

import pytest

from bladevib_ros.core.drift import DriftParams
from bladevib_ros.core.telemetry_gate import GateParams, TelemetryGate
from bladevib_ros.sim.hover import Condition, make_session

HOVER = Condition("hover", duration_s=23.0, fps=30.0, jitter_deg=0.3)
FUSED = DriftParams(mode="fused")


@pytest.fixture(scope="module")
def hover():
    return make_session(HOVER)


def _live(session, samples, gate: TelemetryGate):
    """Feed frames and samples in stamp order; (stamp of the frame that brought each decision, decision),
    and (sample, what admit() returned for it: None if dropped) in arrival order."""
    events = sorted([(s.stamp_ns, 0, s) for s in samples] + [(f.stamp_ns, 1, f) for f in session.frames],
                    key=lambda e: (e[0], e[1]))
    decisions, admitted = [], []
    for stamp, kind, item in events:
        if kind == 0:
            admitted.append((item, gate.admit(item)))
        elif (due := gate.add_tracks(item)) is not None:
            d = due.run(session.camera)
            assert gate.decide(due, d)
            decisions.append((stamp, d))
    return decisions, admitted


def _moved(samples, shift_s):
    return [replace(s, stamp_ns=s.stamp_ns + int(round(shift_s * 1e9))) for s in samples]


def test_aligned_telemetry_passes_unchanged_and_is_checked_after_first_check_s(hover):
    gate = TelemetryGate(hover.points, FUSED)
    assert gate.summary()["telemetry_check"].startswith("pending")
    decisions, admitted = _live(hover, hover.telemetry, gate)
    assert [d.used for _, d in decisions] == [True, True]
    t0 = hover.frames[0].stamp_ns
    assert [round((stamp - t0) / 1e9, 1) for stamp, _ in decisions] == [12.0, 22.0]
    # the same objects: what offline fuses
    assert len(admitted) == len(hover.telemetry) and all(a is s for s, a in admitted)
    summary = gate.summary()
    assert summary["telemetry_check"] == "fused: aligned" and float(summary["telemetry_agreement"]) > 0.9
    assert gate.changed is False  # the second check confirmed the first


def test_telemetry_of_another_flight_is_dropped_from_the_first_check_on(hover):
    other = make_session(replace(HOVER, seed=3))
    gate = TelemetryGate(hover.points, FUSED)
    decisions, admitted = _live(hover, other.telemetry, gate)
    first_ns = decisions[0][0]
    assert decisions and not any(d.used for _, d in decisions)
    assert "does not match the camera motion" in decisions[0][1].reason
    assert decisions[0][1].warning.startswith("telemetry not fused: ")
    after = [a for s, a in admitted if s.stamp_ns > first_ns + 1e8]
    before = [a for s, a in admitted if s.stamp_ns < first_ns - 1e8]
    assert after and all(a is None for a in after) and all(a is not None for a in before)
    assert gate.summary()["telemetry_check"].startswith("refused: telemetry does not match")


@pytest.mark.parametrize("shift_s", [-2.0, 2.0])
def test_a_shifted_clock_is_corrected_in_the_samples_admitted(hover, shift_s):
    gate = TelemetryGate(hover.points, FUSED)
    moved = _moved(hover.telemetry, shift_s)
    decisions, admitted = _live(hover, moved, gate)
    (first_ns, d), (second_ns, _) = decisions
    assert d.used and d.reason == "clock offset corrected"
    assert abs(d.offset_s - shift_s - HOVER.latency_s) < 1.0 / HOVER.fps
    between = [(s, a) for s, a in admitted if first_ns < s.stamp_ns < second_ns]
    assert between and all(a.stamp_ns == s.stamp_ns - int(round(d.offset_s * 1e9)) for s, a in between)


def test_a_stream_days_off_the_image_clock_is_refused_not_left_pending(hover):
    gate = TelemetryGate(hover.points, FUSED)
    decisions, admitted = _live(hover, _moved(hover.telemetry, -86400.0), gate)
    assert decisions and decisions[0][1].reason.startswith("no time overlap") and not decisions[0][1].used


def test_a_replay_that_starts_over_restarts_the_check(hover):
    gate = TelemetryGate(hover.points, FUSED, gate=GateParams(first_check_s=5.0))
    _live(hover, hover.telemetry, gate)
    assert gate.decision is not None
    gate.add_tracks(hover.frames[0])
    assert gate.decision is None and gate.summary()["telemetry_check"].startswith("pending")


def test_a_check_that_fell_due_before_a_restart_is_not_taken(hover):
    """A check still running when the replay starts over decided on the old pass: its decision is left alone."""
    gate = TelemetryGate(hover.points, FUSED, gate=GateParams(first_check_s=5.0))
    for s in hover.telemetry:
        gate.admit(s)
    due = next(d for f in hover.frames if (d := gate.add_tracks(f)) is not None)
    decision = due.run(hover.camera)
    gate.add_tracks(hover.frames[0])  # the replay starts over
    assert not gate.decide(due, decision) and gate.decision is None and gate.checks == 0


def test_no_telemetry_leaves_the_check_pending(hover):
    gate = TelemetryGate(hover.points, FUSED)
    decisions, _ = _live(hover, [], gate)
    assert decisions == [] and gate.decision is None


def test_a_drift_mode_without_telemetry_gets_none_from_the_start_as_offline(hover):
    gate = TelemetryGate(hover.points, DriftParams(mode="fixed_point"))
    decisions, admitted = _live(hover, hover.telemetry, gate)
    assert decisions == [] and all(a is None for _, a in admitted)
    assert gate.summary()["telemetry_check"] == "refused: drift mode fixed_point uses no telemetry"

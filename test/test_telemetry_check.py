"""Telemetry checked against the images before it is fused (core/telemetry_check.py, pipeline.compensate).

Sessions from bladevib_ros.sim.hover.make_session: 3-D fixed and blade points seen by a hovering camera
whose telemetry is stamped ``latency_s`` (40 ms) late; the check's geometry is not the generator's.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from bladevib_ros.sim.hover import Condition, make_session
from bladevib_ros.core.drift import DriftParams
from bladevib_ros.core.telemetry_check import CheckParams, OffsetScan, check_telemetry
from bladevib_ros.pipeline import PipelineStats, TrackedSession, compensate

HOVER = Condition("hover", duration_s=12.0, fps=30.0, jitter_deg=0.3)
FUSED = DriftParams(mode="fused")


@pytest.fixture(scope="module")
def hover():
    return make_session(HOVER)


def _moved(samples, shift_s: float):
    return [replace(s, stamp_ns=s.stamp_ns + int(round(shift_s * 1e9))) for s in samples]


def _check(session, samples, params=FUSED, check=CheckParams()):
    return check_telemetry(session.frames, samples, session.points, session.camera, params, check)


def test_aligned_telemetry_is_used_with_an_offset_of_exactly_zero(hover):
    d = _check(hover, hover.telemetry)
    assert d.used and d.reason == "aligned" and d.warning is None
    assert d.offset_s == 0.0 and d.overlap_fraction > 0.95
    assert d.agreement > 0.9 and d.contrast > 10
    assert abs(d.estimated_offset_s - HOVER.latency_s) < 0.5 / HOVER.fps  # the 40 ms the compensator then finds
    assert d.apply(hover.telemetry) is hover.telemetry


@pytest.mark.parametrize("shift_s", [-2.0, 2.0, 3.7, -6.25])
def test_a_shifted_clock_is_found_within_a_frame_and_corrected(hover, shift_s):
    d = _check(hover, _moved(hover.telemetry, shift_s))
    assert d.used and d.reason == "clock offset corrected"
    assert abs(d.offset_s - shift_s - HOVER.latency_s) < 1.0 / HOVER.fps
    assert "clock corrected" in d.warning and "\n" not in d.warning
    back = d.apply(_moved(hover.telemetry, shift_s))
    assert abs((back[0].stamp_ns - hover.telemetry[0].stamp_ns) / 1e9 - (shift_s - d.offset_s)) < 1e-9


def test_the_offset_is_found_through_noise():
    noisy = make_session(replace(HOVER, tracker_noise_px=0.3, att_noise_deg=0.05, seed=4))
    d = _check(noisy, _moved(noisy.telemetry, 2.0))
    assert d.used and abs(d.offset_s - 2.0 - HOVER.latency_s) < 1.0 / HOVER.fps


@pytest.mark.parametrize("seed", [2, 3, 5])
def test_telemetry_of_another_flight_is_refused(hover, seed):
    other = make_session(replace(HOVER, seed=seed))
    d = _check(hover, other.telemetry)
    assert not d.used and d.offset_s == 0.0 and d.overlap_fraction > 0.95
    assert "does not match the camera motion" in d.reason and d.contrast < CheckParams().min_contrast
    assert d.warning.startswith("telemetry not fused: ") and "\n" not in d.warning
    assert d.apply(other.telemetry) == []


@pytest.mark.parametrize("shift_s", [3600.0, -30.0])
def test_telemetry_beside_the_images_is_refused_for_no_overlap(hover, shift_s):
    d = _check(hover, _moved(hover.telemetry, shift_s))
    assert not d.used and d.reason.startswith("no time overlap") and d.agreement is None
    assert d.overlap_fraction == 0.0


def test_telemetry_covering_half_the_images_is_refused(hover):
    half = [s for s in hover.telemetry if s.stamp_ns < 6e9]
    d = _check(hover, half)
    assert not d.used and d.reason.startswith("no time overlap") and 0.4 < d.overlap_fraction < 0.6


def test_what_cannot_be_compared_is_only_checked_for_overlap(hover):
    short = make_session(replace(HOVER, duration_s=3.0))
    d = _check(short, short.telemetry)
    assert d.used and d.reason.startswith("overlap only: record of") and d.agreement is None
    assert not _check(short, _moved(short.telemetry, 100.0)).used
    no_fixed = replace(hover.points, points=hover.points.blade, mm_per_px=1.0)
    frames = [replace(f, x=f.x[:3], y=f.y[:3], scale=f.scale[:3], confidence=f.confidence[:3], valid=f.valid[:3])
              for f in hover.frames]
    d = check_telemetry(frames, hover.telemetry, no_fixed, hover.camera, FUSED)
    assert d.used and d.reason == "overlap only: no fixed point to compare with"


def test_no_telemetry_or_a_mode_without_it_is_no_warning(hover):
    assert _check(hover, []) .warning is None and not _check(hover, []).used
    d = _check(hover, hover.telemetry, DriftParams(mode="fixed_point"))
    assert not d.used and d.warning is None and "uses no telemetry" in d.reason


def test_the_peak_needs_overlap_and_stands_out_by_its_contrast():
    offsets = np.arange(-10, 11) * 0.1
    r = np.full(21, 0.3)
    r[13] = 0.9
    scan = OffsetScan(offsets, r, np.ones(21))
    offset, agreement, contrast = scan.peak(CheckParams(exclusion_s=0.25))
    assert offset == pytest.approx(0.3) and agreement == 0.9 and contrast == pytest.approx(0.91 / 0.19)
    assert OffsetScan(offsets, r, np.full(21, 0.5)).peak(CheckParams()) is None


def _tracked(session, telemetry):
    return TrackedSession(None, session.points, session.camera, None, session.frames, telemetry, PipelineStats())


def test_compensate_fuses_aligned_telemetry_as_without_the_check(hover):
    tracked = _tracked(hover, hover.telemetry)
    checked = compensate(tracked, FUSED)
    plain = compensate(tracked, FUSED, check=None)
    np.testing.assert_array_equal([d.dx_mm for d in checked], [d.dx_mm for d in plain])
    assert tracked.stats.telemetry_check.used and not tracked.stats.notes


def test_compensate_corrects_a_shifted_clock(hover):
    aligned = compensate(_tracked(hover, hover.telemetry), FUSED)
    tracked = _tracked(hover, _moved(hover.telemetry, -2.0))
    shifted = compensate(tracked, FUSED)
    unchecked = compensate(tracked, FUSED, check=None)
    truth = hover.truth_mm[:, 0, 0]

    def rmse(out):
        return float(np.sqrt(np.nanmean((np.array([d.dx_mm[0] for d in out]) - truth) ** 2)))

    assert rmse(shifted) <= 1.1 * rmse(aligned) and rmse(unchecked) > 2 * rmse(aligned)
    assert tracked.stats.notes == [tracked.stats.telemetry_check.warning]


def test_refused_telemetry_leaves_the_images_only_mode(hover):
    other = make_session(replace(HOVER, seed=2)).telemetry
    tracked = _tracked(hover, other)
    fused = compensate(tracked, FUSED)
    images_only = compensate(_tracked(hover, []), FUSED, check=None)
    np.testing.assert_array_equal([d.dx_mm for d in fused], [d.dx_mm for d in images_only])
    assert tracked.stats.notes[0].startswith("telemetry not fused")
    telemetry_mode = compensate(_tracked(hover, other), DriftParams(mode="telemetry"))
    fixed = compensate(_tracked(hover, []), DriftParams(mode="fixed_point"), check=None)
    np.testing.assert_array_equal([d.dx_mm for d in telemetry_mode], [d.dx_mm for d in fixed])

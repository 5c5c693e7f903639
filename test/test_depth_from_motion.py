"""The depth ratio from motion parallax (core.drift.motion_parallax): without ``reference_length_mm``, the
blade's and the fixed points' low-frequency image motion once the swing is de-rotated.

Sessions come from bladevib_ros.sim.hover.make_session (3-D points through a moving pinhole camera, telemetry
with noise, bias and latency), the points' reference length removed as ``bladevib points`` leaves it.
"""
from dataclasses import replace

import numpy as np
import pytest

from bladevib_ros.bench.drift import metrics, replay
from bladevib_ros.core.drift import DriftCompensator, DriftParams
from bladevib_ros.core.drift.motion_parallax import ParallaxRatio
from bladevib_ros.sim.hover import CONDITIONS, make_session

IDEAL, RANGE_DRIFT, _, _ = CONDITIONS


def _without_length(s):
    return replace(s, points=replace(s.points, reference_length_mm=None))


def _run(s, params):
    comp = DriftCompensator(s.points, s.camera, params)
    for tel in s.telemetry:
        comp.add_telemetry(tel)
    out = [comp.update(fr) for fr in s.frames]
    return comp, [o for o in out + comp.flush() if o is not None]


@pytest.fixture(scope="module")
def behind():
    """Fixed points 30 % behind the blade, hover wander ~130 px and 4 % range, no reference length."""
    return _without_length(make_session(replace(RANGE_DRIFT, duration_s=8.0, depth_ratio=1.3)))


def test_the_ratio_is_measured_without_a_reference_length_and_the_error_falls(behind):
    comp, out = _run(behind, DriftParams(mode="fused"))
    assert abs(comp.depth_ratio_measured / 1.3 - 1) < 2e-3, comp.depth_ratio_measured
    measured = metrics(behind, out)
    same_plane = metrics(behind, replay(behind, DriftParams(mode="fused", depth_ratio=1.0)))
    given = metrics(behind, replay(behind, DriftParams(mode="fused", depth_ratio=1.3)))
    # same plane: ~35 mm of drift left (rho 0.18); measured: within a few tenths of a mm of the true ratio given
    assert measured["rmse_mm"] < 0.03 * same_plane["rmse_mm"] and measured["rho"] > 0.98, (measured, same_plane)
    assert measured["rmse_mm"] < given["rmse_mm"] + 0.2, (measured, given)
    # unknown (ratio 1 assumed) until the gate passes, within the first 2 s, known from then on
    unknown = [f.quality["depth_ratio_unknown"] for f in out]
    first = unknown.index(False)
    assert unknown[0] and 0 < first < 120 and not any(unknown[first:])
    assert all(f.quality["parallax_corrected"] for f in out[first + 1:])


def test_a_reference_length_keeps_the_spacing_and_range_measurement(behind):
    s = make_session(replace(RANGE_DRIFT, duration_s=2.0, depth_ratio=1.3))
    comp, _ = _run(s, DriftParams(mode="fused"))
    assert comp.depth.parallax is None and abs(comp.depth_ratio_measured / 1.3 - 1) < 2e-3
    comp, _ = _run(_without_length(s), DriftParams(mode="fused", depth_ratio=1.3))  # a ratio given: not measured
    assert comp.depth.parallax is None and comp.depth_ratio == 1.3


def test_a_hover_that_does_not_move_sideways_gives_no_ratio():
    """No wander: nothing to measure the ratio with, said so, and the output is that of ratio 1, bit for bit."""
    s = _without_length(make_session(replace(IDEAL, duration_s=4.0, depth_ratio=1.3)))
    comp, out = _run(s, DriftParams(mode="fused"))
    assert comp.depth_ratio_measured is None and comp.depth.parallax.n > 200
    assert all(f.quality["depth_ratio_unknown"] for f in out)
    _, same_plane = _run(s, DriftParams(mode="fused", depth_ratio=1.0))
    np.testing.assert_array_equal(np.array([f.dx_mm for f in out]), np.array([f.dx_mm for f in same_plane]))


def test_no_telemetry_no_ratio(behind):
    """fixed_point mode has no de-rotation: a rotation would pass for a translation, so nothing is measured."""
    comp, _ = _run(behind, DriftParams(mode="fixed_point"))
    assert comp.depth.parallax.n == 0 and comp.depth_ratio_measured is None


def _readings(r, n=600, fps=60.0, seed=0):
    """Exact readings of the model (docstring of ParallaxRatio): similarities x and blade points of a hover."""
    rng = np.random.default_rng(seed)
    pp, pivot = np.array([640.0, 360.0]), np.array([260.0, 360.0])
    blade_ref = np.array([[800.0, 200.0], [860.0, 360.0], [920.0, 520.0]])
    t = np.arange(n) / fps
    t_f = 40 * np.sin(2 * np.pi * 0.13 * t) + 30j * np.sin(2 * np.pi * 0.21 * t + 1)
    s_f = 1 + 0.03 * np.sin(2 * np.pi * 0.07 * t)
    theta = 0.004 * np.sin(2 * np.pi * 0.3 * t)
    frames = []
    for k in range(n):
        a_p = (1 + r * (s_f[k] - 1)) * np.exp(1j * theta[k])
        x0 = (blade_ref[:, 0] - pp[0]) + 1j * (blade_ref[:, 1] - pp[1])
        v = 2.0 * np.sin(2 * np.pi * 2.53 * t[k]) + 0.05 * rng.standard_normal(3)  # vibration + tracker noise
        xi = (x0 + v - r * t_f[k]) / a_p  # x_0 = a_P x_i + t_P - v
        a_f = s_f[k] * np.exp(1j * theta[k])
        t_piv = t_f[k] + (a_f - 1) * complex(*(pivot - pp))
        frames.append((np.array([np.log(s_f[k]), theta[k], t_piv.real, t_piv.imag]),
                       np.column_stack([xi.real + pp[0], xi.imag + pp[1]])))
    return pp, pivot, blade_ref, frames


@pytest.mark.parametrize("r", [0.8, 1.3, 2.0])
def test_parallax_ratio_recovers_the_slope_of_exact_readings(r):
    pp, pivot, blade_ref, frames = _readings(r)
    est = ParallaxRatio(pp, pivot, blade_ref)
    for k, (x, blade) in enumerate(frames):
        est.add(int(k * 1e9 / 60), x, blade)
    # within four of its own standard errors (the gate's), and to 0.5 % after 10 s
    assert est.ratio is not None and abs(est.ratio / r - 1) < min(5e-3, 4 * est.rel_error), (est.ratio, est.rel_error)


def test_parallax_ratio_leaves_out_slipped_frames_even_the_first():
    pp, pivot, blade_ref, frames = _readings(1.3)
    est = ParallaxRatio(pp, pivot, blade_ref)
    for k, (x, blade) in enumerate(frames):
        if k < 40 or k % 50 == 0:  # a blade point that slipped onto the tower: 30 px off
            blade = blade + np.array([30.0, -20.0])
        est.add(int(k * 1e9 / 60), x, blade)
    assert abs(est.ratio / 1.3 - 1) < 2e-3 and est.n_used < est.n - 40, (est.ratio, est.n_used)


def test_edge_points_are_read_across_their_edges_only():
    """Along an edge the tracker gives the fixed points' similarity (a ratio of 1): read there, it pulls the
    ratio towards 1; read across the edge (x here), it is the true 1.3."""
    pp, pivot, blade_ref, frames = _readings(1.3)
    _, _, _, same_plane = _readings(1.0)
    normals = np.tile([1.0, 0.0], (len(blade_ref), 1))
    across, both = ParallaxRatio(pp, pivot, blade_ref), ParallaxRatio(pp, pivot, blade_ref)
    for k, ((x, blade), (_, blade_1)) in enumerate(zip(frames, same_plane)):
        edge = np.column_stack([blade[:, 0], blade_1[:, 1]])
        across.add(int(k * 1e9 / 60), x, edge, normals)
        both.add(int(k * 1e9 / 60), x, edge)
    assert abs(across.ratio / 1.3 - 1) < 2e-3, across.ratio
    assert both.ratio is None or abs(both.ratio / 1.3 - 1) > 0.03, both.ratio


def _causal(s, comp):
    """One causal pass of ``comp``, the telemetry fed up to each frame's horizon (as compensate_record feeds it)."""
    out, k = [], 0
    for fr in s.frames:
        while k < len(s.telemetry) and s.telemetry[k].stamp_ns <= comp.horizon_ns(fr.stamp_ns):
            comp.add_telemetry(s.telemetry[k])
            k += 1
        out.append(comp.update(fr))
    return comp, [o for o in out + comp.flush() if o is not None]


def test_offline_the_measured_ratio_is_applied_from_the_first_frame(behind):
    """compensate_record: the causal pass's final ratio from frame 0, so the seconds before the gate passed lose
    the (r - 1) x drift error they had at ratio 1; the later frames stay as good."""
    from bladevib_ros.core.drift.record import compensate_record

    params = DriftParams(mode="fused", smoothing_lag_frames=0)
    comp, causal = _causal(behind, DriftCompensator(behind.points, behind.camera, params))
    offline = compensate_record(behind.points, behind.camera, params, behind.frames, behind.telemetry)
    assert [f.stamp_ns for f in offline] == [f.stamp_ns for f in causal]
    assert not any(f.quality["depth_ratio_unknown"] for f in offline)
    first = [f.quality["depth_ratio_unknown"] for f in causal].index(False)
    truth = behind.truth_mm[:, :, 0]

    def rmse(out, rows):
        return float(np.sqrt(np.nanmean((np.array([f.dx_mm for f in out])[rows] - truth[rows]) ** 2)))

    early, late = slice(1, first), slice(first + 60, None)
    assert rmse(offline, early) < 0.1 * rmse(causal, early), (rmse(offline, early), rmse(causal, early))
    assert rmse(offline, late) < rmse(causal, late) + 0.05, (rmse(offline, late), rmse(causal, late))
    pinned = DriftCompensator(behind.points, behind.camera, params, parallax_ratio=comp.depth_ratio_measured)
    assert pinned.depth_ratio == 1.0  # before the first frame: nothing known yet
    _, again = _causal(behind, pinned)
    np.testing.assert_array_equal(np.array([f.dx_mm for f in again]), np.array([f.dx_mm for f in offline]))


def test_offline_with_a_reference_length_is_the_causal_pass():
    """No motion parallax to wait for (the ratio from L and the range): one pass, bit for bit the causal one."""
    from bladevib_ros.core.drift.record import compensate_record

    s = make_session(replace(RANGE_DRIFT, duration_s=2.0, depth_ratio=1.3))
    params = DriftParams(mode="fused")
    _, causal = _causal(s, DriftCompensator(s.points, s.camera, params))
    offline = compensate_record(s.points, s.camera, params, s.frames, s.telemetry)
    np.testing.assert_array_equal(np.array([f.dx_mm for f in offline]), np.array([f.dx_mm for f in causal]))

"""Drift compensation (core.drift) against known truth, without rendering.

Sessions come from bladevib_ros.sim.hover.make_session: 3-D blade and fixed
points projected through a pinhole camera moving with a known 6-DoF hover drift
(camera pose built with scipy's Rotation, independently of core.drift), tracker
noise, telemetry with noise, bias and latency.
"""
from dataclasses import replace

import numpy as np
import pytest
from scipy import signal

from bladevib_ros.bench.drift import feed, max_step_mm, metrics, replay
from bladevib_ros.sim.hover import CONDITIONS, make_session
from bladevib_ros.core.filters import design_highpass
from bladevib_ros.core.drift import (DriftCompensator, DriftError, DriftParams, GatedMean, TelemetryBuffer, _Step,
                                     across_edges, rts_smoothed)
from bladevib_ros.core.types import PointsConfig, PointSpec, TelemetrySample, TrackFrame

IDEAL, RANGE_DRIFT, JITTER, LOST = CONDITIONS
# One frame in, one out: the estimator's own tests (the product smooths over 3 later frames, its own test).
CAUSAL = DriftParams(smoothing_lag_frames=0)
NO_TELEMETRY_NOISE = dict(att_noise_deg=0.0, att_bias_deg=0.0, pos_noise_m=0.0, pos_walk_m_per_sqrt_s=0.0,
                          range_noise_m=0.0, latency_s=0.0)


@pytest.fixture(scope="module")
def drift_session():
    return make_session(replace(RANGE_DRIFT, duration_s=12.0))


def test_session_has_the_study_drift(drift_session):
    """~130 px image drift and ~4 % scale change (what the targets are stated for)."""
    res = replay(drift_session, DriftParams(mode="fused"))
    drift = np.hypot([r.drift_x_px for r in res], [r.drift_y_px for r in res])
    assert 100 < np.nanmax(drift) < 200
    s = np.array([r.mm_per_px for r in res])
    assert 0.03 < (s.max() - s.min()) / s.mean() < 0.1


@pytest.mark.parametrize("mode", ["fixed_point", "fused"])
def test_ideal_hover_meets_the_targets(mode):
    s = make_session(replace(IDEAL, duration_s=8.0))
    m = metrics(s, replay(s, DriftParams(mode=mode)))
    assert m["rmse_mm"] <= 0.15 and m["rho"] >= 0.998 and m["r2"] >= 0.995


def test_fused_under_range_and_attitude_drift_meets_the_targets(drift_session):
    fused = metrics(drift_session, replay(drift_session, DriftParams(mode="fused")))
    assert fused["rmse_mm"] <= 0.15 and fused["rho"] >= 0.998 and fused["r2"] >= 0.995
    # a similarity cannot represent the keystone of pan/tilt: fixed points alone are worse here
    fixed = metrics(drift_session, replay(drift_session, DriftParams(mode="fixed_point")))
    assert fixed["rmse_mm"] > 3 * fused["rmse_mm"]


def test_hard_mounted_jitter_fused_holds_where_highpass_fails():
    s = make_session(replace(JITTER, duration_s=12.0))
    fused = metrics(s, replay(s, DriftParams(mode="fused")))
    hp = metrics(s, replay(s, DriftParams(mode="highpass")))
    assert fused["rho"] >= 0.99
    assert hp["rho"] < 0.9


def test_fixed_points_lost_for_5_s_are_bridged_without_a_step():
    s = make_session(replace(LOST, duration_s=16.0))
    res = replay(s, DriftParams(mode="fused"))
    t = np.array([r.stamp_ns for r in res]) / 1e9
    assert all(r.valid.all() for r in res)
    gap = (t >= 8.0) & (t < 13.0)
    assert all(r.quality["fixed_points_lost"] for r, g in zip(res, gap) if g)
    assert any(r.quality.get("bridging") for r in res) and any(r.quality.get("recovering") for r in res)
    err = np.array([r.dx_mm for r in res]).mean(axis=1) - s.truth_mm[:, :, 0].mean(axis=1)
    # no step: the change of the mean error across loss and recovery (0.1 s either side) is no
    # larger than such changes anywhere inside the bridged stretch (telemetry noise)
    def jump(t0):
        return abs(err[(t >= t0) & (t < t0 + 0.1)].mean() - err[(t >= t0 - 0.1) & (t < t0)].mean())
    typical = np.array([jump(t0) for t0 in np.arange(8.5, 12.6, 0.1)])
    for t0 in (8.0, 13.0):
        assert jump(t0) <= max(3 * np.sqrt(np.mean(typical ** 2)), 0.2)
    assert np.sqrt(np.mean(err[gap] ** 2)) < 3.0  # telemetry alone: position walk of 2 mm/sqrt(s)
    # frame to frame the bridge adds the telemetry's noise only, smoothed: 1.57 mm before position and
    # range were fitted like the attitude (0.94 now; 0.31 on the fixed points)
    assert max_step_mm(res, s) < 1.2
    assert np.sqrt(np.mean(err[t >= 15.0] ** 2)) < 0.3  # back on the fixed points
    # fixed points alone have nothing to offer in the gap
    fixed = replay(s, DriftParams(mode="fixed_point"))
    late = gap & (t >= 8.3)  # a gap shorter than recovery_gap_s (a dropped frame) is extrapolated
    assert not any(r.valid.any() for r, g in zip(fixed, late) if g)
    assert all(r.quality.get("no_drift_source") for r, g in zip(fixed, late) if g)


def test_a_fixed_point_dropped_for_a_frame_costs_nothing():
    """One of two fixed points missing for one frame leaves scale and rotation unmeasured: their filters
    carry them (trend included) instead of the telemetry's prediction, whose noise (and a follow() that
    zeroed the filter's trend) had put its error on that frame and the ones after (here 0.34 mm, now
    0.13 mm: the translation from one point)."""
    s = make_session(replace(RANGE_DRIFT, duration_s=3.0))
    base = replay(s, DriftParams(mode="fused"))
    k = 20  # early, as in the ideal scene's frame 16, where the telemetry offset is still young
    fr = s.frames[k]
    s.frames[k] = replace(fr, valid=np.where(np.arange(len(fr.x)) == 4, False, fr.valid))  # F2
    res = replay(s, DriftParams(mode="fused"))
    assert res[k].quality["fixed_points_partial"]
    diff = np.array([np.abs(a.dx_mm - b.dx_mm).max() for a, b in zip(res, base)])
    assert diff[k:].max() < 0.2


def test_telemetry_alone_is_exact_with_perfect_telemetry():
    """Checks the body -> gimbal -> mount -> optical chain and the translation over range."""
    s = make_session(replace(RANGE_DRIFT, duration_s=8.0, **NO_TELEMETRY_NOISE))
    m = metrics(s, replay(s, DriftParams(mode="telemetry", estimate_latency=False)))
    assert m["rmse_mm"] < 0.15 and m["rho"] > 0.998


def test_a_wrong_mounting_rotation_shows():
    s = make_session(replace(RANGE_DRIFT, duration_s=6.0, **NO_TELEMETRY_NOISE))
    m = metrics(s, replay(s, DriftParams(mode="telemetry", estimate_latency=False, mount_rpy_deg=(0.0, 0.0, 90.0))))
    assert m["rmse_mm"] > 2.0


@pytest.mark.parametrize("latency_s", [0.0, 0.04, 0.12])
def test_residual_latency_is_estimated(latency_s):
    s = make_session(replace(JITTER, duration_s=10.0, latency_s=latency_s))
    comp = DriftCompensator(s.points, s.camera, DriftParams())
    for sample in s.telemetry:
        comp.add_telemetry(sample)
    for fr in s.frames:
        comp.update(fr)
    assert comp.latency_s == pytest.approx(latency_s, abs=0.01)
    assert comp.latency_corr > 0.9


def test_edge_points_are_measured_across_their_edges():
    """An edge point's along-edge coordinate is the tracker's prediction from the fixed points' image similarity,
    off by a share of the drift (parallax, keystone): here 5 % of it, on an edge leaning 6 deg. With the edge
    normals (TrackFrame.edge_normal) the output keeps only what is measured, n.d, read along x, and holds the
    truth; without them the error reaches x by sin(6 deg)."""
    s = make_session(replace(RANGE_DRIFT, duration_s=8.0))
    lean = np.radians(6.0)
    normal, tangent = np.array([np.cos(lean), -np.sin(lean)]), np.array([np.sin(lean), np.cos(lean)])
    fixed = [i for i, p in enumerate(s.points.points) if p.is_fixed]
    blade = [i for i, p in enumerate(s.points.points) if not p.is_fixed]
    first = np.column_stack([s.frames[0].x, s.frames[0].y])
    normals = np.full((len(s.points.points), 2), np.nan)
    normals[blade] = normal
    frames = []
    for fr in s.frames:
        drift = (np.column_stack([fr.x, fr.y]) - first)[fixed].mean(axis=0)
        along = 0.05 * float(tangent @ drift)
        x, y = fr.x.copy(), fr.y.copy()
        x[blade] += along * tangent[0]
        y[blade] += along * tangent[1]
        frames.append(replace(fr, x=x, y=y, edge_normal=normals))
    # the synthetic blade moves in x and y: what an edge point can see of it is the motion across the edge, as x
    seen = replace(s, truth_mm=(s.truth_mm @ normal / normal[0])[..., None] * np.array([1.0, 0.0]))
    same_plane = DriftParams(depth_ratio=1.0)  # the session's: a measured ratio's 0.01 % would blur the comparison
    truth_tracks = metrics(s, replay(s, same_plane))
    across = metrics(seen, replay(replace(s, frames=frames), same_plane))
    plain = metrics(s, replay(replace(s, frames=[replace(f, edge_normal=None) for f in frames]), same_plane))
    assert across["rmse_mm"] < 1.2 * truth_tracks["rmse_mm"] and across["rho"] > 0.998
    assert plain["rmse_mm"] > 3 * across["rmse_mm"], (plain, across)


@pytest.mark.parametrize("lean_deg", [3.0, 6.0, -8.0])
def test_an_edge_point_reads_the_motion_along_its_axis_at_full_gain(lean_deg):
    """A blade moving along x (its measure axis) by d past an edge leaning from y: the edge point's x is d, not
    d cos² lean (the edge normal's own direction), and a 2-D point keeps both components; an edge nearer x reads y."""
    lean = np.radians(lean_deg)
    normal = np.array([[np.cos(lean), -np.sin(lean)], [np.nan, np.nan], [np.sin(lean), np.cos(lean)]])
    d = np.array([[0.8, 0.0], [0.8, -0.3], [0.0, -0.5]])
    out = across_edges(d, normal)
    np.testing.assert_allclose(out, [[0.8, 0.0], [0.8, -0.3], [0.0, -0.5]], atol=1e-12)


@pytest.mark.parametrize("normal", [np.zeros((5, 2)), np.full((5, 2), np.inf), np.ones((4, 2)),
                                    np.array([[1.0, np.nan]] * 5)], ids=["zero", "inf", "shape", "half-nan"])
def test_broken_edge_normals_are_refused_before_anything_changes(normal):
    """Not a unit vector (or NaN for a 2-D point), or not one per point: a DriftError, and the compensator's
    state is as before it (the next good frame gives what it gives without the bad one)."""
    s = make_session(replace(IDEAL, duration_s=1.0))
    clean, faulty = DriftCompensator(s.points, s.camera, CAUSAL), DriftCompensator(s.points, s.camera, CAUSAL)
    assert len(s.points.points) == 5
    for k, fr in enumerate(s.frames[:20]):
        if k == 10:
            with pytest.raises(DriftError, match="edge normal"):
                faulty.update(replace(s.frames[30], edge_normal=normal))
        a, b = clean.update(fr), faulty.update(fr)
        np.testing.assert_array_equal(a.dx_mm, b.dx_mm)
        np.testing.assert_array_equal(a.dy_mm, b.dy_mm)


def test_parallax_correction_with_the_depth_ratio():
    """Fixed points 30 % behind the blade: the fixed points' own motion, carried to the blade's depth,
    corrects the depth difference (the de-rotation residual of noisy attitude is scaled with it)."""
    s = make_session(replace(RANGE_DRIFT, duration_s=8.0, depth_ratio=1.3))
    naive = metrics(s, replay(s, DriftParams(mode="fused", depth_ratio=1.0)))
    corrected = metrics(s, replay(s, DriftParams(mode="fused", depth_ratio=1.3)))
    assert corrected["rmse_mm"] < 0.1 * naive["rmse_mm"]
    exact = make_session(replace(RANGE_DRIFT, duration_s=8.0, depth_ratio=1.3, **NO_TELEMETRY_NOISE))
    # the bench builds its planes along the first camera's rays: they face the reference frame
    m = metrics(exact, replay(exact, DriftParams(mode="fused", depth_ratio=1.3, estimate_latency=False,
                                                 plane_normal="reference")))
    assert m["rmse_mm"] < 0.25 and m["rho"] > 0.995


def test_depth_ratio_is_measured_from_the_fixed_points_spacing_and_the_range():
    """depth_ratio 0 (the default): Z_F = f L / ||F1 - F2|| over the blade's range, each range moved back to the
    reference frame by the fixed points' scale, averaged. Fixed points 30 % behind the blade, 4 % range drift,
    a 2 mm rangefinder: the ratio to 0.1 %, and the displacement better than with the true ratio given (0.20 vs
    0.51 mm: the bench's planes face the first camera, whose depths are what is measured; the hover's mean view
    that a given ratio is taken along is 0.3 deg off them)."""
    s = make_session(replace(RANGE_DRIFT, duration_s=8.0, depth_ratio=1.3))
    given = metrics(s, replay(s, DriftParams(mode="fused", depth_ratio=1.3)))
    out = replay(s, DriftParams(mode="fused"))
    measured = metrics(s, out)
    assert measured["rmse_mm"] < given["rmse_mm"] and measured["rho"] > 0.995
    # unknown only until the first range sample, 40 ms late, has arrived
    assert [f.quality["depth_ratio_unknown"] for f in out[:4]] == [True, True, True, False]
    assert not any(f.quality["depth_ratio_unknown"] for f in out[3:])
    comp = DriftCompensator(s.points, s.camera, DriftParams(mode="fused"))
    for tel in s.telemetry:
        comp.add_telemetry(tel)
    for fr in s.frames[:120]:
        comp.update(fr)
    assert abs(comp.depth_ratio_measured / 1.3 - 1) < 1e-3


def test_a_rangefinder_along_the_body_is_carried_to_the_optical_axis():
    """A camera pitched 10 deg down in the body and the rangefinder along the body's forward axis (a
    DISTANCE_SENSOR of orientation NONE): the readings are 1 / cos 10 deg, 1.5 %, longer than the blade's depth
    along the optical axis. Carried to the axis (range_beam body) the measured depth ratio is right to 0.1 %;
    taken as they are (camera, for a rangefinder in the gimbal) it is 1.5 % short and the displacement worse.
    The bench's planes face the first camera: plane_normal reference is their true normal here (a leaning beam
    reads its error, sin 10 deg of it: the hover's mean view 0.3 deg off them puts the ratio 0.15 % off)."""
    s = make_session(replace(RANGE_DRIFT, duration_s=8.0, depth_ratio=1.3, mount_pitch_deg=10.0))
    ratio, rmse = {}, {}
    for beam in ("body", "camera"):
        comp = DriftCompensator(s.points, s.camera, DriftParams(mode="fused", mount_rpy_deg=(0.0, 10.0, 0.0),
                                                                range_beam=beam, plane_normal="reference"))
        rmse[beam] = metrics(s, feed(s, comp))["rmse_mm"]
        ratio[beam] = comp.depth_ratio_measured
    assert abs(ratio["body"] / 1.3 - 1) < 1e-3
    assert abs(ratio["camera"] / (1.3 * np.cos(np.radians(10.0))) - 1) < 3e-3  # the hover's +-1 deg pitch on top
    assert rmse["body"] < 0.2 * rmse["camera"]


def test_the_fixed_lag_smoother_gives_the_batch_least_squares_state():
    """rts_smoothed against the dense solution of the same constant-velocity model: the first state that
    minimises its prior's, every transition's and every measurement's weighted squares."""
    rng = np.random.default_rng(3)
    q, r, dt, n = 0.3, 0.01, 1 / 60, 7
    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
    H = np.array([[1.0, 0.0]])
    z = np.cumsum(rng.normal(0, 0.05, n)) + rng.normal(0, 0.1, n)
    m0, P0 = np.array([0.2, -0.5]), np.diag([0.04, 1.0])
    x, P, steps = m0, P0, []
    for i in range(n):
        prior = None
        if i:
            x, P = F @ x, F @ P @ F.T + Q
            prior = (tuple(x), tuple(P.ravel()))
        K = P @ H.T / (H @ P @ H.T + r)
        x, P = x + (K * (z[i] - H @ x)).ravel(), (np.eye(2) - K @ H) @ P
        steps.append(_Step(prior, dt, (tuple(x), tuple(P.ravel())), True))
    # batch: states stacked [x_0 .. x_{n-1}], normal equations of the weighted least squares
    A, b = np.zeros((2 * n, 2 * n)), np.zeros(2 * n)
    A[:2, :2] += np.linalg.inv(P0)
    b[:2] += np.linalg.inv(P0) @ m0
    Qi = np.linalg.inv(Q)
    for i in range(n):
        A[2 * i, 2 * i] += 1 / r
        b[2 * i] += z[i] / r
        if i + 1 < n:
            J = np.zeros((2, 2 * n))
            J[:, 2 * i:2 * i + 2], J[:, 2 * i + 2:2 * i + 4] = -F, np.eye(2)
            A += J.T @ Qi @ J
    batch = np.linalg.solve(A, b)
    assert rts_smoothed(steps) == pytest.approx(batch[0], abs=1e-9)
    # a break (a state taken from elsewhere) ends the chain: only the steps before it count
    cut = steps[:3] + [replace(steps[3], prior=None)] + steps[4:]
    assert rts_smoothed(cut) == pytest.approx(rts_smoothed(steps[:3]), abs=1e-12)
    assert rts_smoothed([replace(steps[0], modelled=False)] + steps[1:]) == steps[0].post[0][0]


def test_a_smoothing_lag_lowers_the_error_and_loses_no_frame():
    """smoothing_lag_frames 3 on the synthetic sessions: scale and rotation smoothed over the 3 later frames
    too (50 ms at 60 fps). Every frame comes out once, in order, 3 updates late, the last 3 from flush(); the
    RMSE goes down (the fixed points' noise, times the lever arm to the blade, was the largest error left)."""
    for c, most in ((IDEAL, 0.8), (JITTER, 0.9)):
        s = make_session(replace(c, duration_s=8.0))
        causal = metrics(s, replay(s, replace(CAUSAL, mode="fused")))["rmse_mm"]
        comp = DriftCompensator(s.points, s.camera, DriftParams(mode="fused", smoothing_lag_frames=3))
        tel, j, out = s.telemetry, 0, []
        for i, fr in enumerate(s.frames):
            while j < len(tel) and tel[j].stamp_ns <= fr.stamp_ns + 100_000_000:
                comp.add_telemetry(tel[j])
                j += 1
            got = comp.update(fr)
            assert (got is None) == (i < 3)
            if got is not None:
                out.append(got)
        rest = comp.flush()
        assert len(rest) == 3 and comp.flush() == []
        out += rest
        assert [f.stamp_ns for f in out] == [f.stamp_ns for f in s.frames]
        assert np.all(np.array([f.dx_mm for f in out[:1]]) == 0.0)  # the reference frame is not moved
        assert metrics(s, out)["rmse_mm"] < most * causal
    with pytest.raises(DriftError, match="smoothing_lag_frames must be a whole number"):
        DriftParams(smoothing_lag_frames=-1)


def test_a_bad_frame_while_frames_are_held_back_loses_none_of_them():
    """With smoothing_lag_frames a frame whose stamp goes backwards, or whose point count is wrong, is refused
    (DriftError) before anything is held for it: the frames already held still come out, in order, and the
    stream goes on."""
    s = make_session(replace(IDEAL, duration_s=2.0))
    comp = DriftCompensator(s.points, s.camera, DriftParams(mode="fused", smoothing_lag_frames=3))
    for tel in s.telemetry:
        comp.add_telemetry(tel)
    out = [comp.update(fr) for fr in s.frames[:10]]
    with pytest.raises(DriftError, match="track stamps go backwards"):
        comp.update(replace(s.frames[10], stamp_ns=s.frames[5].stamp_ns))
    bad = s.frames[10]
    with pytest.raises(DriftError, match="points"):
        comp.update(replace(bad, x=bad.x[:-1], y=bad.y[:-1]))
    out += [comp.update(fr) for fr in s.frames[10:]] + comp.flush()
    assert [f.stamp_ns for f in out if f is not None] == [f.stamp_ns for f in s.frames]


def test_without_a_range_the_depth_ratio_is_not_measured_and_says_so():
    """No rangefinder and no blade_range_m: the same plane (1) is assumed and every frame is flagged;
    blade_range_m then gives Z_P."""
    s = make_session(replace(RANGE_DRIFT, duration_s=3.0, depth_ratio=1.3))
    no_range = replace(s, telemetry=[t for t in s.telemetry if t.range_m is None])
    comp = DriftCompensator(s.points, s.camera, replace(CAUSAL, mode="fused"))
    for tel in no_range.telemetry:
        comp.add_telemetry(tel)
    flags = [comp.update(fr).quality["depth_ratio_unknown"] for fr in s.frames[:30]]
    assert all(flags) and comp.depth_ratio == 1.0
    comp = DriftCompensator(s.points, s.camera, replace(CAUSAL, mode="fused", blade_range_m=2.5))
    comp.update(s.frames[0])
    assert abs(comp.depth_ratio / 1.3 - 1) < 2e-3


def test_a_non_finite_range_is_refused_and_leaves_the_measured_depth_ratio_alone():
    """A NaN or infinite range sample is a DriftError (the node counts it, bad_telemetry) and enters neither the
    telemetry nor the running mean of the blade's depth: every output is as without it."""
    s = make_session(replace(RANGE_DRIFT, duration_s=2.0, depth_ratio=1.3))
    clean, faulty = DriftCompensator(s.points, s.camera, CAUSAL), DriftCompensator(s.points, s.camera, CAUSAL)
    for tel in s.telemetry:
        clean.add_telemetry(tel)
        faulty.add_telemetry(tel)
        if tel.range_m is not None and tel.stamp_ns > s.frames[30].stamp_ns:
            for bad in (float("nan"), float("inf")):
                with pytest.raises(DriftError, match="range_m is not finite"):
                    faulty.add_telemetry(replace(tel, stamp_ns=tel.stamp_ns + 1, range_m=bad))
    for fr in s.frames:
        a, b = clean.update(fr), faulty.update(fr)
        np.testing.assert_array_equal(a.dx_mm, b.dx_mm)
    assert faulty.depth_ratio_measured == clean.depth_ratio_measured and abs(clean.depth_ratio_measured / 1.3 - 1) < 2e-3



def test_wrong_ranges_are_left_out_of_the_measured_depth_ratio():
    """A finite but wrong range (a rangefinder's 0, a beam on the tower 30 % behind the blade) in one reading of
    ten, the very first among them, and the beam on the tower from 3 to 4.5 s: the ratio is still measured to
    0.1 % (3.8 % off without the gate on arrival, 5.3 % without the one on the mean), the displacement is as
    good as with clean ranges, and the frames with a reading dropped or left out are flagged range_outlier."""
    s = make_session(replace(RANGE_DRIFT, duration_s=8.0, depth_ratio=1.3))
    telemetry, t0 = list(s.telemetry), s.frames[0].stamp_ns
    wrong = [k for k, tel in enumerate(telemetry) if tel.range_m is not None][::10]
    for j, k in enumerate(wrong):
        telemetry[k] = replace(telemetry[k], range_m=0.0 if j % 2 else 1.3 * telemetry[k].range_m)
    on_tower = [k for k, tel in enumerate(telemetry) if tel.range_m is not None and 3e9 <= tel.stamp_ns - t0 < 4.5e9]
    for k in on_tower:
        telemetry[k] = replace(telemetry[k], range_m=1.3 * s.telemetry[k].range_m)
    faulty = replace(s, telemetry=telemetry)
    out_c, out_f = replay(s, DriftParams()), replay(faulty, DriftParams())
    m_c, m_f = metrics(s, out_c), metrics(s, out_f)
    assert m_f["rmse_mm"] < 1.05 * m_c["rmse_mm"], (m_c, m_f)
    assert not any(f.quality["range_outlier"] for f in out_c)
    flagged = [f.quality["range_outlier"] for f in out_f]
    assert all(flagged[200:260])  # 3.33-4.33 s: the beam on the tower
    spikes_apart = sum(not 2.9e9 <= telemetry[k].stamp_ns - t0 < 5.1e9 for k in wrong)  # from the frames 174-306
    assert spikes_apart - 1 <= sum(flagged[:174] + flagged[306:]) <= spikes_apart + 10
    comp = DriftCompensator(s.points, s.camera)
    for tel in telemetry:
        comp.add_telemetry(tel)
    for fr in s.frames:
        comp.update(fr)
    # the first reading has nothing to be judged against: it is left out of the depth ratio's mean only
    assert len(wrong) - 1 <= comp.telemetry.range_outliers <= len(wrong) + 6
    assert abs(comp.depth_ratio_measured / 1.3 - 1) < 1e-3


def test_gated_mean_leaves_out_far_readings_even_the_first():
    """GatedMean: the mean of the readings within 5 sigma (MAD) or 1 % of their median; a wrong first
    reading is in the mean only until the right ones outnumber it."""
    rng = np.random.default_rng(3)
    g = GatedMean()
    assert g.mean is None and g.add(0.0)  # alone, it is its own median
    kept = [g.add(z) for z in 10.0 + 0.03 * rng.standard_normal(999)]
    assert g.n == 1000 and g.n_used == 999 and sum(kept) >= 995
    assert abs(g.mean - 10.0) < 3 * 0.03 / np.sqrt(999)
    assert not g.add(13.0) and not g.add(0.0) and g.add(10.01)


def _facing_hover_session(yaw0_deg: float = 0.5, duration_s: float = 8.0, fps: float = 60.0):
    """Tower (3.25 m) and blade (2.5 m) planes facing the hover's mean view (east), the camera
    yawing +-yaw0 about it (cos: the first frame at +yaw0, mean 0) while it drifts 0.2 m sideways
    and 0.1 m in range; the blade still, telemetry exact. Returns points, camera, frames, telemetry."""
    from scipy.spatial.transform import Rotation

    from bladevib_ros.sim.hover import OPTICAL_IN_BODY, _Cam

    f, cx, cy = 1400.0, 639.5, 359.5
    K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
    t = np.arange(int(duration_s * fps)) / fps

    def body(tt):
        yaw = yaw0_deg * np.cos(2 * np.pi * np.asarray(tt, float) / (duration_s / 2))
        return Rotation.from_euler("z", yaw[..., None], degrees=True)

    def position(tt):  # ENU, looking east (+x): sideways = y, range = x
        tt = np.atleast_1d(tt)
        return np.column_stack([0.1 * np.sin(2 * np.pi * tt / duration_s), 0.2 * np.sin(2 * np.pi * tt / 5.0), 10.0 + 0 * tt])

    def world(u, v, depth):  # seen at (u, v) from the mean pose (yaw 0) at the origin's hover point
        ray = OPTICAL_IN_BODY @ (np.linalg.inv(K) @ [u, v, 1.0])
        return np.array([0.0, 0.0, 10.0]) + ray * depth / ray[0]

    X = np.array([world(u, v, 2.5) for u, v in ((800, 200), (860, 360), (920, 520))]
                 + [world(260, v, 3.25) for v in (250, 470)])
    specs = [PointSpec(f"P{i + 1}", "blade", 0, 0, 32, 32) for i in range(3)] + [PointSpec(f"F{i + 1}", "fixed", 0, 0, 48, 48) for i in range(2)]
    frames = []
    R_cam = body(t).as_matrix() @ OPTICAL_IN_BODY
    for i, ti in enumerate(t):
        Xc = (X - position(ti)) @ R_cam[i]
        uv = (Xc @ K.T)[:, :2] / Xc[:, 2:3]
        frames.append(TrackFrame(int(round(ti * 1e9)), uv[:, 0], uv[:, 1], np.ones(5), np.ones(5), np.ones(5, bool)))
    u0 = frames[0]
    specs = [replace(s, x=float(x), y=float(y)) for s, x, y in zip(specs, u0.x, u0.y)]
    ref_mm = 1000 * float(np.linalg.norm(X[3] - X[4]))
    points = PointsConfig(tuple(specs), "x", ref_mm)
    tel = []
    for ti in np.arange(-0.5, duration_s + 0.5, 0.02):
        tel.append(TelemetrySample(int(round(ti * 1e9)), orientation=tuple(body(ti).as_quat())))
    for ti in np.arange(-0.5, duration_s + 0.5, 1 / 30):
        tel.append(TelemetrySample(int(round(ti * 1e9)), position_m=tuple(position(ti)[0])))
    for ti in np.arange(-0.5, duration_s + 0.5, 0.05):
        axis = body(ti).as_matrix()[:, 0]  # rangefinder along body x, to the blade plane x = 2.5
        tel.append(TelemetrySample(int(round(ti * 1e9)), range_m=float((2.5 - position(ti)[0, 0]) / axis[0])))
    tel.sort(key=lambda s: s.stamp_ns)
    return points, _Cam(np.hstack([K, np.zeros((3, 1))])), frames, tel


def test_depth_ratio_is_along_the_hover_view_not_the_first_frame():
    """The first frame is one sample of the hover's yaw wander: a reference camera yawed 0.5 deg off
    planes that face the mean view sees the tower 2.2 % of a metre (0.36 * 0.5 deg) nearer than its
    perpendicular distance says, relative to the blade: with depth_ratio taken along the first frame's
    axis the sideways drift leaves that much of its parallax; along the hover's mean view it does not."""
    points, camera, frames, tel = _facing_hover_session()

    def rms_px(normal):
        ratio, normal = (0.0, "hover") if normal == "measured" else (1.3, normal)
        comp = DriftCompensator(points, camera, replace(CAUSAL, mode="fused", depth_ratio=ratio, estimate_latency=False,
                                                               plane_normal=normal))
        k, err = 0, []
        for fr in frames:
            while k < len(tel) and tel[k].stamp_ns <= comp.horizon_ns(fr.stamp_ns):
                comp.add_telemetry(tel[k])
                k += 1
            out = comp.update(fr)
            err.append(np.column_stack([out.dx_mm, out.dy_mm]) / (out.mm_per_px or 1.0))
        return float(np.sqrt(np.mean(np.square(err[len(err) // 2:]))))  # once the mean view has been seen

    assert rms_px("reference") > 0.05
    assert rms_px("hover") < 0.3 * rms_px("reference")
    assert rms_px("measured") < 0.3 * rms_px("reference")  # the reference camera's own depths: no normal needed


def test_one_fixed_point_is_eq1():
    """Pure image translation: one fixed point removes it exactly (the study's Eq. 1)."""
    c = replace(IDEAL, duration_s=6.0, drift_m=0.2)
    s = make_session(c)
    keep = [0, 1, 2, 3]  # P1..P3 and F1
    pts = PointsConfig(tuple(s.points.points[i] for i in keep), "x", mm_per_px=1000 * c.range_m / c.f_px)
    frames = [TrackFrame(f.stamp_ns, f.x[keep], f.y[keep], f.scale[keep], f.confidence[keep], f.valid[keep]) for f in s.frames]
    s1 = replace(s, points=pts, frames=frames)
    m = metrics(s1, replay(s1, DriftParams(mode="fixed_point")))
    assert m["rmse_mm"] < 0.15 and m["rho"] > 0.998


def test_highpass_is_the_causal_filter_of_the_raw_displacement():
    """No drift: highpass mode = S * causal HP(P_i - P_0), so its only error is the filter's phase."""
    s = make_session(replace(IDEAL, duration_s=10.0))
    res = replay(s, DriftParams(mode="highpass", frame_rate_hz=60.0))
    est = np.array([r.dx_mm for r in res])
    expected = signal.sosfilt(design_highpass(60.0), s.truth_mm[:, :, 0], axis=0)
    assert np.sqrt(np.mean((est - expected) ** 2)) < 0.1
    assert metrics(s, res)["rmse_mm"] > 1.0  # ... and that phase is large against the truth


def test_quality_flags_and_drift_outputs(drift_session):
    res = replay(drift_session, DriftParams(mode="fused"))
    r = res[-1]
    assert r.ids == ["P1", "P2", "P3"]
    assert r.quality["fixed_points_ok"] and r.quality["telemetry_ok"] and not r.quality["fixed_points_lost"]
    assert np.isfinite([r.mm_per_px, r.drift_x_px, r.drift_y_px]).all()
    assert abs(r.mm_per_px / (1000 * 2.5 / 1400) - 1) < 0.06


def test_invalid_blade_point_is_marked_and_others_kept(drift_session):
    frames = list(drift_session.frames)
    f = frames[100]
    frames[100] = TrackFrame(f.stamp_ns, f.x, f.y, f.scale, f.confidence, np.array([True, False, True, True, True]))
    res = replay(replace(drift_session, frames=frames[:120]), DriftParams())
    assert list(res[100].valid) == [True, False, True] and np.isnan(res[100].dx_mm[1])


def test_bad_inputs_raise(drift_session):
    with pytest.raises(DriftError):
        DriftParams(mode="magic")
    with pytest.raises(DriftError, match="plane_normal must be one of hover, reference"):
        DriftParams(plane_normal="tower")
    with pytest.raises(DriftError, match="range_beam must be one of body, camera"):
        DriftParams(range_beam="gimbal")
    comp = DriftCompensator(drift_session.points, drift_session.camera, DriftParams())
    f = drift_session.frames[5]
    comp.update(f)
    with pytest.raises(DriftError):
        comp.update(drift_session.frames[2])  # stamps going backwards
    with pytest.raises(DriftError):
        comp.update(TrackFrame(f.stamp_ns + 1, f.x[:2], f.y[:2], f.scale[:2], f.confidence[:2], f.valid[:2]))
    with pytest.raises(DriftError):
        comp.add_telemetry(TelemetrySample(0, range_m=float("nan")))


def test_swing_twist_decomposition():
    from scipy.spatial.transform import Rotation

    from bladevib_ros.core.drift import swing
    R = Rotation.from_euler("xyz", [3.0, -5.0, 20.0], degrees=True).as_matrix()
    S = swing(R)
    T = S.T @ R
    np.testing.assert_allclose(S[:, 2], R[:, 2], atol=1e-12)  # the swing carries the optical axis
    np.testing.assert_allclose(T[:, 2], [0, 0, 1], atol=1e-12)  # the rest turns about it only
    np.testing.assert_allclose(S @ S.T, np.eye(3), atol=1e-12)
    assert S[2, 2] == pytest.approx(R[2, 2])


def test_telemetry_buffer_interpolates_and_times_out():
    buf = TelemetryBuffer(timeout_s=0.3)
    q0 = (0.0, 0.0, 0.0, 1.0)
    q1 = (0.0, 0.0, np.sin(0.05), np.cos(0.05))  # 0.1 rad about z
    buf.add(TelemetrySample(0, orientation=q0, range_m=2.0))
    buf.add(TelemetrySample(200_000_000, orientation=q1, range_m=3.0))
    v, ok = buf.at("range_m", [100_000_000, 400_000_000, 600_000_000, -1])
    assert list(ok) == [True, True, False, False] and v[0, 0] == pytest.approx(2.5)
    q, ok = buf.at("orientation", [100_000_000])
    assert 2 * np.arctan2(q[0, 2], q[0, 3]) == pytest.approx(0.05, abs=1e-5)
    buf.add(TelemetrySample(900_000_000, range_m=4.0))  # 0.7 s gap: too long to interpolate over
    _, ok = buf.at("range_m", [500_000_000])
    assert not ok[0]


def test_stabilised_gimbal_attitude_ignores_the_body_roll_and_pitch():
    """A gimbal reported against the horizon and heading (base_stabilized) gives the camera attitude
    from the heading alone: the same as the gimbal in ENU, whatever the body's roll and pitch, and as
    the body-relative form composed with the body."""
    from scipy.spatial.transform import Rotation

    from bladevib_ros.core import frames

    class Cam:
        P = np.array([[1000.0, 0, 640, 0], [0, 1000.0, 360, 0], [0, 0, 1, 0]])

    pts = make_session(replace(IDEAL, duration_s=1.0)).points
    heading_enu = 0.7
    body = Rotation.from_euler("ZYX", [heading_enu, 0.08, -0.1])  # rolled and pitched
    cam = Rotation.from_euler("ZYX", [heading_enu + 0.2, -0.3, 0.0])  # level, 0.3 rad down, 0.2 left
    stabilised = Rotation.from_euler("ZYX", [0.2, -0.3, 0.0])
    forms = {"map": cam, "base_stabilized": stabilised, "base_link": body.inv() * cam}
    got = {}
    for frame, q in forms.items():
        comp = DriftCompensator(pts, Cam, DriftParams())
        for t in (0, 100_000_000):
            comp.add_telemetry(TelemetrySample(t, orientation=tuple(body.as_quat()), gimbal_orientation=tuple(q.as_quat()),
                                               gimbal_frame=frame))
        R, ok = comp.camera_attitude([50_000_000])
        assert ok[0]
        got[frame] = R[0]
    for frame in forms:
        np.testing.assert_allclose(got[frame], got["map"], atol=1e-9)
    # the optical axis (z) is the gimbal's forward (FLU x)
    np.testing.assert_allclose(got["map"][:, 2], cam.apply([1.0, 0, 0]), atol=1e-9)
    assert frames.rpy_from_quaternion(tuple(cam.as_quat()))[2] == pytest.approx(0.9)


def _yaw_quat(yaw_rad: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, float(np.sin(yaw_rad / 2)), float(np.cos(yaw_rad / 2)))


def test_telemetry_buffer_stays_bounded_and_current_when_stamps_loop():
    """A looping replay (bag_player loop: true) repeats the same stamps every pass. Trimming by
    stamp span alone (older than newest - keep_s) never trims a pass shorter than keep_s, so the
    buffer grew by every sample (~200 B each, without bound) and interpolated
    between samples of different passes. A jump back starts the field over."""
    t0, n, dt_ns = 1_700_000_000_000_000_000, 200, 20_000_000  # a 4 s pass at 50 Hz
    buf = TelemetryBuffer(timeout_s=0.3, keep_s=60.0)
    for p in range(30):
        for k in range(n):  # each pass has its own heading, so a mix of passes is visible
            buf.add(TelemetrySample(t0 + k * dt_ns, orientation=_yaw_quat(0.01 * p + 0.001 * k), range_m=40.0 + p))
    assert len(buf._t["orientation"]) == n and len(buf._t["range_m"]) == n
    q, ok = buf.at("orientation", [t0 + 100 * dt_ns + dt_ns // 2])
    assert ok[0]
    np.testing.assert_allclose(q[0], _yaw_quat(0.29 + 0.1005), atol=1e-9)  # the last pass only
    r, ok = buf.at("range_m", [t0 + 10 * dt_ns])
    assert ok[0] and r[0, 0] == pytest.approx(69.0)
    # out-of-order arrival within the jump tolerance (topics interleave) is kept, sorted
    buf.add(TelemetrySample(t0 + 150 * dt_ns + dt_ns // 2, range_m=69.5))
    assert len(buf._t["range_m"]) == n + 1 and buf.range_outliers == 0
    buf.add(TelemetrySample(t0 + 151 * dt_ns, range_m=0.0))  # a rangefinder's 0: dropped
    assert len(buf._t["range_m"]) == n + 1 and buf.range_outliers == 1


def test_one_stamp_is_answered_as_in_a_batch():
    """A frame's query (one stamp, scalar arithmetic) equals the same stamp queried among others
    (vectorised), with and without the local fit, at the ends, across a gap and beyond the horizon."""
    rng = np.random.default_rng(5)
    t_ns = np.cumsum(rng.integers(15_000_000, 25_000_000, 150))
    t_ns[80:] += 400_000_000  # a gap longer than the timeout
    buf = TelemetryBuffer(timeout_s=0.3)
    for k, tk in enumerate(t_ns):
        roll, pitch = 0.02 * np.sin(tk / 1e9 * 9.0) + 0.001 * rng.normal(), 0.01 * k / len(t_ns)
        q = (np.sin(roll / 2) * np.cos(pitch / 2), np.cos(roll / 2) * np.sin(pitch / 2), 0.0, np.cos(roll / 2) * np.cos(pitch / 2))
        buf.add(TelemetrySample(int(tk), orientation=tuple(-np.array(q) if k % 7 == 0 else q), position_m=tuple(rng.normal(size=3))))
    queries = np.concatenate([t_ns[[0, 1, 2, 79, 80, 149]], t_ns[0] + rng.integers(-100_000_000, 4_500_000_000, 200)])
    for name in ("orientation", "position_m"):
        for upto_ns in (None, int(t_ns[60]), int(t_ns[120] + 5_000_000)):
            for half_ns in (0, 100_000_000):
                batch, batch_ok = buf.at(name, queries, upto_ns, half_ns)
                assert 0 < batch_ok.sum() < len(queries)
                for i, q_ns in enumerate(queries):
                    one, one_ok = buf.at(name, [q_ns], upto_ns, half_ns)
                    assert one_ok[0] == batch_ok[i]
                    if one_ok[0]:
                        np.testing.assert_allclose(one[0], batch[i], rtol=0, atol=1e-12)


def test_telemetry_buffer_keeps_keep_s_of_monotonic_stamps():
    buf = TelemetryBuffer(timeout_s=0.3, keep_s=1.0)
    for k in range(500):  # 5 s at 100 Hz
        buf.add(TelemetrySample(k * 10_000_000, position_m=(float(k), 0.0, 0.0)))
    ts = buf._t["position_m"]
    assert ts[0] == 399 * 10_000_000 and ts[-1] == 499 * 10_000_000  # the last 1.0 s, both ends kept
    c, ok = buf.at("position_m", [450 * 10_000_000 + 5_000_000])
    assert ok[0] and c[0, 0] == pytest.approx(450.5)


def test_gimbal_frames_round_trip_and_an_unknown_frame_is_refused():
    from bladevib_ros.core.types import GIMBAL_FRAMES
    from bladevib_ros.nodes.telemetry_msgs import GIMBAL_TOPIC, msg_to_telemetry, telemetry_to_msgs

    q = (0.0, 0.0, np.sin(0.1), np.cos(0.1))
    for frame in GIMBAL_FRAMES:
        (topic, msg), = telemetry_to_msgs(TelemetrySample(5, gimbal_orientation=q, gimbal_frame=frame))
        back = msg_to_telemetry(topic, msg)
        assert (back.gimbal_frame, back.gimbal_orientation) == (frame, q)
    msg.header.frame_id = "camera"
    with pytest.raises(ValueError, match="gimbal orientation in frame 'camera'"):
        msg_to_telemetry(GIMBAL_TOPIC, msg)
    with pytest.raises(DriftError, match="gimbal frame 'camera'"):
        TelemetryBuffer().add(TelemetrySample(5, gimbal_orientation=q, gimbal_frame="camera"))


def test_telemetry_look_ahead_compensates_each_frame_with_the_telemetry_of_its_instant():
    """Attitude jitter in the modal band, telemetry stamped 18 ms late (the simulator's latency): fed
    only the telemetry stamped before the frame (lead 0), the query at stamp + latency holds the newest
    sample; with the look-ahead (pipeline.compensate feeds up to stamp + telemetry_lead_s) it is
    interpolated between the samples around the frame's instant."""
    from bladevib_ros.pipeline import TrackedSession, compensate

    s = make_session(replace(JITTER, duration_s=8.0, latency_s=0.018))
    tracked = TrackedSession(None, s.points, s.camera, None, s.frames, s.telemetry, None)
    same_plane = replace(CAUSAL, depth_ratio=1.0)  # the session's (a measured ratio's 0.01 % adds its own error)
    held = compensate(tracked, replace(same_plane, telemetry_lead_s=0.0))
    ahead = compensate(tracked, same_plane)
    m_held, m_ahead = metrics(s, held), metrics(s, ahead)
    assert m_ahead["rmse_mm"] < 0.75 * m_held["rmse_mm"] and m_ahead["rho"] > m_held["rho"]  # 0.278 -> 0.171 mm
    assert any(r.quality["telemetry_beyond_lead"] for r in held) and not any(r.quality["telemetry_beyond_lead"] for r in ahead)
    # the result does not depend on when the telemetry arrived: all of it at once gives the same
    comp = DriftCompensator(s.points, s.camera, same_plane)
    for sample in s.telemetry:
        comp.add_telemetry(sample)
    at_once = [comp.update(fr) for fr in s.frames]
    np.testing.assert_array_equal([r.dx_mm for r in at_once], [r.dx_mm for r in ahead])
    assert comp.latency_s == pytest.approx(0.018, abs=0.01)


def test_telemetry_lead_is_checked():
    with pytest.raises(DriftError, match="telemetry_lead_s"):
        DriftParams(telemetry_lead_s=-0.01)



def _latency_run(**condition):
    """The residual-latency estimates of a 6 s hard-mounted session (18 ms late telemetry):
    (latency applied at the end, when it was first applied in s after the first frame)."""
    s = make_session(replace(JITTER, duration_s=6.0, latency_s=0.018, **condition))
    comp = DriftCompensator(s.points, s.camera, DriftParams())
    for sample in s.telemetry:
        comp.add_telemetry(sample)
    applied_s = None
    for fr in s.frames:
        comp.update(fr)
        if applied_s is None and comp.latency_s != 0:
            applied_s = (fr.stamp_ns - s.frames[0].stamp_ns) / 1e9
    return comp.latency_s, applied_s


def test_residual_latency_is_not_pulled_by_range_noise_and_comes_early():
    """A 3 cm, 20 Hz rangefinder (the simulator's): linearly interpolated, its noise power depends on
    the lag's phase against the samples and pulled the peak (22.7 ms after 5 s with the old search);
    from local fits on a 2 ms grid 18 ms, from 3 s on (estimates from 2 s, each confirmed by the next)."""
    latency_s, applied_s = _latency_run(range_noise_m=0.03)
    assert latency_s == pytest.approx(0.018, abs=0.002)
    assert applied_s is not None and applied_s < 3.5


def test_latency_search_reuses_only_predictions_that_cannot_change():
    """The search's telemetry prediction is cached between searches; with telemetry arriving interleaved
    with the frames (up to each frame's horizon, as from the player), the cached grid equals a fresh one."""
    s = make_session(replace(JITTER, duration_s=6.0, latency_s=0.018, range_noise_m=0.03))
    comp = DriftCompensator(s.points, s.camera, DriftParams())
    k = 0
    for fr in s.frames:
        while k < len(s.telemetry) and s.telemetry[k].stamp_ns <= fr.stamp_ns + comp.lead_ns:
            comp.add_telemetry(s.telemetry[k])
            k += 1
        comp.update(fr)
    assert set(comp.latency.cache) == {True, False}  # both searches ran, more than once
    for translation, (_, start_ns, _, _, _) in comp.latency.cache.items():
        grid = start_ns + 2_000_000 * np.arange(2500, dtype=np.int64)
        cached, cached_ok = comp.latency.cached_fixed_motion(grid, translation)
        fresh, fresh_ok = comp.latency.predicted_fixed_motion(grid, translation)
        np.testing.assert_array_equal(cached_ok, fresh_ok)
        np.testing.assert_allclose(cached[fresh_ok], fresh[fresh_ok], rtol=0, atol=1e-9)
    # and the per-row correlation products kept between searches equal a search from scratch
    assert set(comp.latency.rows) == {True, False}
    for attitude_only in (True, False):
        assert len(comp.latency.rows[not attitude_only][2]) > 100  # most of the window was kept
        kept = comp.estimate_latency(attitude_only)
        del comp.latency.rows[not attitude_only]
        fresh = comp.estimate_latency(attitude_only)
        assert kept == pytest.approx(fresh, rel=0, abs=1e-9)


def test_residual_latency_is_not_applied_when_the_peak_is_unclear():
    """2 cm position noise (11 px at the fixed points) swamps the translation the correlation relies
    on: the estimates (84, 68, 52 ms) peak below the quality gate and none is applied."""
    latency_s, applied_s = _latency_run(pos_noise_m=0.02, range_noise_m=0.03, seed=2)
    assert latency_s == 0.0 and applied_s is None


def _attitude_error_deg(smoothing_s: float, noise_deg: float, amplitude_deg: float = 1.0, freq_hz: float = 2.0):
    """Roll of a 50 Hz attitude stream (a 2 Hz rotation + white noise, stamps jittered), as the
    compensator sees it at 60 fps frame instants with the look-ahead: (gain on the rotation, rms
    error against the true rotation) in degrees."""
    rng = np.random.default_rng(3)
    t_ns = (np.arange(0, 4.0, 0.02) * 1e9 + rng.uniform(-2e6, 2e6, 200)).astype(np.int64)
    roll = np.radians(amplitude_deg) * np.sin(2 * np.pi * freq_hz * t_ns / 1e9) + np.radians(noise_deg) * rng.normal(size=len(t_ns))
    from scipy.spatial.transform import Rotation
    q = Rotation.from_euler("x", roll[:, None]).as_quat()
    comp = DriftCompensator(PointsConfig(()), type("Cam", (), {"P": np.hstack([np.eye(3), np.zeros((3, 1))])})(),
                            DriftParams(attitude_smoothing_s=smoothing_s))
    for ti, qi in zip(t_ns, q):
        comp.add_telemetry(TelemetrySample(int(ti), orientation=tuple(qi)))
    frames = (np.arange(0.5, 3.5, 1 / 60) * 1e9).astype(np.int64)
    got = np.array([comp.camera_attitude([f], comp.horizon_ns(f))[0][0] for f in frames]) @ comp.mount.T  # body attitude
    est = np.degrees(Rotation.from_matrix(got).as_euler("xyz")[:, 0])
    true = amplitude_deg * np.sin(2 * np.pi * freq_hz * frames / 1e9)
    return float(np.dot(est, true) / np.dot(true, true)), float(np.sqrt(np.mean((est - true) ** 2)))


def test_attitude_smoothing_cuts_white_noise_and_follows_a_2_hz_rotation():
    """Local quadratic fit over +- 0.1 s: a 2 Hz rotation keeps >= 99 % of its amplitude (a local line
    would keep 76 %), white attitude noise (0.05 deg per sample) is cut to 0.59 of what interpolation leaves."""
    gain, _ = _attitude_error_deg(0.1, noise_deg=0.0)
    assert 0.99 <= gain <= 1.001
    _, err_interp = _attitude_error_deg(0.0, noise_deg=0.05)
    _, err_fit = _attitude_error_deg(0.1, noise_deg=0.05)
    assert err_fit < 0.7 * err_interp  # 0.024 against 0.041 deg


def test_a_jittering_camera_does_not_bend_the_reference_attitude():
    """A hard-mounted camera (1.5 deg of 0.5-2 Hz jitter) over a still scene, noise-free
    telemetry that started 0.75 s before the first image: the output should be 0. The
    reference attitude is estimated like every frame's (a local quadratic); a line through
    the past 0.1 s, bent by the jitter, left constant offsets of 0.10 mm rms over these
    seeds (0.2 mm at worst), with RMS of the frame-to-frame part at 0.06-0.6 mm either way."""
    offsets = []
    for seed in range(1, 6):
        s = make_session(replace(JITTER, duration_s=4.0, seed=seed, jitter_deg=1.5, drift_m=0.0, range_drift=0.0,
                                 vib_mm=(0.0, 0.0, 0.0), tracker_noise_px=0.0, **NO_TELEMETRY_NOISE))
        assert not s.truth_mm.any()
        late = replace(s, frames=s.frames[45:], truth_mm=s.truth_mm[45:])
        res = replay(late, DriftParams(mode="fused", estimate_latency=False))
        offsets.append(np.nanmean([r.dx_mm for r in res], axis=0))
    assert np.sqrt(np.mean(np.square(offsets))) < 0.04  # 0.027 mm


def test_leave_one_out_errors_are_those_of_the_fit_without_the_sample():
    """The closed form (y_k - yhat_k) / (1 - L_kk) against fitting again without sample k, on a 50 Hz attitude
    stream (a slow rotation + 0.05 deg of white noise, jittered stamps)."""
    from scipy.spatial.transform import Rotation

    from bladevib_ros.core.drift import local_quadratic, loo_errors, quat_left_matrix, quat_to_rotvec
    rng = np.random.default_rng(5)
    t_ns = (np.arange(0, 3.0, 0.02) * 1e9 + rng.uniform(-2e6, 2e6, 150)).astype(np.int64)
    angles = np.column_stack([0.02 * np.sin(2 * np.pi * 0.3 * t_ns / 1e9), 0.01 * np.cos(2 * np.pi * 0.7 * t_ns / 1e9),
                              0.005 * t_ns / 1e9]) + np.radians(0.05) * rng.normal(size=(150, 3))
    q = Rotation.from_rotvec(angles).as_quat()
    at = np.arange(30, 120, 7)
    h_ns = int(0.2e9)
    got = loo_errors(t_ns, q, h_ns, h_ns, at)
    for k, e in zip(at, got):
        keep = np.arange(len(t_ns)) != k
        fit, ok = local_quadratic(t_ns[keep], q[keep], t_ns[k:k + 1], h_ns, rotation=True)
        r = quat_to_rotvec(quat_left_matrix(q[k], conjugate=True) @ fit[0])
        assert ok[0] and e == pytest.approx(float(r @ r), rel=1e-3)
    swing_only = loo_errors(t_ns, q, h_ns, h_ns, at, axes=np.array([[0.0, 0.0, 1.0]]))
    assert np.all(swing_only < got)


@pytest.mark.parametrize("seed", [1, 2])
def test_attitude_smoothing_is_chosen_from_the_attitude_itself(seed):
    """0.05 deg of white noise on a gimbal-smooth attitude: after 4 s the fit widens (0.4 s) and the whole
    record's error drops (ideal 0.144 -> 0.129, 0.168 -> 0.143 mm). A camera jittering by 1.5 deg at
    0.5-2 Hz keeps a narrow fit, which the jitter needs."""
    def chosen(session):
        comp = DriftCompensator(session.points, session.camera, replace(CAUSAL, mode="fused"))
        m = metrics(session, feed(session, comp))
        return comp.attitude_smoothing_s_by_field, m

    smooth = make_session(replace(IDEAL, duration_s=12.0, att_noise_deg=0.05, seed=seed))
    widths, auto = chosen(smooth)
    fixed = metrics(smooth, replay(smooth, replace(CAUSAL, mode="fused", attitude_smoothing_auto=False)))
    assert widths["orientation"] >= 0.3
    assert auto["rmse_mm"] < 0.93 * fixed["rmse_mm"]
    jitter = make_session(replace(JITTER, duration_s=12.0, att_noise_deg=0.05, jitter_deg=1.5, seed=seed))
    widths, _ = chosen(jitter)
    assert widths["orientation"] <= 0.15


def test_a_telemetry_clock_looping_back_after_the_choice_loses_no_frame():
    """The autopilot's stamps jump back 5 s at 6 s, after the smoothing was chosen (at 4 s): its fields
    start over (TelemetryBuffer), every frame still comes out valid, flagged telemetry_stale where the
    telemetry no longer reaches it, and the choice made stays."""
    s = make_session(replace(IDEAL, duration_s=12.0, att_noise_deg=0.05, seed=1))
    looped = [replace(t, stamp_ns=t.stamp_ns - int(5e9)) if t.stamp_ns > s.frames[0].stamp_ns + 6.1e9 else t
              for t in s.telemetry]
    comp = DriftCompensator(s.points, s.camera, DriftParams(mode="fused"))
    res = feed(replace(s, telemetry=looped), comp)
    assert len(res) == len(s.frames) and all(r.valid.all() for r in res)
    assert comp.attitude_smoothing_s_by_field["orientation"] >= 0.3
    assert res[-1].quality["telemetry_stale"]

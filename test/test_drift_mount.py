"""The camera mount's tilt measured over a record (core/drift/mount.py) and used by the offline compensation."""
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bladevib_ros.bench.drift import metrics, replay
from bladevib_ros.core.drift import DriftParams
from bladevib_ros.core.drift.mount import estimate_mount, optical_axis
from bladevib_ros.core.drift.record import compensate_record
from bladevib_ros.sim.hover import CONDITIONS, make_session

JITTER = CONDITIONS[2]


def _body_jitter(n: int, rng) -> np.ndarray:
    """[n, 3, 3] body attitudes: a heading and ~0.5 deg of independent roll, pitch and yaw wander."""
    omega = np.cumsum(rng.normal(0.0, 0.0004, (n, 3)), axis=0)
    return (Rotation.from_euler("z", 118.0, degrees=True) * Rotation.from_rotvec(omega)).as_matrix()


@pytest.mark.parametrize("rpy", [(0.0, -3.5, 0.0), (0.0, 4.0, -2.0), (2.0, 0.0, 0.0)])
def test_the_mount_is_the_axis_the_fixed_points_twist_about(rpy):
    """The twist of a rigidly mounted camera is o·ω (o its optical axis in the body): regressed on the body's
    rotation it gives the mount's pitch and yaw to 0.05 deg; the roll about o stays as configured."""
    rng = np.random.default_rng(4)
    R = _body_jitter(1200, rng)
    omega = Rotation.from_matrix(np.einsum("ji,njk->nik", R[0], R)).as_rotvec()
    twist = omega @ optical_axis(rpy) + rng.normal(0.0, 1e-5, len(R))
    found = estimate_mount(twist, R, (0.0, 0.0, 0.0))
    assert found is not None
    assert found.rpy_deg[0] == 0.0
    np.testing.assert_allclose(found.rpy_deg[1:], rpy[1:], atol=0.05)


def test_no_mount_from_angles_that_do_not_follow_the_body():
    rng = np.random.default_rng(5)
    R = _body_jitter(1200, rng)
    assert estimate_mount(rng.normal(0.0, 0.003, len(R)), R, (0.0, 0.0, 0.0)) is None
    assert estimate_mount(np.full(len(R), np.nan), R, (0.0, 0.0, 0.0)) is None


def test_a_record_corrects_a_camera_tilt_left_out_of_the_mount():
    """A hard-mounted camera pitched 4 deg down in the body, configured as mount 0: a single pass de-rotates the
    body's roll jitter about the wrong axis (7 % of it into the pan, the keystone no similarity holds); the record
    measures the tilt, compensates again with it and is as good as with the mount configured."""
    s = make_session(replace(JITTER, duration_s=10.0, mount_pitch_deg=4.0))
    params = DriftParams(mode="fused", depth_ratio=1.0)
    single = metrics(s, replay(s, params))
    known = metrics(s, replay(s, replace(params, mount_rpy_deg=(0.0, 4.0, 0.0))))
    out = compensate_record(s.points, s.camera, params, s.frames, s.telemetry)
    record = metrics(s, out)
    assert all(f.quality.get("mount_from_record") for f in out)
    assert record["rmse_mm"] < 1.1 * known["rmse_mm"] and record["rmse_mm"] < 0.7 * single["rmse_mm"], (single, known, record)


def test_a_configured_mount_within_the_tolerance_is_kept():
    s = make_session(replace(JITTER, duration_s=6.0))
    params = DriftParams(mode="fused", depth_ratio=1.0)
    out = compensate_record(s.points, s.camera, params, s.frames, s.telemetry)
    assert not any(f.quality.get("mount_from_record") for f in out)
    np.testing.assert_array_equal([f.dx_mm for f in out], [f.dx_mm for f in replay(s, params)])

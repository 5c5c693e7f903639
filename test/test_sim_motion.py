"""Simulator physics: cantilever modes, modal responses, hover drift and camera mounts."""
import numpy as np
import pytest
from scipy.signal import hilbert, welch

from bladevib_ros.sim.drift import DofSpectrum, HoverDrift
from bladevib_ros.sim.dynamics import ModalResponse, cantilever_shape
from bladevib_ros.sim.platform import Platform, R_BODY_OPTICAL, euler_to_matrix
from bladevib_ros.sim.scene import load_scene


def test_cantilever_shapes_clamped_free_and_orthogonal():
    xi = np.linspace(0, 1, 20001)
    phis = [cantilever_shape(k, xi) for k in (1, 2, 3, 4)]
    for phi in phis:
        assert phi[0] == pytest.approx(0, abs=1e-9) and phi[-1] == pytest.approx(1.0)
        d2 = np.gradient(np.gradient(phi, xi), xi)
        assert abs(d2[-3]) < 1e-2 * np.max(np.abs(d2))  # zero moment at the free end
    gram = np.array([[np.trapezoid(a * b, xi) for b in phis] for a in phis])
    off = gram - np.diag(np.diag(gram))
    assert np.max(np.abs(off)) < 1e-4 * np.min(np.diag(gram))


def test_free_decay_has_the_scene_frequency_and_damping():
    f_hz, zeta = 2.58, 0.02
    resp = ModalResponse([{"frequency_hz": f_hz, "damping_ratio": zeta, "order": 1, "free_mm": 40.0}],
                         {"release_s": 0.5, "free_decay": True, "ambient": False}, 20.0, np.random.default_rng(0))
    t = np.arange(0.5, 20.0, 1e-3)
    q = resp.q_mm(t)[:, 0]
    assert q[0] == pytest.approx(40.0)
    env = np.abs(hilbert(q))[2000:-2000]
    slope = np.polyfit(t[2000:-2000], np.log(env), 1)[0]
    assert -slope / (2 * np.pi * f_hz) == pytest.approx(zeta, rel=0.02)
    crossings = t[np.flatnonzero(np.diff(np.sign(q)) > 0)]
    assert 1 / np.median(np.diff(crossings)) == pytest.approx(f_hz * np.sqrt(1 - zeta**2), rel=1e-3)


def test_ambient_response_peaks_at_the_mode_with_requested_rms():
    modes = [{"frequency_hz": 11.36, "damping_ratio": 0.012, "order": 2, "ambient_rms_mm": 1.5}]
    resp = ModalResponse(modes, {"release_s": 0.0, "free_decay": False, "ambient": True}, 60.0, np.random.default_rng(4))
    t = np.arange(0, 60, 1 / 200)
    q = resp.q_mm(t)[:, 0]
    f, s = welch(q, fs=200, nperseg=4096)
    assert f[np.argmax(s)] == pytest.approx(11.36, abs=0.1)
    assert np.std(q) == pytest.approx(1.5, rel=0.1)


def test_hover_drift_rms_and_spectrum_shape():
    spectra = {name: DofSpectrum(0.2, 0.2, 4.0) for name in
               ("north_m", "east_m", "down_m", "roll_deg", "pitch_deg", "yaw_deg")}
    drift = HoverDrift(spectra, 200.0, np.random.default_rng(1))
    t = np.arange(0, 200, 0.01)
    x = drift(t)["north_m"]
    assert np.std(x) == pytest.approx(0.2, rel=0.05)
    f, s = welch(x, fs=100, nperseg=4096)
    low, high = s[(f > 0.03) & (f < 0.1)].mean(), s[(f > 0.8) & (f < 1.2)].mean()
    assert low / high > 100  # corner 0.2 Hz, slope 4: 5^4 = 625 nominally


def _band_rms_deg(x, fs):
    f, s = welch(x, fs=fs, nperseg=1024)
    band = (f >= 0.5) & (f <= 2.0)
    return np.sqrt(np.sum(s[band]) * (f[1] - f[0]))


@pytest.mark.parametrize("kind", ["gimballed", "hard_mounted"])
def test_camera_mount_passes_or_rejects_attitude_jitter(kind):
    scene = load_scene("ideal", duration_s=60.0, mount={"kind": kind})
    plat = Platform(scene, np.random.default_rng(2))
    t = np.arange(0, 60, 0.02)
    body = np.degrees(plat.body(t)["euler"][:, 0])
    cam = np.degrees(plat.camera_euler(t)[:, 0])
    ratio = _band_rms_deg(cam, 50) / _band_rms_deg(body, 50)
    if kind == "hard_mounted":
        assert ratio == pytest.approx(1.0)
        assert _band_rms_deg(body, 50) > 0.1  # the 0.5-2 Hz jitter of the real log (0.1-0.7 deg RMS)
    else:
        assert ratio == pytest.approx(scene["mount"]["stabilisation_residual"])


def test_nominal_camera_looks_along_heading():
    scene = load_scene("ideal")
    plat = Platform(scene, np.random.default_rng(0))
    psi = plat.psi0
    r_ned_cam = euler_to_matrix(0.0, 0.0, psi) @ R_BODY_OPTICAL
    np.testing.assert_allclose(plat.r_ned_w.T @ r_ned_cam, np.eye(3), atol=1e-12)

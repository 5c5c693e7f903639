"""The simulator's truth matches its images to better than 0.01 px.

Independent check: on noise-free, blur-free radiance frames (raw, distorted)
we fit the blade's leading edge (erf step, row by row) and the fixed-point
features (2-D Gaussians) by least squares, bring the fitted raw positions to
the rectified image with OpenCV's own iterative undistortion, and compare with
the positions the simulator wrote to track_truth (pinhole projection).
"""
import cv2
import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.special import erf

from bladevib_ros.sim.scene import load_scene
from bladevib_ros.sim.session import Session

TOL_PX = 0.01


@pytest.fixture(scope="module")
def session():
    scene = load_scene("ideal", duration_s=12.0, seed=5, sensor={"blur_samples": 1},
                       drift={"position_gain": 3.0, "attitude_gain": 2.0})
    return Session(scene)


def _undistort(session, raw_xy):
    cam = session.camera
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    pts = cv2.undistortPoints(np.asarray(raw_xy, np.float64).reshape(-1, 1, 2), cam.K, cam.D, R=None, P=cam.K, criteria=crit)
    return pts.reshape(-1, 2)


def _distort(session, rect_xy):
    cam = session.camera
    n = np.column_stack([(rect_xy[:, 0] - cam.K[0, 2]) / cam.K[0, 0], (rect_xy[:, 1] - cam.K[1, 2]) / cam.K[1, 1], np.ones(len(rect_xy))])
    raw, _ = cv2.projectPoints(n, np.zeros(3), np.zeros(3), cam.K, cam.D)
    return raw.reshape(-1, 2)


def _fit_edge_column(profile, u):
    """Sub-pixel position of a blurred step a + c u + b Phi((u - e)/s)."""
    def resid(p):
        a, b, c, e, s = p
        return a + c * u + b * 0.5 * (1 + erf((u - e) / (np.sqrt(2) * s))) - profile
    j = np.argmax(np.abs(np.diff(profile)))
    p0 = [profile[0], profile[-1] - profile[0], 0.0, u[j] + 0.5, 0.7]
    return least_squares(resid, p0, xtol=1e-14, ftol=1e-14).x[3]


def _edge_error(session, img, truth_xy):
    raw = _distort(session, truth_xy[None])[0]
    v_rows = np.arange(int(raw[1]) - 4, int(raw[1]) + 6)
    edge = []
    for v in v_rows:
        u = np.arange(int(raw[0]) - 4, int(raw[0]) + 6)  # +-5 px: the edge alone (texture starts further in)
        edge.append((_fit_edge_column(img[v, u].astype(float), u.astype(float)), v))
    rect = _undistort(session, np.array(edge, float))
    slope, icpt = np.polyfit(rect[:, 1], rect[:, 0], 1)  # locally straight edge x(y)
    return slope * truth_xy[1] + icpt - truth_xy[0]


def _blob_error(session, img, truth_xy):
    raw = _distort(session, truth_xy[None])[0]
    u0, v0 = int(round(raw[0])), int(round(raw[1]))
    vv, uu = np.mgrid[v0 - 12 : v0 + 13, u0 - 12 : u0 + 13]
    patch = img[vv, uu].astype(float)

    def resid(p):  # the paint's shading multiplies the feature (render model: shade * (1 - depth * g))
        a, gx, gy, gxx, amp, x, y, s = p
        du, dv = uu - u0, vv - v0
        g = np.exp(-0.5 * ((uu - x) ** 2 + (vv - y) ** 2) / s**2)
        return ((a + gx * du + gy * dv + gxx * du * du) * (1 - amp * g) - patch).ravel()
    p = least_squares(resid, [np.median(patch), 0, 0, 0, 0.5, raw[0], raw[1], 3.5], xtol=1e-14, ftol=1e-14).x
    return _undistort(session, [[p[5], p[6]]])[0] - truth_xy


@pytest.mark.parametrize("t_s", [0.0, 3.37, 9.81])
def test_truth_matches_rendering(session, t_s):
    img = session.renderer.radiance(t_s)
    truth = session.track_truth(np.array([t_s]))[0]
    nb = len(session.blade_ids)
    edge_err = [_edge_error(session, img, truth[k]) for k in range(nb)]
    blob_err = [_blob_error(session, img, truth[k]) for k in range(nb, len(truth))]
    print(f"t={t_s}: edge err px {np.round(edge_err, 5)}, feature err px {np.round(blob_err, 5).tolist()}")
    assert np.max(np.abs(edge_err)) < TOL_PX, edge_err
    assert np.max(np.abs(blob_err)) < TOL_PX, blob_err


def test_motion_is_visible(session):
    """Guard against a vacuous pass: truth moves by pixels between the test instants."""
    truth = session.track_truth(np.array([0.0, 3.37, 9.81]))
    assert np.max(np.abs(truth[1:] - truth[0])) > 3.0


def test_recorded_frames_match_truth_through_noise_blur_and_jpeg(tmp_path):
    """The bag's decoded frames (drift, motion blur, noise, JPEG, dropped frames) against track_truth."""
    from bladevib_ros.io.bag import SessionBag
    from bladevib_ros.sim.session import generate_session

    generate_session("ideal", tmp_path / "s", duration_s=1.5, fps=20.0, seed=8, timing={"drop_probability": 0.15})
    truth = np.loadtxt(tmp_path / "s" / "track_truth.csv", delimiter=",", skiprows=1)
    scene = load_scene("ideal", duration_s=1.5, fps=20.0, seed=8, timing={"drop_probability": 0.15})
    ses = Session(scene)
    errors = []
    with SessionBag(tmp_path / "s") as bag:
        frames = list(bag.frames())
    assert len(frames) == len(truth) < 30  # some frames were dropped, rows follow the frames
    for frame in frames[::4]:
        row = truth[np.searchsorted(truth[:, 0], frame.stamp_ns / 1e9 - 1e-7)]
        for k in range(len(ses.blade_ids)):
            errors.append(_edge_error(ses, frame.mono8.astype(float), row[1 + 2 * k : 3 + 2 * k]))
    rms = float(np.sqrt(np.mean(np.square(errors))))
    print(f"edge error on recorded frames: rms {rms:.4f} px, max {np.max(np.abs(errors)):.4f} px")
    assert rms < 0.05

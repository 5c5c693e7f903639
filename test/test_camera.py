"""Camera model, rectification maps and point (un)distortion against known geometry."""
import cv2
import numpy as np
import pytest
import yaml

from bladevib_ros.core.camera import CameraModel, CameraModelError, ImageSizeError, Rectifier
from bladevib_ros.io.camera_yaml import dump_camera_yaml, load_camera_yaml, parse_camera_yaml

W, H = 640, 480
K = [[500.0, 0, 321.3], [0, 502.0, 238.7], [0, 0, 1]]
PLUMB = CameraModel(W, H, K, [-0.32, 0.11, 0.0012, -0.0008, -0.015])
RATIONAL = CameraModel(W, H, K, [0.4, -0.08, 0.0005, 0.0003, 0.01, 0.75, 0.02, 0.015], "rational_polynomial",
                       R=cv2.Rodrigues(np.array([0.01, -0.015, 0.004]))[0],
                       P=[[480.0, 0, 318.0, 0], [0, 480.0, 241.0, 0], [0, 0, 1, 0]])
SIGMA_PX, SPACING_PX = 2.5, 40.0


def grid_points(margin=30.0):
    xs = np.arange(margin, W - margin + 1e-9, SPACING_PX)
    ys = np.arange(margin, H - margin + 1e-9, SPACING_PX)
    return np.stack(np.meshgrid(xs, ys), -1)  # [rows, cols, 2] rectified positions


def render_raw_grid(rect: Rectifier, margin=30.0) -> np.ndarray:
    """Raw (distorted) image of Gaussian dots placed on a square grid in the *rectified* image.

    Each raw pixel is evaluated analytically at its exact rectified position,
    so the raw image carries no interpolation error of its own.
    """
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rect_xy = rect.undistort_points(np.column_stack([u.ravel(), v.ravel()]))
    node = np.round((rect_xy - margin) / SPACING_PX) * SPACING_PX + margin
    d2 = np.sum((rect_xy - node) ** 2, axis=1)
    img = 250.0 * np.exp(-d2 / (2 * SIGMA_PX ** 2))
    return np.nan_to_num(img).reshape(H, W).round().astype(np.uint8)


def centroids(img: np.ndarray, points: np.ndarray, half=10) -> np.ndarray:
    out = []
    for x, y in points.reshape(-1, 2):
        x0, y0 = int(round(x)), int(round(y))
        win = img[y0 - half:y0 + half + 1, x0 - half:x0 + half + 1].astype(float)
        yy, xx = np.mgrid[y0 - half:y0 + half + 1, x0 - half:x0 + half + 1]
        out.append([(win * xx).sum() / win.sum(), (win * yy).sum() / win.sum()])
    return np.array(out).reshape(points.shape)


def max_line_residual(rows: np.ndarray) -> float:
    """Largest distance of a point from the straight line fitted to its row."""
    worst = 0.0
    for row in rows:
        a, b = np.polyfit(row[:, 0], row[:, 1], 1)
        worst = max(worst, float(np.max(np.abs(row[:, 1] - (a * row[:, 0] + b)) / np.hypot(a, 1))))
    return worst


@pytest.mark.parametrize("model", [PLUMB, RATIONAL], ids=["plumb_bob", "rational_polynomial"])
@pytest.mark.parametrize("fixed_point", [True, False], ids=["fixed", "float"])
def test_distorted_grid_comes_out_straight(model, fixed_point):
    rect = Rectifier(model, fixed_point=fixed_point)
    raw = render_raw_grid(rect)
    ideal = grid_points()
    # The raw dots are far from a straight grid (so the test can fail) ...
    assert max_line_residual(rect.distort_points(ideal.reshape(-1, 2)).reshape(ideal.shape)) > 5.0
    found = centroids(rect.rectify(raw), ideal)
    # ... and come out of the rectifier where the ideal pinhole camera P puts them.
    assert np.max(np.hypot(*(found - ideal).reshape(-1, 2).T)) < 0.05
    assert max_line_residual(found) < 0.05
    assert max_line_residual(np.swapaxes(found[..., ::-1], 0, 1)) < 0.05  # columns


@pytest.mark.parametrize("model", [PLUMB, RATIONAL], ids=["plumb_bob", "rational_polynomial"])
def test_points_round_trip_and_agree_with_the_maps(model):
    rect = Rectifier(model)
    rng = np.random.default_rng(1)
    raw = rng.uniform([0, 0], [W - 1, H - 1], (2000, 2))
    back = rect.distort_points(rect.undistort_points(raw))
    assert np.max(np.abs(back - raw)) < 1e-8
    # The image maps sample the raw image exactly where distort_points says.
    map_x, map_y = cv2.initUndistortRectifyMap(model.K, model.D, model.R, model.P33, model.size, cv2.CV_32FC1)
    pix = rng.integers([0, 0], [W, H], (500, 2))
    expected = rect.distort_points(pix.astype(float))
    got = np.column_stack([map_x[pix[:, 1], pix[:, 0]], map_y[pix[:, 1], pix[:, 0]]])
    assert np.max(np.abs(got - expected)) < 1e-3
    # OpenCV's default 5-iteration undistortPoints is visibly off at the corners; ours is not.
    corner = np.array([[2.0, 3.0]])
    assert np.max(np.abs(rect.distort_points(rect.undistort_points(corner)) - corner)) < 1e-8


def test_points_beyond_the_lens_fold_are_nan_not_an_error():
    rect = Rectifier(PLUMB)
    far = np.column_stack([np.linspace(-3000, 3000, 61), np.linspace(-2000, 2500, 61)])
    out = rect.undistort_points(far)
    ok = ~np.isnan(out[:, 0])
    assert ok.any() and (~ok).any()
    assert np.max(np.abs(rect.distort_points(out[ok]) - far[ok])) < 1e-6


def test_no_distortion_is_identity():
    rect = Rectifier(CameraModel(W, H, K))
    pts = np.array([[0.0, 0.0], [100.25, 200.75], [W - 1.0, H - 1.0]])
    assert np.allclose(rect.undistort_points(pts), pts, atol=1e-12)
    img = np.random.default_rng(2).integers(0, 255, (H, W), dtype=np.uint8)
    assert np.array_equal(rect.rectify(img), img)


def test_roi_is_a_crop_of_the_full_rectified_image():
    img = np.random.default_rng(3).integers(0, 255, (H, W, 3), dtype=np.uint8)
    full = Rectifier(PLUMB).rectify(img)
    part = Rectifier(PLUMB, roi=(100, 50, 200, 0)).rectify(img)
    assert np.array_equal(part, full[50:, 100:300])
    with pytest.raises(CameraModelError, match="roi"):
        Rectifier(PLUMB, roi=(600, 0, 100, 10))


def test_wrong_image_size_is_rejected():
    with pytest.raises(ImageSizeError, match="640x480"):
        Rectifier(PLUMB).rectify(np.zeros((H, W + 2), np.uint8))


@pytest.mark.parametrize("model", [PLUMB, RATIONAL], ids=["plumb_bob", "rational_polynomial"])
def test_yaml_and_camera_info_round_trip(model, tmp_path):
    path = tmp_path / "camera.yaml"
    path.write_text(dump_camera_yaml(model))
    assert load_camera_yaml(path) == model
    doc = yaml.safe_load(path.read_text())
    assert doc["camera_matrix"]["rows"] == 3 and len(doc["projection_matrix"]["data"]) == 12
    from sensor_msgs.msg import CameraInfo
    assert CameraModel.from_camera_info(CameraInfo(**model.to_camera_info_fields())) == model


def test_camera_info_defaults_for_p_and_r():
    from sensor_msgs.msg import CameraInfo
    msg = CameraInfo(width=W, height=H, distortion_model="plumb_bob", k=np.ravel(K), d=[-0.1, 0.01, 0, 0])
    model = CameraModel.from_camera_info(msg)
    assert np.array_equal(model.R, np.eye(3)) and np.array_equal(model.P33, np.array(K))
    assert model.D.size == 5


@pytest.mark.parametrize("change, message", [
    (lambda d: d.update(distortion_model="equidistant"), "unsupported distortion model"),
    (lambda d: d["camera_matrix"].update(data=[0.0] * 9), "camera matrix"),
    (lambda d: d["camera_matrix"].update(data=[1.0] * 8), "3x3 but has 8"),
    (lambda d: d["distortion_coefficients"].update(rows=1, cols=9, data=[0.0] * 9), "at most 5"),
    (lambda d: d.pop("image_width"), "image_width"),
    (lambda d: d["rectification_matrix"].update(data=[2.0, 0, 0, 0, 1, 0, 0, 0, 1]), "rotation"),
])
def test_bad_calibration_yaml_is_rejected(change, message):
    doc = yaml.safe_load(dump_camera_yaml(PLUMB))
    change(doc)
    with pytest.raises(CameraModelError, match=message):
        parse_camera_yaml(doc)


def test_missing_or_broken_yaml_file(tmp_path):
    with pytest.raises(CameraModelError, match="cannot read"):
        load_camera_yaml(tmp_path / "nope.yaml")
    (tmp_path / "bad.yaml").write_text("image_width: [1,\n")
    with pytest.raises(CameraModelError, match="not valid YAML"):
        load_camera_yaml(tmp_path / "bad.yaml")


def test_camera_info_without_calibration_is_rejected():
    from sensor_msgs.msg import CameraInfo
    with pytest.raises(CameraModelError, match="not calibrated"):
        CameraModel.from_camera_info(CameraInfo(width=W, height=H))


ROS_STYLE_YAML = """\
image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [ 423.90141,    0.     ,  318.55783,
            0.     ,  423.77017,  241.83691,
            0.     ,    0.     ,    1.     ]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.315826, 0.082014, -0.000365, -0.000185, 0.000000]
rectification_matrix:
  rows: 3
  cols: 3
  data: [ 1.,  0.,  0.,
          0.,  1.,  0.,
          0.,  0.,  1.]
projection_matrix:
  rows: 3
  cols: 4
  data: [ 338.06412,    0.     ,  317.77496,    0.     ,
            0.     ,  379.6936 ,  243.43246,    0.     ,
            0.     ,    0.     ,    1.     ,    0.     ]
"""


def test_reads_the_layout_ros_camera_calibration_writes(tmp_path):
    path = tmp_path / "ost.yaml"
    path.write_text(ROS_STYLE_YAML)
    model = load_camera_yaml(path)
    assert model.name == "narrow_stereo" and model.size == (640, 480)
    assert model.K[1, 2] == 241.83691 and model.D[0] == -0.315826 and model.P[1, 1] == 379.6936
    # Rectified to P, not K: P's principal point looks along the optical axis, which meets the raw image at K's.
    rect = Rectifier(model)
    centre_raw = rect.distort_points(np.array([[317.77496, 243.43246]]))
    assert np.allclose(centre_raw, [[318.55783, 241.83691]], atol=1e-9)

"""Calibration on checkerboards rendered through a known camera (K, D, poses)."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from bladevib_ros.core.calibration import Board, CalibrationError, Calibrator, find_board
from bladevib_ros.core.camera import CameraModel, Rectifier
from bladevib_ros.io.camera_yaml import load_camera_yaml

W, H = 640, 480
TRUTH = CameraModel(W, H, [[520.0, 0, 322.5], [0, 517.0, 236.8], [0, 0, 1]], [-0.28, 0.09, 0.0008, -0.0006, 0.0])
BOARD = Board(9, 6, 25.0)


def board_poses():
    """Board poses (rvec, tvec in mm) that cover the image and tilt up to ~35 degrees."""
    rng = np.random.default_rng(7)
    centre_mm = np.array([(BOARD.cols - 1) / 2, (BOARD.rows - 1) / 2, 0]) * BOARD.square_mm
    poses = []

    def add(rvec, centre):  # rotate about the board centre, so it stays where it was put
        rvec = np.asarray(rvec, float)
        poses.append((rvec, np.asarray(centre, float) - cv2.Rodrigues(rvec)[0] @ centre_mm))

    for cx in (-0.3, 0.0, 0.3):
        for cy in (-0.22, 0.0, 0.22):
            z = rng.uniform(360, 440)
            add(rng.uniform(-0.5, 0.5, 3) * [1, 1, 0.4], [cx * z, cy * z, z])
    for tilt in ([0.6, 0, 0], [-0.6, 0, 0], [0, 0.6, 0], [0, -0.6, 0]):
        add(tilt, [0, 0, 400])
    return poses


class BoardRenderer:
    """Raw images of the board seen by TRUTH.

    Each raw pixel is pulled back through the exact forward model (its ray,
    from :meth:`Rectifier.undistort_points`) onto the board plane, and the
    checker pattern is evaluated there, anti-aliased over the pixel's footprint.
    """

    def __init__(self, model: CameraModel):
        self.model = model
        u, v = np.meshgrid(np.arange(model.width, dtype=float), np.arange(model.height, dtype=float))
        ideal = Rectifier(model).undistort_points(np.column_stack([u.ravel(), v.ravel()]))
        self.rays = np.column_stack([ideal, np.ones(len(ideal))]) @ np.linalg.inv(model.P33).T

    def render(self, rvec, tvec_mm, noise=1.0, seed=0) -> np.ndarray:
        rot = cv2.Rodrigues(np.asarray(rvec, float))[0]
        normal = rot[:, 2]
        # ray s * d hits the plane n . (X - t) = 0 at s = n.t / n.d; board coords = R^T (X - t)
        s = (normal @ tvec_mm) / (self.rays @ normal)
        pts = (self.rays * s[:, None] - tvec_mm) @ rot
        bx = pts[:, 0].reshape(self.model.height, self.model.width)
        by = pts[:, 1].reshape(self.model.height, self.model.width)
        q = BOARD.square_mm
        footprint = np.maximum(np.hypot(*np.gradient(bx)), np.hypot(*np.gradient(by)))

        def square_wave(c):  # +-1 square wave of period 2q, linearly smoothed over one pixel footprint
            return np.clip(np.sin(np.pi * (c + q) / q) * q / (np.pi * footprint), -1, 1)

        checker = square_wave(bx) * square_wave(by)
        inside = (bx > -q) & (bx < BOARD.cols * q) & (by > -q) & (by < BOARD.rows * q)
        margin = (bx > -2 * q) & (bx < (BOARD.cols + 1) * q) & (by > -2 * q) & (by < (BOARD.rows + 1) * q)
        img = np.where(inside, 128 - 100 * checker, np.where(margin, 228.0, 90.0))
        img = cv2.GaussianBlur(img, (0, 0), 0.6)
        img += np.random.default_rng(seed).normal(0, noise, img.shape)
        return np.clip(img, 0, 255).round().astype(np.uint8)


@pytest.fixture(scope="module")
def images():
    renderer = BoardRenderer(TRUTH)
    frames = [(f"view{i:02d}.png", renderer.render(r, t, seed=i)) for i, (r, t) in enumerate(board_poses())]
    rng = np.random.default_rng(3)
    frames.append(("empty.png", np.full((H, W), 120, np.uint8)))
    frames.append(("texture.png", cv2.GaussianBlur(rng.integers(0, 255, (H, W)).astype(np.uint8), (0, 0), 3)))
    return frames


def test_corners_are_subpixel_accurate(images):
    rvec, tvec = board_poses()[4]
    expected, _ = cv2.projectPoints(BOARD.object_points(), rvec, tvec, TRUTH.K, TRUTH.D)
    found = find_board(images[4][1], BOARD)
    err = np.hypot(*(found - expected.reshape(-1, 2)).T)
    assert np.sqrt(np.mean(err ** 2)) < 0.05


def test_large_images_are_searched_downscaled_and_refined_at_full_size(images):
    rvec, tvec = board_poses()[4]
    truth, _ = cv2.projectPoints(BOARD.object_points(), rvec, tvec, TRUTH.K, TRUTH.D)
    big = cv2.resize(images[4][1], (3 * W, 3 * H), interpolation=cv2.INTER_CUBIC)  # searched at 640x480
    found = find_board(big, BOARD)
    expected = 3 * truth.reshape(-1, 2) + 1.0  # pixel centres: x_big + 0.5 = 3 (x + 0.5)
    assert np.sqrt(np.mean(np.sum((found - expected) ** 2, axis=1))) < 3 * 0.05  # as good as at 1x


def test_calibration_recovers_the_rendering_camera(images):
    cal = Calibrator(BOARD)
    for name, img in images:
        cal.add(name, img)
    result = cal.calibrate(alpha=0.0)
    assert result.views_rejected == 2 and set(result.rejected_names) == {"empty.png", "texture.png"}
    assert result.views_used == len(board_poses())
    k, k_true = result.model.K, TRUTH.K
    for (i, j) in [(0, 0), (1, 1), (0, 2), (1, 2)]:
        assert abs(k[i, j] - k_true[i, j]) < 0.005 * k_true[i, j], (i, j, k[i, j])
    assert abs(result.model.D[0] - TRUTH.D[0]) < 0.01
    assert result.rms_px < 0.1 and max(result.per_view_rms_px.values()) < 0.15
    assert set(result.per_view_rms_px) == {name for name, _ in images[:-2]}
    # P keeps only valid pixels: rectifying the raw border lands outside the image for alpha 0.
    edge = Rectifier(result.model).undistort_points(np.array([[0.0, H / 2], [W / 2, 0.0]]))
    assert edge[0, 0] < 0 and edge[1, 1] < 0
    assert "reprojection RMS" in result.summary() and "view04.png" in result.summary()


def test_too_few_views_is_an_error(images):
    cal = Calibrator(BOARD)
    cal.add(*images[0])
    cal.add(*images[-1])
    with pytest.raises(CalibrationError, match="in 1 image"):
        cal.calibrate()


def test_board_parsing():
    assert Board.parse("9x6", 25).pattern_size == (9, 6)
    with pytest.raises(CalibrationError, match="9x6"):
        Board.parse("nine", 25)
    with pytest.raises(CalibrationError, match="positive"):
        Board.parse("9x6", 0)


def test_calibrate_command_on_folder_video_and_bag(images, tmp_path, capsys):
    from bladevib_ros.cli import main
    from bladevib_ros.io.bag import TYPESTORE, open_writer

    folder = tmp_path / "imgs"
    folder.mkdir()
    for name, img in images:
        cv2.imwrite(str(folder / name), img)
    out = tmp_path / "new_folder" / "camera.yaml"  # --out into a folder that does not exist yet
    assert main(["calibrate", str(folder), "--board", "9x6", "--square-mm", "25", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "rejected (no board): 2" in captured.err and "view00.png" in captured.err and captured.out == ""
    model = load_camera_yaml(out)
    assert abs(model.K[0, 0] - TRUTH.K[0, 0]) < 0.005 * TRUTH.K[0, 0]
    # without --out the YAML alone is on stdout (`> camera.yaml` keeps a valid file), the summary on stderr
    assert main(["calibrate", str(folder), "--board", "9x6", "--square-mm", "25"]) == 0
    captured = capsys.readouterr()
    (tmp_path / "stdout.yaml").write_text(captured.out)
    assert load_camera_yaml(tmp_path / "stdout.yaml").K[0, 0] == model.K[0, 0]
    assert "rejected (no board): 2" in captured.err

    video = tmp_path / "board.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (W, H), False)
    for _, img in images:
        writer.write(img)
    writer.release()
    assert main(["calibrate", str(video), "--board", "9x6", "--square-mm", "25", "--out", str(tmp_path / "v.yaml")]) == 0
    assert "rejected (no board): 2" in capsys.readouterr().err

    bag = tmp_path / "bag"
    Msg = TYPESTORE.types["sensor_msgs/msg/CompressedImage"]
    Header, Time = TYPESTORE.types["std_msgs/msg/Header"], TYPESTORE.types["builtin_interfaces/msg/Time"]
    writer = open_writer(bag)
    conn = writer.add_connection("/cam/image/compressed", Msg.__msgtype__, typestore=TYPESTORE)
    for i, (_, img) in enumerate(images):
        msg = Msg(header=Header(stamp=Time(sec=i, nanosec=0), frame_id="cam"), format="png",
                  data=np.frombuffer(cv2.imencode(".png", img)[1].tobytes(), np.uint8))
        writer.write(conn, i * 10**9, TYPESTORE.serialize_cdr(msg, Msg.__msgtype__))
    writer.close()
    assert main(["calibrate", str(bag), "--topic", "/cam/image/compressed", "--board", "9x6",
                 "--square-mm", "25", "--out", str(tmp_path / "b.yaml")]) == 0
    assert load_camera_yaml(tmp_path / "b.yaml").name == "cam"


def test_calibrate_command_bad_input(tmp_path, capsys):
    from bladevib_ros.cli import main
    assert main(["calibrate", str(tmp_path / "missing"), "--board", "9x6", "--square-mm", "25"]) == 2
    assert "not found" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["calibrate", str(tmp_path / "empty"), "--board", "9x6", "--square-mm", "25"]) == 2
    assert "no images" in capsys.readouterr().err


def test_rational_polynomial_calibration():
    """A lens with a rational radial term: the 6-coefficient model rectifies like the truth, 2 do not."""
    truth = CameraModel(W, H, TRUTH.K, [0.3, -0.05, 0.0008, -0.0006, 0.0, 0.58, 0.0, 0.0], "rational_polynomial")
    renderer = BoardRenderer(truth)
    cal = Calibrator(BOARD)
    for i, (rvec, tvec) in enumerate(board_poses()):
        assert cal.add(f"view{i:02d}", renderer.render(rvec, tvec, seed=i))
    corners = np.vstack([v.corners for v in cal.views])
    expected = Rectifier(truth).undistort_points(corners)

    def rectified_error(k_coefficients):
        result = cal.calibrate(distortion_model="rational_polynomial", k_coefficients=k_coefficients)
        assert result.model.distortion_model == "rational_polynomial" and result.model.D.size == 8
        model = CameraModel(W, H, result.model.K, result.model.D, "rational_polynomial")  # P = K, as truth
        return result, float(np.max(np.hypot(*(Rectifier(model).undistort_points(corners) - expected).T)))

    result, err6 = rectified_error(6)
    assert np.allclose(np.diag(result.model.K)[:2], np.diag(truth.K)[:2], rtol=0.005)
    assert result.rms_px < 0.1 and err6 < 0.1
    assert rectified_error(2)[1] > 0.3


OPENCV_SAMPLES = Path("/usr/share/doc/opencv-doc/examples/data")  # Debian's opencv-doc


@pytest.mark.skipif(not (OPENCV_SAMPLES / "left01.jpg").is_file(), reason="apt-get install opencv-doc for left01-14.jpg")
def test_opencv_sample_chessboards_reach_opencvs_own_rms():
    """OpenCV's sample calibration (samples/python/calibrate.py, 5 px window) reaches 0.196 px on left01-14."""
    cal = Calibrator(Board(9, 6, 25.0))
    for path in sorted(OPENCV_SAMPLES.glob("left[01][0-9].jpg")):
        cal.add(path.name, cv2.imread(str(path), cv2.IMREAD_GRAYSCALE))
    result = cal.calibrate()
    assert result.views_used == 13 and result.rms_px <= 0.196, result.summary()

"""``bladevib track`` on an image folder and on a bag with a known shift and known rectification."""
import csv

import cv2
import numpy as np
import yaml

from bladevib_ros.cli import main
from bladevib_ros.io.bag import CAMERA_INFO_TOPIC, IMAGE_TOPIC, TYPESTORE, open_writer

from tracker_data import fork_frame, fourier_shift

T = TYPESTORE.types
KNOBS = [(305.0, 110.0), (365.0, 110.0)]
SHIFTS = [(0.0, 0.0), (0.35, -0.2), (1.1, 0.4), (-0.6, 0.75)]


def _points(path, xy):
    path.write_text(yaml.safe_dump({"points": [{"id": f"P{i + 1}", "x": x, "y": y, "size": 32}
                                               for i, (x, y) in enumerate(xy)]}))
    return path


def _read(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def _frames():
    img = fork_frame()
    return [np.clip(fourier_shift(img, *d) * 255, 0, 255).round().astype(np.uint8) for d in SHIFTS]


def test_image_folder(tmp_path):
    folder = tmp_path / "seq"
    (folder / "img").mkdir(parents=True)
    for i, f in enumerate(_frames()):
        cv2.imwrite(str(folder / "img" / f"{i + 1:04d}.png"), f)
    _points(folder / "points.yaml", KNOBS)
    out = tmp_path / "t.csv"
    assert main(["track", str(folder), "--fps", "50", "--out", str(out)]) == 0
    rows = _read(out)
    assert list(rows[0]) == ["t", "P1_x", "P1_y", "P1_scale", "P1_valid", "P1_conf",
                             "P2_x", "P2_y", "P2_scale", "P2_valid", "P2_conf"]
    assert [float(r["t"]) for r in rows] == [0.0, 0.02, 0.04, 0.06]
    for r, (dx, dy) in zip(rows, SHIFTS):
        assert abs(float(r["P1_x"]) - KNOBS[0][0] - dx) < 0.03 and abs(float(r["P2_y"]) - KNOBS[1][1] - dy) < 0.03
        assert r["P1_valid"] == "1" and abs(float(r["P2_scale"]) - 1) < 0.01
        assert 0.5 <= float(r["P1_conf"]) <= 1.0


def test_a_covered_point_has_empty_cells_and_comes_back(tmp_path, capsys):
    """A point covered in frames 3-5 is invalid there with empty coordinates and a confidence below 0.5,
    then valid again; ``--out`` into a folder that does not exist yet creates it."""
    folder = tmp_path / "seq"
    folder.mkdir()
    img = fork_frame()
    for k in range(9):
        f = fourier_shift(img, 0.3 * k, 0.0)
        if 3 <= k < 6:
            f[80:140, 275:335] = 0.4  # a flat occluder over P1
        cv2.imwrite(str(folder / f"{k:03d}.png"), np.clip(f * 255, 0, 255).round().astype(np.uint8))
    _points(folder / "points.yaml", KNOBS)
    out = tmp_path / "new" / "deeper" / "t.csv"
    assert main(["track", str(folder), "--fps", "30", "--out", str(out)]) == 0
    rows = _read(out)
    covered = [r for k, r in enumerate(rows) if 3 <= k < 6]
    assert all(r["P1_valid"] == "0" and r["P1_x"] == r["P1_y"] == r["P1_scale"] == "" for r in covered)
    assert all(float(r["P1_conf"]) < 0.5 for r in covered)
    assert all(r["P1_valid"] == "1" and abs(float(r["P1_x"]) - KNOBS[0][0] - 0.3 * k) < 0.05
               for k, r in enumerate(rows) if not 3 <= k < 6)
    assert all(r["P2_valid"] == "1" for r in rows)


def test_out_that_cannot_be_written_is_one_line(tmp_path, capsys):
    folder = tmp_path / "seq"
    folder.mkdir()
    for i, f in enumerate(_frames()[:2]):
        cv2.imwrite(str(folder / f"{i:03d}.png"), f)
    _points(folder / "points.yaml", KNOBS)
    (tmp_path / "file").write_text("")
    assert main(["track", str(folder), "--fps", "30", "--out", str(tmp_path / "file" / "t.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bladevib track: error: cannot write") and "Traceback" not in err[0]


def test_otb_box_and_missing_fps(tmp_path, capsys):
    folder = tmp_path / "otb"
    folder.mkdir()
    for i, f in enumerate(_frames()[:2]):
        cv2.imwrite(str(folder / f"{i + 1:04d}.jpg"), f, [cv2.IMWRITE_JPEG_QUALITY, 95])
    # OTB box: 1-based top-left x, y, w, h -> centre (305, 110) for a 32x32 box
    (folder / "groundtruth_rect.txt").write_text("290.5,95.5,32,32\n")
    out = tmp_path / "o.csv"
    assert main(["track", str(folder), "--fps", "10", "--out", str(out)]) == 0
    rows = _read(out)
    assert float(rows[0]["P1_x"]) == 305.0 and abs(float(rows[1]["P1_x"]) - 305.35) < 0.05
    assert main(["track", str(folder)]) == 2
    assert "--fps" in capsys.readouterr().err


def _write_bag(path, frames, cx_shift_px):
    """Distortion-free camera whose P moves the principal point: rectified = raw shifted by cx_shift_px."""
    h, w = frames[0].shape
    k = [400.0, 0, w / 2, 0, 400.0, h / 2, 0, 0, 1]
    p = [400.0, 0, w / 2 + cx_shift_px, 0, 0, 400.0, h / 2, 0, 0, 0, 1, 0]
    writer = open_writer(path)
    try:
        ci = writer.add_connection(CAMERA_INFO_TOPIC, "sensor_msgs/msg/CameraInfo", typestore=TYPESTORE)
        im = writer.add_connection(IMAGE_TOPIC, "sensor_msgs/msg/Image", typestore=TYPESTORE)
        for i, f in enumerate(frames):
            stamp = 1_700_000_000_000_000_000 + i * 20_000_000
            header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=stamp // 10**9,
                                                                                    nanosec=stamp % 10**9),
                                              frame_id="camera")
            roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
            info = T["sensor_msgs/msg/CameraInfo"](header=header, height=h, width=w, distortion_model="plumb_bob",
                                                   d=np.zeros(5), k=np.array(k), r=np.eye(3).ravel(), p=np.array(p),
                                                   binning_x=0, binning_y=0, roi=roi)
            img = T["sensor_msgs/msg/Image"](header=header, height=h, width=w, encoding="mono8", is_bigendian=0,
                                             step=w, data=f.ravel())
            writer.write(ci, stamp, TYPESTORE.serialize_cdr(info, "sensor_msgs/msg/CameraInfo"))
            writer.write(im, stamp, TYPESTORE.serialize_cdr(img, "sensor_msgs/msg/Image"))
    finally:
        writer.close()


def test_bag_is_rectified_before_tracking(tmp_path):
    bag = tmp_path / "bag"
    _write_bag(bag, _frames(), cx_shift_px=3.0)
    rect_knobs = [(x + 3.0, y) for x, y in KNOBS]
    _points(bag / "points.yaml", rect_knobs)
    out = tmp_path / "b.csv"
    assert main(["track", str(bag), "--out", str(out)]) == 0
    rows = _read(out)
    assert len(rows) == len(SHIFTS)
    assert abs(float(rows[1]["t"]) - 1_700_000_000.02) < 1e-6
    for r, (dx, dy) in zip(rows[1:], SHIFTS[1:]):
        # bilinear rectification of an integer shift keeps the texture: same sub-pixel accuracy
        assert abs(float(r["P1_x"]) - rect_knobs[0][0] - dx) < 0.03
        assert abs(float(r["P2_y"]) - rect_knobs[1][1] - dy) < 0.03
        assert r["P2_valid"] == "1"

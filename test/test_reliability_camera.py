"""Camera-side faults injected into the live undistort -> tracker pipeline (real DDS, one process).

Each test plays good frames of a simulated session (known track truth), injects
one fault, plays good frames again and checks: the nodes keep running (good
frames after the fault are tracked to truth), /diagnostics says what happened
(level + counter), and nothing before or after the fault is lost.
"""
import cv2
import numpy as np
import pytest

from faults import WARN, Pipeline, assert_tracks_match, corrupt_jpeg, garbage_jpeg, grey_of, raw_frame, session

pytestmark = pytest.mark.ros


@pytest.fixture
def pipe(ros_context):
    p = Pipeline(ros_context, session())
    try:
        yield p
    finally:
        p.close()


def start(p: Pipeline, n: int = 10) -> None:
    p.send_info()
    assert p.send_range(range(n)) == n


def assert_intact(p: Pipeline, indices, msgs=None) -> None:
    """Every good frame gave tracks, identical to a fault-free run over the same good frames."""
    assert_tracks_match(p, list(indices), msgs)


@pytest.mark.parametrize("damage", [corrupt_jpeg, garbage_jpeg, lambda d: b""], ids=["truncated", "garbage", "zero_size"])
def test_corrupt_jpeg(pipe, damage):
    p = pipe
    start(p)
    assert not p.send(p.frame(10, data=damage(bytes(p.frame(10).data))), expect_output=False)
    assert p.send_range(range(11, 20)) == 9
    status = p.wait_diag("undistort", "dropped_undecodable")
    assert status.level == WARN and "frame dropped" in status.message
    assert p.wait_diag("undistort", "frames_out", 19) and p.values("undistort")["frames_out"] == "19"
    assert_intact(p, [*range(10), *range(11, 20)])


@pytest.fixture
def raw_pipe(ros_context):
    p = Pipeline(ros_context, session(), params={"undistort": {"image_transport": "raw"}})
    try:
        yield p
    finally:
        p.close()


@pytest.mark.parametrize("fault", ["zero_size", "unknown_encoding", "wrong_encoding"])
def test_bad_raw_image(raw_pipe, fault):
    from sensor_msgs.msg import Image

    p = raw_pipe
    p.send_info()
    assert sum(p.send(raw_frame(p, i), raw=True) for i in range(10)) == 10
    if fault == "zero_size":
        bad, counter = Image(header=p.frame(10).header, height=0, width=0, encoding="mono8", step=0, data=b""), \
            "dropped_undecodable"
    elif fault == "unknown_encoding":
        bad, counter = raw_frame(p, 10, encoding="yuv422_yuy2_weird"), "dropped_bad_encoding"
    else:  # claims 16 bits per pixel over an 8-bit buffer: the size does not match
        bad, counter = raw_frame(p, 10, encoding="mono16"), "dropped_undecodable"
    assert not p.send(bad, expect_output=False, raw=True)
    assert sum(p.send(raw_frame(p, i), raw=True) for i in range(11, 20)) == 9
    status = p.wait_diag("undistort", counter)
    assert status.level == WARN and "frame dropped" in status.message
    assert_intact(p, [*range(10), *range(11, 20)])


def test_resolution_change_mid_stream(raw_pipe):
    """A half-size frame does not match the calibration: dropped and counted, tracking goes on."""
    p = raw_pipe
    p.send_info()
    assert sum(p.send(raw_frame(p, i), raw=True) for i in range(10)) == 10
    assert not p.send(raw_frame(p, 10, grey=cv2.resize(grey_of(p, 10), (320, 180))), expect_output=False, raw=True)
    assert sum(p.send(raw_frame(p, i), raw=True) for i in range(11, 20)) == 9
    status = p.wait_diag("undistort", "dropped_size_mismatch")
    assert status.level == WARN
    assert_intact(p, [*range(10), *range(11, 20)])


def send_before_camera_info(p: Pipeline, n: int = 14) -> None:
    for i in range(n):
        assert not p.send(p.frame(i), expect_output=False)
    status = p.wait_diag("undistort", "dropped_no_camera_info", n - 10)
    assert status.level == WARN and "camera_info" in status.message
    assert p.values("undistort")["pending_frames"] == "10"


def test_camera_info_missing_then_late(pipe):
    """14 frames before the first camera_info: the latest 10 (max_pending_frames) are held, the 4
    oldest dropped and counted; once it arrives, tracking goes on with every later frame."""
    p = pipe
    send_before_camera_info(p)
    p.send_info()
    p.spin_for(0.5)
    n = len(p.got.tracks)
    assert n >= 1
    assert p.send_range(range(14, 20)) == 6
    p.wait_diag("undistort", "frames_out", 16)


def test_camera_info_late_held_frames_reach_tracker(pipe):
    """The held frames must all be tracked once camera_info arrives (nothing computed is lost)."""
    p = pipe
    send_before_camera_info(p)
    p.send_info()
    p.spin_until(lambda: len(p.got.tracks) >= 10, 3.0, None)
    assert p.send_range(range(14, 20)) == 6
    assert_intact(p, range(4, 20))


def test_camera_info_changed(pipe):
    """A new calibration rebuilds the maps once (map_builds 2); frames keep flowing."""
    p = pipe
    start(p)
    from sensor_msgs.msg import CameraInfo

    changed = CameraInfo(**{f: getattr(p.info, f) for f in ("header", "height", "width", "distortion_model",
                                                            "d", "k", "r", "p", "binning_x", "binning_y", "roi")})
    d = np.array(changed.d, dtype=float)
    d[0] *= 1.0001  # a refined calibration: negligible change of the rectified image
    changed.d = d.tolist()
    p.send_info(changed)
    p.send_info(changed)  # repeated: no rebuild
    assert p.send_range(range(10, 20)) == 10
    p.wait_diag("undistort", "map_builds", 2)
    p.spin_for(1.1)
    assert p.values("undistort")["map_builds"] == "2"
    assert_tracks_match(p, range(20), tol_px=0.05)  # the refined calibration moves points by < 0.05 px


def test_frames_dropped_in_bursts(pipe):
    """Bursts of 5 and 15 missing frames: the tracker re-acquires (motion small), no point lost."""
    p = pipe
    start(p)
    idx = [*range(10, 20), *range(25, 40), *range(55, 70)]
    assert p.send_range(idx) == len(idx)
    assert_intact(p, [*range(10), *idx])


@pytest.mark.parametrize("n_before, late", [(10, 9), (20, 5)], ids=["duplicated", "backwards"])
def test_stamp_not_after_the_previous(pipe, n_before, late):
    """A late frame is dropped by the tracker and counted: frame 9 repeated after frame 9 (same stamp),
    or frame 5 after frame 19 (0.23 s back at 60 fps, less than restart_jump_s: not a replay restart)."""
    p = pipe
    start(p, n_before)
    assert not p.send(p.frame(late), timeout_s=0.5)  # undistort passes it on, the tracker drops it
    assert p.send_range(range(n_before, n_before + 10)) == 10
    p.wait_diag("tracker", "dropped_stamp_order")
    assert "not after the previous" in p.values("tracker")["last_problem"]
    assert_intact(p, range(n_before + 10))


def test_ten_second_gap(pipe):
    """Stamps jump 10 s forward (camera paused): frames after the gap are tracked, nothing dropped."""
    p = pipe
    start(p)
    gap_ns = 10_000_000_000
    for i in range(10, 20):
        assert p.send(p.frame(i, stamp_ns=p.stamp_ns(i) + gap_ns))
    assert len(p.got.tracks) == 20
    shifted = p.got.tracks[10:]
    for m in shifted:  # compare with the truth at the original stamp
        m.header.stamp.sec -= 10
    assert_intact(p, range(20))
    assert p.values("tracker").get("dropped_stamp_order") is None


def test_tracker_fault_level_reaches_diagnostics(pipe):
    """After a dropped (late) frame the tracker's status must show WARN, not only a counter."""
    p = pipe
    start(p)
    assert not p.send(p.frame(5), timeout_s=0.5)
    n = len(p.got.levels.get("tracker", []))
    assert p.send_range(range(10, 20)) == 10
    p.spin_for(1.2)
    assert WARN in p.got.levels["tracker"][n:]


def test_a_subscriber_with_incompatible_qos_is_reported_and_the_pipeline_goes_on(pipe):
    """A viewer subscribes camera/image_rect reliable + transient-local (the volatile publisher can never
    serve it): undistort says so on /diagnostics (WARN, incompatible_endpoints), frames go on to the tracker."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    p = pipe
    start(p)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    viewer = p.driver.create_subscription(Image, "camera/image_rect", lambda m: None, latched)
    assert p.send_range(range(10, 20)) == 10
    status = p.wait_diag("undistort", "incompatible_endpoints")
    assert status.level == WARN and status.message.startswith(
        "/camera/image_rect: the subscription of camera_driver has incompatible QoS, no messages pass")
    p.driver.destroy_subscription(viewer)
    assert p.send_range(range(20, 30)) == 10
    p.spin_until(lambda: p.values("undistort").get("incompatible_endpoints") == "0", 3.0)
    assert_intact(p, range(30))

"""Generated sessions: files per interfaces §1, readable by rosbags, mcap and pymavlink; deterministic."""
import hashlib
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from bladevib_ros.core.drift import DriftCompensator, DriftParams
from bladevib_ros.io.bag import CAMERA_INFO_TOPIC, COMPRESSED_TOPIC, SessionBag
from bladevib_ros.io.points import check_inside, load_points
from bladevib_ros.paths import config_dir
from bladevib_ros.sim.scene import SceneError, load_scene
from bladevib_ros.sim.session import generate_session
from tracker_data import SHARED_DATA

SMALL = dict(duration_s=2.0, fps=30.0, width=640, height=360)
LOG = SHARED_DATA / "flightlogs" / "ardupilot_copter33_pixhawk_cmac_log171.bin"


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "ideal"
    generate_session("ideal", out, **SMALL)
    return out


def _digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def test_same_seed_same_bytes_other_seed_differs(session_dir, tmp_path):
    generate_session("ideal", tmp_path / "ideal", **SMALL)  # same dir name: the mcap file is named after it
    assert _digest(tmp_path / "ideal") == _digest(session_dir)
    generate_session("ideal", tmp_path / "other" / "ideal", seed=99, **SMALL)
    other = _digest(tmp_path / "other" / "ideal")
    assert other["ground_truth.csv"] != _digest(session_dir)["ground_truth.csv"]


def test_interface_files(session_dir):
    names = {p.name for p in session_dir.iterdir()}
    assert {"metadata.yaml", "telemetry.tlog", "points.yaml", "ground_truth.csv", "scene.yaml", "track_truth.csv"} <= names
    cfg = load_points(session_dir / "points.yaml")
    check_inside(cfg, 640, 360)
    assert [p.id for p in cfg.blade] == ["P1", "P2", "P3", "P4", "P5"] and [p.id for p in cfg.fixed] == ["F1", "F2"]
    assert cfg.reference_length_mm == pytest.approx(3500.0)
    gt_header = (session_dir / "ground_truth.csv").read_text().splitlines()[0].split(",")
    assert gt_header == ["t"] + [f"P{i}_{a}_mm" for i in range(1, 6) for a in ("dx", "dy")]
    tt_header = (session_dir / "track_truth.csv").read_text().splitlines()[0].split(",")
    assert tt_header == ["t"] + [f"{p}_{a}" for p in cfg.ids for a in ("x", "y")]
    gt = np.loadtxt(session_dir / "ground_truth.csv", delimiter=",", skiprows=1)
    tt = np.loadtxt(session_dir / "track_truth.csv", delimiter=",", skiprows=1)
    assert np.all(gt[0, 1:] == 0) and np.array_equal(gt[:, 0], tt[:, 0])
    assert 1.69e9 < gt[0, 0] < 1.71e9  # Unix-epoch stamps
    np.testing.assert_allclose(tt[0, 1::2], [p.x for p in cfg.points], atol=1e-4)
    truth = yaml.safe_load((session_dir / "scene.yaml").read_text())
    assert [m["frequency_hz"] for m in truth["modes"]] == [2.58, 11.36]  # 30 fps: 22.3 Hz is above Nyquist
    assert truth["aliased_modes"] == [{"frequency_hz": 22.3, "apparent_hz": pytest.approx(7.7)}]
    for m in truth["modes"]:
        assert max(abs(v) for v in m["shape"].values()) == pytest.approx(1.0)
    assert truth["fps"] == 30.0 and truth["measure_axis"] == "x" and truth["frames_written"] == len(gt)


def test_bag_readable_by_rosbags(session_dir):
    gt = np.loadtxt(session_dir / "ground_truth.csv", delimiter=",", skiprows=1)
    with SessionBag(session_dir) as bag:
        assert bag.topics[COMPRESSED_TOPIC] == "sensor_msgs/msg/CompressedImage"
        info = bag.camera_info()
        frames = list(bag.frames())
    assert info.distortion_model == "plumb_bob" and len(info.d) == 5
    assert np.allclose(np.reshape(info.r, (3, 3)), np.eye(3)) and np.allclose(np.reshape(info.p, (3, 4))[:, :3], np.reshape(info.k, (3, 3)))
    assert (info.width, info.height) == (640, 360)
    assert len(frames) == len(gt) and frames[0].mono8.shape == (360, 640)
    np.testing.assert_allclose([f.stamp_ns / 1e9 for f in frames], gt[:, 0], atol=1e-9, rtol=0)


def test_bag_readable_by_official_mcap_reader(session_dir):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (mcap_file,) = session_dir.glob("*.mcap")
    counts, stamps = {}, []
    with open(mcap_file, "rb") as fh:
        for _, channel, message, msg in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == COMPRESSED_TOPIC:
                assert msg.format == "jpeg" and bytes(msg.data[:2]) == b"\xff\xd8"
                stamps.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
                assert message.log_time > stamps[-1]  # received after capture
    gt = np.loadtxt(session_dir / "ground_truth.csv", delimiter=",", skiprows=1)
    assert counts == {COMPRESSED_TOPIC: len(gt), CAMERA_INFO_TOPIC: len(gt)}
    np.testing.assert_allclose(np.array(stamps) / 1e9, gt[:, 0], atol=1e-9, rtol=0)


def test_tlog_readable_by_pymavlink_with_rates(session_dir):
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    scene = load_scene("ideal", **SMALL)
    conn = mavutil.mavlink_connection(str(session_dir / "telemetry.tlog"))
    seen: dict[str, list] = {}
    while (m := conn.recv_match()) is not None:
        if m.get_type() != "BAD_DATA":
            seen.setdefault(m.get_type(), []).append(m)
    assert conn.WIRE_PROTOCOL_VERSION == "2.0"
    span_s = SMALL["duration_s"] + 1.0  # the stream covers 0.5 s either side of the video
    for kind, rate in scene["telemetry"]["rates_hz"].items():
        n = len(seen[kind])
        expected = rate * span_s * (2 if kind == "HEARTBEAT" else 1)  # autopilot + gimbal heartbeats
        assert abs(n - expected) <= 1 + 0.05 * expected, (kind, n, expected)
    att = seen["ATTITUDE"]
    recv_s = np.array([m._timestamp for m in att])  # the tlog's 8-byte receive time
    t0 = scene["t0_unix_s"]
    assert t0 - 0.5 < recv_s[0] < t0 and np.all(np.diff(recv_s) > 0)
    boot_s = np.array([m.time_boot_ms for m in att]) / 1e3
    tel = scene["telemetry"]
    lag = recv_s - (boot_s / (1 + tel["clock_drift_ppm"] * 1e-6) - tel["boot_offset_s"] + t0)
    assert tel["latency_s"] - 0.002 < np.median(lag) < tel["latency_s"] + 0.01  # on the drifting boot clock
    assert all(m.get_srcComponent() == 154 for m in seen["GIMBAL_DEVICE_ATTITUDE_STATUS"])
    rng = np.array([m.current_distance for m in seen["DISTANCE_SENSOR"]]) / 100
    assert np.all(np.abs(rng - scene["stand_off_m"]) < 1.0)


def test_bad_scene_is_a_one_line_input_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: ideal\nblade: {colour: red}\n")
    with pytest.raises(SceneError, match="unknown scene key blade.'colour'"):
        load_scene(bad)
    with pytest.raises(SceneError):
        load_scene("ideal", measure_axis="z")


def test_ensure_session_caches(tmp_path, monkeypatch):
    monkeypatch.setenv("BLADEVIB_CACHE", str(tmp_path))
    from bladevib_ros.sim import ensure_session

    first = ensure_session("ideal", duration_s=1.0, fps=20.0, width=320, height=180)
    mtime = (first / "scene.yaml").stat().st_mtime_ns
    again = ensure_session("ideal", duration_s=1.0, fps=20.0, width=320, height=180)
    assert again == first and (again / "scene.yaml").stat().st_mtime_ns == mtime
    assert first.parent == tmp_path / "sessions"
    other = ensure_session("ideal", duration_s=1.0, fps=20.0, width=320, height=180, seed=3)
    assert other != first


@pytest.mark.parametrize("name", ["ideal", "illumination", "complex_background", "far", "ambient",
                                  "hard_mounted", "free_decay", "flapwise", "demo"])
def test_bundled_scenes_keep_every_template_in_view(name):
    from bladevib_ros.sim.session import Session

    scene = load_scene(name)
    assert scene["name"] == name and 20 <= scene["duration_s"] <= 60
    ses = Session(scene, supersample=1)
    t_s, _ = ses.frame_times()
    px = ses.track_truth(t_s)
    nb = len(ses.blade_ids)
    half = np.array([scene["points"]["blade_size_px"]] * nb + [scene["points"]["fixed_size_px"]] * (px.shape[1] - nb)) / 2
    assert np.all(px[..., 0] - half >= 0) and np.all(px[..., 0] + half <= scene["width"] - 1)
    assert np.all(px[..., 1] - half >= 0) and np.all(px[..., 1] + half <= scene["height"] - 1)


@pytest.mark.skipif(not LOG.is_file(), reason="real hover log not available")
def test_stored_hover_spectra_come_from_the_real_log():
    from bladevib_ros.sim.drift import fit_hover_log
    from bladevib_ros.sim.scene import HOVER_SPECTRA

    fitted = fit_hover_log(LOG)
    for name, spec in fitted.items():
        for key, value in spec.to_dict().items():
            assert HOVER_SPECTRA[name][key] == pytest.approx(value, rel=1e-3, abs=1e-5), (name, key)


def test_tlog_telemetry_agrees_with_the_true_camera_motion(session_dir):
    """Through the project's tlog reader (mavros frames), telemetry gives the true camera pose up to bias/noise."""
    from bladevib_ros.io.tlog import read_tlog_telemetry
    from bladevib_ros.sim.session import Session

    samples = read_tlog_telemetry(session_dir / "telemetry.tlog")
    scene = load_scene("ideal", **SMALL)
    ses = Session(scene, supersample=1)
    t0_ns = int(scene["t0_unix_s"] * 1e9)
    comp = DriftCompensator(load_points(session_dir / "points.yaml"), ses.camera, DriftParams())
    for s in samples:
        comp.add_telemetry(s)
    stamps = np.array([s.stamp_ns for s in samples if s.gimbal_orientation is not None][5:-5])
    r_tel, ok = comp.camera_attitude(stamps)  # ENU <- optical: vehicle heading + horizon-referenced gimbal
    assert ok.all()
    _, r_w_cam = ses.platform.camera_pose((stamps - t0_ns) / 1e9)
    enu_ned = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1.0]])
    r_true = enu_ned @ ses.platform.r_ned_w @ r_w_cam
    cos = (np.einsum("nji,nji->n", r_tel, r_true) - 1) / 2
    errs = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    bias = np.linalg.norm(scene["telemetry"]["attitude_bias_deg"])
    print(f"camera attitude from telemetry vs truth: median {np.median(errs):.3f} deg (bias {bias:.3f})")
    assert len(errs) > 20 and np.median(errs) < bias + 0.1, np.median(errs)
    pos = np.array([s.position_m for s in samples if s.position_m is not None])
    true_ned = ses.platform.p0_ned
    assert np.all(np.abs(pos - [true_ned[1], true_ned[0], -true_ned[2]]).max(axis=0) < 1.5)


def test_simulate_command(tmp_path, capsys):
    from bladevib_ros.cli import main

    out = tmp_path / "s"
    assert main(["simulate", "ideal", str(out), "--duration", "0.3", "--fps", "10", "--seed", "4", "--quiet"]) == 0
    assert "3 frames" in capsys.readouterr().out
    doc = yaml.safe_load((out / "scene.yaml").read_text())
    assert doc["scene"]["seed"] == 4 and doc["frames_written"] == 3
    assert main(["simulate", str(tmp_path / "missing.yaml"), str(tmp_path / "t"), "--quiet"]) == 2
    assert "scene file not found" in capsys.readouterr().err
    assert main(["simulate", "ideal", str(out), "--quiet"]) == 2  # never overwrites a session
    lite = tmp_path / "lite"
    assert main(["simulate", "ideal", str(lite), "--duration", "0.3", "--fps", "10", "--seed", "4", "--storage", "sqlite3", "--quiet"]) == 0
    assert list(lite.glob("*.db3"))
    with SessionBag(lite) as bag, SessionBag(out) as ref:
        a, b = list(bag.frames()), list(ref.frames())
    assert [f.stamp_ns for f in a] == [f.stamp_ns for f in b] and all(np.array_equal(x.mono8, y.mono8) for x, y in zip(a, b))


@pytest.mark.slow
def test_a_sixty_second_720p_session_renders_every_frame(tmp_path):
    """No wall-clock bound here: this machine's speed varies 2x within minutes (the same code rendered it in
    under 180 s in one CI run and in 202 s in the next); the render time is printed."""
    summary = generate_session("ambient", tmp_path / "ambient", duration_s=60.0, fps=60.0)
    print(f"60 s 720p 60 fps session: {summary['total_s']:.1f} s, {summary['frames']} frames")
    assert summary["frames"] > 3500


@pytest.mark.parametrize("scene", sorted(p.stem for p in (config_dir() / "scenes").glob("*.yaml")))
def test_every_scene_file_loads_and_its_points_start_inside_the_image(scene):
    from bladevib_ros.sim.session import Session

    ses = Session(load_scene(scene))
    xy = ses.track_truth(np.array([0.0]))[0]
    margin = 24  # half the tracker's largest template side (48 px)
    assert (xy[:, 0] > margin).all() and (xy[:, 0] < ses.camera.width - margin).all(), xy
    assert (xy[:, 1] > margin).all() and (xy[:, 1] < ses.camera.height - margin).all(), xy

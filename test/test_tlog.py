"""tlog reading: the real-format ArduPilot SITL log, synthetic logs with known clocks, corruption."""
import math
import struct
from pathlib import Path

import numpy as np
import pytest

from bladevib_ros.core import frames
from bladevib_ros.io.mavlink_dialect import mavlink
from bladevib_ros.io.tlog import TlogError, TlogRecord, iter_tlog, load_tlog_telemetry, read_tlog_telemetry, write_tlog
from tracker_data import SHARED_DATA

SITL = SHARED_DATA / "flightlogs" / "sitl_arduplane_quadplane_vtol.tlog"
UNIX0_US = 1_760_000_000_000_000


def write_synthetic(path, *, offset_us=UNIX0_US - 500_000_000, latency_min_us=4000, skew_ppm=30.0, reboot_at_s=None,
                    duration_s=40.0, seed=0):
    """50 Hz ATTITUDE + 10 Hz LOCAL_POSITION_NED + gimbal (component 154), truth returned per message."""
    rng = np.random.default_rng(seed)
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    gimbal = mavlink.MAVLink(None, srcSystem=1, srcComponent=154)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    truth = []  # (true sample time on the image clock, us)
    with open(path, "wb") as fh:
        def rec(t_us, pkt):
            fh.write(struct.pack(">Q", t_us) + pkt)

        boot_unix_us = offset_us
        for k in range(int(duration_s * 50)):
            t_us = UNIX0_US + k * 20_000  # sample instant on the image clock
            if reboot_at_s is not None and k == int(reboot_at_s * 50):
                boot_unix_us = t_us - 3_000_000  # rebooted 3 s ago
            boot_ms = int((t_us - boot_unix_us) * (1 + skew_ppm * 1e-6)) // 1000
            sample_us = boot_unix_us + boot_ms * 1000 / (1 + skew_ppm * 1e-6)  # the instant boot_ms denotes
            recv = int(t_us + latency_min_us + rng.exponential(3000))
            if k == 0:
                rec(recv - 100, ap.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                    0, 0, 4).pack(ap))
            rec(recv, ap.attitude_encode(boot_ms, 0.1, 0.0, 0.5, 0, 0, 0).pack(ap))
            truth.append(("ATTITUDE", sample_us))
            if k % 5 == 0:
                rec(recv + 50, ap.local_position_ned_encode(boot_ms, 1.0, 2.0, -20.0, 0, 0, 0).pack(ap))
                truth.append(("LOCAL_POSITION_NED", sample_us))
                x, y, z, w = frames.quaternion_from_rpy(0.0, -0.5, 0.0)
                rec(recv + 80, gimbal.gimbal_device_attitude_status_encode(
                    0, 0, boot_ms, mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME, [w, x, y, z],
                    0, 0, 0, 0).pack(gimbal))
                truth.append(("GIMBAL", sample_us))
            if k % 50 == 0:  # a GCS on the same link
                rec(recv + 90, gcs.attitude_encode(1, 1.0, 1.0, 1.0, 0, 0, 0).pack(gcs))
    return truth


def test_sitl_tlog_into_samples():
    r = load_tlog_telemetry(SITL)
    assert r.vehicle == (1, 1)
    assert r.stats.records == 23894 and r.stats.crc_errors == 0 and r.stats.garbage_bytes == 0
    n_att, n_pos = r.stats.types["ATTITUDE"], r.stats.types["LOCAL_POSITION_NED"]
    assert len([s for s in r.samples if s.orientation is not None]) == n_att
    assert len([s for s in r.samples if s.position_m is not None]) == n_pos
    stamps = np.array([s.stamp_ns for s in r.samples])
    assert np.all(np.diff(stamps) >= 0)
    recv = [rec.recv_ns for rec in iter_tlog(SITL)]
    assert recv[0] - 10e9 < stamps[0] and stamps[-1] <= recv[-1]  # on the recording clock
    # first ATTITUDE: roll -0.02465, pitch 0.00252, yaw 2.45003 (NED) -> ENU (r, -p, pi/2 - y)
    first = next(s for s in r.samples if s.orientation is not None)
    np.testing.assert_allclose(frames.rpy_from_quaternion(first.orientation),
                               (-0.024653663858771324, -0.002518675522878766, math.pi / 2 - 2.4500322341918945),
                               atol=1e-6)
    first_pos = next(s for s in r.samples if s.position_m is not None)
    np.testing.assert_allclose(first_pos.position_m, (-31.700468063354492, 62.60572052001953, 6.750011920928955))


def test_synthetic_clock_mapping(tmp_path):
    path = tmp_path / "s.tlog"
    truth = write_synthetic(path)
    r = load_tlog_telemetry(path)
    assert r.stats.foreign == 40  # the GCS's packets
    got = {"ATTITUDE": [], "LOCAL_POSITION_NED": [], "GIMBAL": []}
    for s in r.samples:
        key = "ATTITUDE" if s.orientation is not None else "LOCAL_POSITION_NED" if s.position_m else "GIMBAL"
        got[key].append(s.stamp_ns)
    for key in got:
        true_ns = np.array([t for k, t in truth if k == key]) * 1000
        err_ms = (np.array(got[key]) - true_ns) / 1e6
        # the envelope leaves the minimum latency (4 ms) as bias; skew and ms truncation add < 1 ms
        assert np.all(err_ms > 3.0) and np.all(err_ms < 5.5), key
    g = next(s for s in r.samples if s.gimbal_orientation is not None)
    # gimbal 0.5 rad below the horizon (the vehicle's 0.1 rad roll does not enter): forward in the level frame
    assert g.gimbal_frame == "base_stabilized"
    np.testing.assert_allclose(frames.quat_rotate(g.gimbal_orientation, (1, 0, 0)), (math.cos(0.5), 0.0, -math.sin(0.5)),
                               atol=1e-6)


def test_reboot_in_log(tmp_path):
    path = tmp_path / "reboot.tlog"
    truth = write_synthetic(path, reboot_at_s=20.0, duration_s=30.0)
    r = load_tlog_telemetry(path)
    assert r.stats.reboots == 1
    att = np.array([s.stamp_ns for s in r.samples if s.orientation is not None])
    true_ns = np.array([t for k, t in truth if k == "ATTITUDE"]) * 1000
    err_ms = (att - true_ns) / 1e6
    assert np.all(err_ms > 3.0) and np.all(err_ms < 5.5)


def test_corruption_is_survived_and_counted(tmp_path):
    clean = tmp_path / "clean.tlog"
    write_synthetic(clean, duration_s=5.0)
    data = bytearray(clean.read_bytes())
    n_clean = len(list(iter_tlog(clean)))
    # 1) garbage inserted between two records, 2) a CRC byte flipped, 3) the last record cut in half
    first_len = 8 + 10 + data[9] + 2
    second_at = first_len
    second_len = 8 + 10 + data[second_at + 9] + 2
    data[second_at + second_len - 1] ^= 0xFF  # CRC of record 2
    data[second_at + second_len:second_at + second_len] = b"\xfe\xfd\x00garbage" * 4
    data = data[:-15]
    bad = tmp_path / "bad.tlog"
    bad.write_bytes(bytes(data))
    from bladevib_ros.io.tlog import TlogStats
    stats = TlogStats()
    recs = list(iter_tlog(bad, stats))
    assert len(recs) == n_clean - 2  # the corrupted and the truncated record
    assert stats.crc_errors == 1 and stats.truncated == 1 and stats.garbage_bytes >= 36
    assert len(read_tlog_telemetry(bad)) > 0


def test_not_a_tlog(tmp_path):
    p = tmp_path / "x.tlog"
    p.write_bytes(b"hello world, not mavlink" * 10)
    with pytest.raises(TlogError):
        read_tlog_telemetry(p)
    with pytest.raises(TlogError):
        read_tlog_telemetry(tmp_path / "missing.tlog")


def test_simulator_session_tlog():
    sim = pytest.importorskip("bladevib_ros.sim")
    try:
        bag = sim.ensure_session("ideal", duration_s=5)
    except Exception as exc:  # the simulator is another piece of work; its failure is not this test's
        pytest.skip(f"simulator unavailable: {exc}")
    r = load_tlog_telemetry(Path(bag) / "telemetry.tlog")
    assert r.vehicle == (1, 1) and r.stats.crc_errors == 0
    kinds = {k for s in r.samples for k in ("orientation", "position_m", "range_m") if getattr(s, k) is not None}
    assert kinds == {"orientation", "position_m", "range_m"}
    stamps = np.array([s.stamp_ns for s in r.samples]) * 1e-9
    assert stamps[-1] - stamps[0] == pytest.approx(6.0, abs=0.5)  # the session +- 0.5 s margin


@pytest.mark.skipif(not (SHARED_DATA / "flightlogs" / "sitl_arduplane_quadplane_vtol.tlog").is_file(), reason="no shared data")
def test_written_records_read_back_and_retimed_ones_move_every_sample(tmp_path):
    src = SHARED_DATA / "flightlogs" / "sitl_arduplane_quadplane_vtol.tlog"
    records = list(iter_tlog(src))
    write_tlog(tmp_path / "same.tlog", records)
    assert (tmp_path / "same.tlog").read_bytes() == src.read_bytes()
    write_tlog(tmp_path / "late.tlog", [TlogRecord(r.recv_ns + 2_000_000_000, r.msg) for r in records])
    before, after = read_tlog_telemetry(src), read_tlog_telemetry(tmp_path / "late.tlog")
    assert len(after) == len(before) > 0
    assert {b.stamp_ns - a.stamp_ns for a, b in zip(before, after)} == {2_000_000_000}

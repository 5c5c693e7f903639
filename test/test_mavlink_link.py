"""The live link against the simulated autopilot over loopback UDP (real MAVLink 2 packets)."""
import socket
import time

import numpy as np
import pytest

from bladevib_ros.core import frames
from bladevib_ros.io.mavlink_link import LinkConfig, MavlinkLink, load_signing_key, parse_rates, LinkConfigError
from fake_autopilot import TRUTH_RANGE_CM, FakeAutopilot, truth_position_ned

RATES = {"ATTITUDE": 50.0, "LOCAL_POSITION_NED": 30.0, "DISTANCE_SENSOR": 10.0, "GIMBAL_DEVICE_ATTITUDE_STATUS": 10.0}


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def pair(request, tmp_path):
    """A started link and autopilot; ``request.param`` holds keyword overrides for both."""
    opts = getattr(request, "param", {})
    port = free_udp_port()
    link_opts = dict(opts.get("link", {}))
    if link_opts.pop("record", False):
        link_opts["tlog_path"] = str(tmp_path / "live.tlog")
    cfg = LinkConfig(f"udpin:127.0.0.1:{port}", rates_hz=dict(RATES), **link_opts)
    link = MavlinkLink(cfg)
    link.start()
    ap = FakeAutopilot(port, **opts.get("autopilot", {})).start()
    try:
        yield link, ap
    finally:
        ap.close()
        link.close()


def wait_for(pred, timeout_s):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.05)
    return False


def offset_error_ns(link, ap) -> float:
    now = time.time_ns()
    b = ap.boot_ns_at(now)
    return link.boot_clock.to_host_ns(b) - ap.host_ns_at(b)


def test_rates_time_offset_and_values(pair):
    link, ap = pair
    assert wait_for(lambda: link.status().state == "connected", 3)
    assert wait_for(lambda: all(s == "accepted" for s in link.status().streams.values()), 3)
    time.sleep(2.5)  # a full rate window after the requests
    st = link.status()
    for name, hz in RATES.items():
        assert st.achieved_hz[name] == pytest.approx(hz, rel=0.2), name
    assert st.time_source == "timesync" and st.rtt_ms < 10
    errors = []
    for _ in range(10):
        errors.append(offset_error_ns(link, ap))
        time.sleep(0.1)
    assert max(abs(e) for e in errors) < 1e6  # < 1 ms with a 50 ppm skew and a 1234 s offset
    samples = link.drain()
    now = time.time_ns()
    pos = [s for s in samples if s.position_m is not None][-20:]
    for s in pos:
        assert now - 3e9 < s.stamp_ns < now + 1e6
        t_s = (ap.boot_ns_at(s.stamp_ns) // 1_000_000) / 1000.0
        np.testing.assert_allclose(s.position_m, frames.position_ned_to_enu(*truth_position_ned(t_s)), atol=1e-3)
    assert all(s.range_m == pytest.approx(TRUTH_RANGE_CM / 100) for s in samples if s.range_m is not None)
    assert any(s.gimbal_orientation is not None for s in samples)
    assert st.counters.get("foreign", 0) == 0 and st.counters.get("garbage", 0) == 0
    # we announced ourselves as an onboard computer
    assert ap.received.get("HEARTBEAT", 0) >= 1 and ap.received.get("TIMESYNC", 0) > 10


@pytest.mark.parametrize("pair", [{"autopilot": {"support_interval": False}}], indirect=True)
def test_fallback_to_request_data_stream(pair):
    link, ap = pair
    assert wait_for(lambda: all(s == "fallback" for s in link.status().streams.values()), 4)
    time.sleep(2.2)
    st = link.status()
    assert st.counters["interval_refused"] == len(RATES)
    for name, hz in RATES.items():
        assert st.achieved_hz[name] == pytest.approx(hz, rel=0.25), name


KEY = bytes(range(32))


@pytest.mark.parametrize("pair", [{"link": {"signing_key": KEY}, "autopilot": {"signing_key": KEY}}], indirect=True)
def test_injected_faults_are_counted_and_rejected(pair):
    link, ap = pair
    assert wait_for(lambda: link.status().state == "connected", 3)
    time.sleep(0.5)
    link.drain()
    injected = [b"\x00\x01garbage\x02" * 3, ap.bad_crc_packet(), ap.foreign_packet(7, 1), ap.foreign_packet(1, 42),
                ap.unsigned_packet(), ap.signed_packet(bytes(32))]
    for data in injected:
        ap.send_raw(data)
    ap.send_nan_attitude()
    time.sleep(0.5)
    st = link.status()
    assert st.counters["nan"] == 1
    assert st.counters["garbage"] >= 1
    assert st.counters["crc_errors"] == 1
    assert st.counters["foreign"] == 2
    assert st.counters["signature_errors"] == 2  # unsigned + wrongly signed
    assert st.state == "connected" and st.counters["received"] > 20  # the signed stream goes on
    # none of the injected attitudes (roll 3.0, pitch 1.0) got through
    bad = frames.attitude_euler_to_enu_flu(3.0, 1.0, 0.0)
    for s in link.drain():
        if s.orientation is not None:
            assert abs(abs(np.dot(s.orientation, bad)) - 1) > 1e-3


def test_rangefinder_of_another_component_of_the_vehicle_is_used(pair):
    """A DISTANCE_SENSOR from the companion computer (component 194, its own boot clock) is the vehicle's
    range, not a foreign message; an ATTITUDE from that component still is foreign."""
    from pymavlink.dialects.v20 import common as mavlink

    link, ap = pair
    assert wait_for(lambda: link.status().state == "connected", 3)
    link.drain()
    mav = mavlink.MAVLink(None, srcSystem=ap.system, srcComponent=194)
    boot_ns = time.monotonic_ns() - 77_000_000_000  # booted 77 s ago, unlike the autopilot
    sent = []
    for _ in range(5):
        sent.append(time.time_ns())
        ap.send_raw(mav.distance_sensor_encode((time.monotonic_ns() - boot_ns) // 1_000_000, 20, 4000, 777,
                                               mavlink.MAV_DISTANCE_SENSOR_LASER, 0,
                                               mavlink.MAV_SENSOR_ROTATION_NONE, 0).pack(mav))
        time.sleep(0.05)
    ap.send_raw(mav.attitude_encode(1, 3.0, 1.0, 0.0, 0, 0, 0).pack(mav))
    time.sleep(0.3)
    ours = [s for s in link.drain() if s.range_m is not None and s.range_m == pytest.approx(7.77)]
    assert len(ours) == 5
    assert all(abs(s.stamp_ns - t) < 50e6 for s, t in zip(ours, sent))  # on the host clock
    assert link.status().counters.get("foreign", 0) == 1


def test_rangefinder_of_another_component_in_a_tlog_is_used(tmp_path):
    """The same offline: a tlog's DISTANCE_SENSOR from component 194 gives the range samples."""
    import struct

    from pymavlink.dialects.v20 import common as mavlink

    from bladevib_ros.io.tlog import load_tlog_telemetry

    autopilot, companion = (mavlink.MAVLink(None, srcSystem=1, srcComponent=c) for c in (1, 194))
    t0_us = 1_700_000_000_000_000
    with open(tmp_path / "t.tlog", "wb") as f:
        for i in range(50):  # 5 s at 10 Hz
            t_us = t0_us + i * 100_000
            packets = [(autopilot, autopilot.attitude_encode(20_000 + i * 100, 0.01, 0.02, 0.3, 0, 0, 0)),
                       (companion, companion.distance_sensor_encode(900_000 + i * 100, 20, 4000, 777,
                                                                    mavlink.MAV_DISTANCE_SENSOR_LASER, 0,
                                                                    mavlink.MAV_SENSOR_ROTATION_NONE, 0))]
            if i % 10 == 0:
                packets.insert(0, (autopilot, autopilot.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR,
                                                                         mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)))
            for sender, m in packets:
                f.write(struct.pack(">Q", t_us) + m.pack(sender))
    tel = load_tlog_telemetry(tmp_path / "t.tlog")
    assert tel.vehicle == (1, 1)
    ranges = [s for s in tel.samples if s.range_m is not None]
    assert len(ranges) == 50 and all(s.range_m == pytest.approx(7.77) for s in ranges)
    assert tel.stats.foreign == 0
    # on the image clock despite the companion's own boot time
    assert abs(ranges[0].stamp_ns - t0_us * 1000) < 20e6


def test_truncated_datagram_costs_at_most_the_next_packet(pair):
    link, ap = pair
    assert wait_for(lambda: link.status().state == "connected", 3)
    before = link.status().counters.get("received", 0)
    ap.send_raw(ap.unsigned_packet()[:12])  # a packet cut short
    time.sleep(0.5)
    st = link.status()
    assert st.state == "connected" and st.counters["received"] > before + 20
    assert st.counters.get("crc_errors", 0) + st.counters.get("garbage", 0) >= 1


@pytest.mark.parametrize("pair", [{"link": {"target_system": 0, "target_component": 0},
                                   "autopilot": {"system": 7}}], indirect=True)
def test_locks_onto_the_first_vehicle_heard(pair):
    link, ap = pair
    assert wait_for(lambda: link.status().state == "connected", 3)
    ap.send_raw(ap.foreign_packet(8, 1))
    time.sleep(0.3)
    st = link.status()
    assert st.target == (7, 1) and st.counters["foreign"] == 1


@pytest.mark.parametrize("pair", [{"link": {"link_timeout_s": 1.0}}], indirect=True)
def test_link_drop_and_recovery(pair):
    link, ap = pair
    assert wait_for(lambda: link.status().state == "connected", 3)
    ap.go_silent(2.5)
    assert wait_for(lambda: link.status().state == "lost", 2.5)
    link.drain()
    assert wait_for(lambda: link.status().state == "connected", 3.5)
    st = link.status()
    assert st.counters["link_losses"] == 1 and st.counters["reconnects"] == 1
    assert wait_for(lambda: any(s.orientation is not None for s in link.drain()), 2)


def test_reboot_detected_and_streams_restored(pair):
    link, ap = pair
    assert wait_for(lambda: link.status().time_source == "timesync", 4)
    ap.reboot()  # boot clock back to zero, requested intervals forgotten
    assert wait_for(lambda: link.status().reboots >= 1, 2)
    assert wait_for(lambda: all(s == "accepted" for s in link.status().streams.values()), 3)
    assert wait_for(lambda: link.status().time_source == "timesync", 3)
    time.sleep(0.5)
    assert abs(offset_error_ns(link, ap)) < 1e6
    assert ap.rates_hz.keys() == RATES.keys()
    assert link.status().reboots == 1


def test_signing_key_file_and_rates_parsing(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexfile = tmp_path / "hex.key"
    hexfile.write_text(KEY.hex() + "\n")
    phrase = tmp_path / "phrase.key"
    phrase.write_text("blade inspection\n")
    assert load_signing_key(raw) == KEY == load_signing_key(hexfile)
    assert len(load_signing_key(phrase)) == 32
    with pytest.raises(LinkConfigError):
        load_signing_key(tmp_path / "missing.key")
    assert parse_rates(["attitude:50", "DISTANCE_SENSOR:10"]) == {"ATTITUDE": 50.0, "DISTANCE_SENSOR": 10.0}
    for bad in (["NOT_A_MESSAGE:5"], ["ATTITUDE"], ["ATTITUDE:x"], ["ATTITUDE:0"]):
        with pytest.raises(LinkConfigError):
            parse_rates(bad)


def test_unreachable_connection_is_counted_not_raised():
    link = MavlinkLink(LinkConfig("tcp:127.0.0.1:1", rates_hz={}))
    link.start()
    try:
        assert wait_for(lambda: link.status().counters.get("open_errors", 0) >= 1, 2)
        assert link.status().state == "opening" and "cannot open" in link.status().last_error
    finally:
        link.close()


def test_tcp_peer_closing_is_reconnected():
    """An autopilot on TCP (e.g. SITL's tcp:5760) that drops the connection and comes back."""
    from bladevib_ros.io.mavlink_dialect import mavlink

    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    server.settimeout(3.0)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    heartbeat = mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)
    link = MavlinkLink(LinkConfig(f"tcp:127.0.0.1:{server.getsockname()[1]}", rates_hz={}))
    link.start()
    try:
        for attempt in range(2):
            peer, _ = server.accept()
            peer.sendall(heartbeat.pack(mav))
            assert wait_for(lambda: link.status().counters.get("received", 0) >= attempt + 1, 2)
            peer.close()
        assert wait_for(lambda: link.status().counters.get("io_errors", 0) >= 1, 2)
        assert "peer" in link.status().last_error  # closed (EOF) or reset, depending on timing
    finally:
        link.close()
        server.close()


@pytest.mark.parametrize("pair", [{"link": {"record": True}}], indirect=True)
def test_recorded_tlog_replays_to_the_live_stamps(pair):
    """The tlog the link writes gives the same samples; its envelope stamps agree with TIMESYNC's."""
    from bladevib_ros.io.tlog import load_tlog_telemetry

    link, ap = pair
    assert wait_for(lambda: link.status().time_source == "timesync", 4)
    link.drain()  # stamps from before TIMESYNC converged used the live (trailing) envelope
    time.sleep(1.5)
    live = {s.orientation: s.stamp_ns for s in link.drain() if s.orientation is not None}
    link.close()
    replay = load_tlog_telemetry(link.config.tlog_path)
    assert replay.vehicle == (1, 1) and replay.stats.crc_errors == 0
    diffs = [s.stamp_ns - live[s.orientation] for s in replay.samples if s.orientation in live]
    assert len(diffs) > 40
    # envelope = offset + minimum loopback latency; TIMESYNC = offset: they agree within 1 ms
    assert np.max(np.abs(diffs)) < 1e6

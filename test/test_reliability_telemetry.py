"""Telemetry faults injected into the live mavlink_bridge (real MAVLink 2 over loopback UDP, real DDS).

The fake autopilot streams a known hover (roll within 0.05 rad, 30 m up). The
injected bad packets carry roll = 3 rad, so any of them reaching a topic would
show. Each test checks: the bridge keeps publishing correct values after the
fault, /diagnostics has the counter and the level, nothing bad was published.
"""
import math
import time

import numpy as np
import pytest

from bladevib_ros.core.frames import rpy_from_quaternion
from bladevib_ros.nodes.telemetry_msgs import IMU_TOPIC, POSE_TOPIC, msg_to_telemetry
from fake_autopilot import FakeAutopilot
from faults import ERROR, WARN
from test_mavlink_node import free_udp_port, make, spin

pytestmark = pytest.mark.ros

KEY = bytes(range(32))


class Bridge:
    """mavlink_bridge + listener + fake autopilot, connected."""

    def __init__(self, ctx, ap_kwargs=None, autopilot=FakeAutopilot, **params):
        self.port = free_udp_port()
        self.node, self.listener, self.ex = make(ctx, connection=f"udpin:127.0.0.1:{self.port}", **params)
        self.ap = autopilot(self.port, **(ap_kwargs or {})).start()
        assert self.spin(8.0, lambda: self.values().get("link_state") == "connected" and len(self.imu) > 20), \
            f"bridge never connected: {self.values()}"

    @property
    def imu(self):
        return self.listener.got[IMU_TOPIC]

    def values(self):
        return self.listener.diag_values()[0]

    def status(self):
        return self.listener.diag_values()[1]

    def spin(self, seconds, until=None):
        return spin(self.ex, seconds, until)

    def counter(self, key):
        return int(self.values().get(key, 0))

    def wait_counter(self, key, at_least=1, timeout_s=3.0):
        assert self.spin(timeout_s, lambda: self.counter(key) >= at_least), f"{key} never reached {at_least}: {self.values()}"
        return self.status()

    def assert_healthy_after(self, n_imu: int, seconds: float = 1.0) -> None:
        """Fresh, correct samples keep coming: stamps near now, attitude and position of the truth."""
        assert self.spin(seconds + 2.0, lambda: len(self.imu) > n_imu + 20)
        now = time.time_ns()
        for m in self.imu[-10:]:
            s = msg_to_telemetry(IMU_TOPIC, m)
            assert now - 2e9 < s.stamp_ns <= now + 5e6
            roll, pitch, _ = rpy_from_quaternion(s.orientation)
            assert abs(roll) <= 0.051 and abs(pitch) <= 0.031
        pose = self.listener.got[POSE_TOPIC][-1]
        assert pose.pose.position.z == pytest.approx(30.0, abs=0.1)

    def injected_published(self) -> int:
        """Published IMU samples that came from an injected packet (roll 3 rad) or are not finite."""
        bad = 0
        for m in self.imu:
            q = (m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w)
            if not all(math.isfinite(v) for v in q) or abs(rpy_from_quaternion(q)[0]) > 1.0:
                bad += 1
        return bad

    def close(self):
        self.ap.close()
        self.node.close()
        self.node.destroy_node()
        self.listener.destroy_node()


@pytest.fixture
def bridge(ros_context):
    b = Bridge(ros_context)
    try:
        yield b
    finally:
        b.close()


def test_garbage_bytes(bridge):
    b = bridge
    n = len(b.imu)
    rng = np.random.default_rng(1)
    for _ in range(5):
        b.ap.send_raw(rng.integers(0, 256, 200, dtype=np.uint8).tobytes().replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x01"))
    status = b.wait_counter("garbage")
    assert status.level == WARN and "garbage" in b.values()["last_problem"]
    b.assert_healthy_after(n)


def test_crc_errors(bridge):
    b = bridge
    n = len(b.imu)
    for _ in range(3):
        b.ap.send_raw(b.ap.bad_crc_packet())
    status = b.wait_counter("crc_errors", 3)
    assert status.level == WARN and "crc_errors" in b.values()["last_problem"]
    b.assert_healthy_after(n)
    assert b.injected_published() == 0


def test_foreign_system_and_component_ids(bridge):
    """Only the configured autopilot (1/1) is followed: a second vehicle (2/1) and another component of
    the same system (1/50) are counted as foreign and none of their values is published."""
    b = bridge
    n = len(b.imu)
    for _ in range(5):
        b.ap.send_raw(b.ap.foreign_packet(2, 1))
        b.ap.send_raw(b.ap.foreign_packet(1, 50))
    b.wait_counter("foreign", 10)
    b.assert_healthy_after(n)
    assert b.injected_published() == 0
    assert b.values()["target"] == "1/1"


@pytest.fixture
def signed_bridge(ros_context, tmp_path):
    key_file = tmp_path / "mavlink.key"
    key_file.write_text(KEY.hex())
    b = Bridge(ros_context, ap_kwargs={"signing_key": KEY}, signing_key_file=str(key_file))
    try:
        yield b
    finally:
        b.close()


def test_signing_rejects_unsigned_and_wrongly_signed(signed_bridge):
    b = signed_bridge
    assert b.values()["signing"] == "on"
    n = len(b.imu)
    for _ in range(3):
        b.ap.send_raw(b.ap.unsigned_packet())
        b.ap.send_raw(b.ap.signed_packet(bytes(32)))  # the wrong key
    status = b.wait_counter("signature_errors", 6)
    assert status.level == WARN and "signature_errors" in b.values()["last_problem"]
    b.assert_healthy_after(n)  # the correctly signed stream goes on
    assert b.injected_published() == 0


@pytest.mark.parametrize("value", [float("nan"), float("inf")], ids=["nan", "inf"])
def test_nan_inf_fields(bridge, value):
    b = bridge
    n = len(b.imu)
    for _ in range(3):
        with b.ap._lock:
            b.ap.conn.mav.attitude_send(b.ap.boot_ns_at(time.time_ns()) // 1_000_000, value, 0.0, 0.0, 0, 0, 0)
        with b.ap._lock:
            b.ap.conn.mav.local_position_ned_send(b.ap.boot_ns_at(time.time_ns()) // 1_000_000, 0.0, value, 0.0, 0, 0, 0)
    status = b.spin(3.0, lambda: b.counter("nan") + b.counter("out_of_range") >= 6) and b.status()
    assert status, f"NaN/inf not counted: {b.values()}"
    assert status.level == WARN
    b.assert_healthy_after(n)
    assert b.injected_published() == 0
    assert all(math.isfinite(p.pose.position.y) for p in b.listener.got[POSE_TOPIC])


def test_link_loss_10s_and_return(bridge):
    b = bridge
    b.ap.go_silent(10.0)
    assert b.spin(6.0, lambda: b.values().get("link_state") == "lost")
    assert b.status().level == ERROR and int(b.values()["link_losses"]) >= 1
    n = len(b.imu)
    assert b.spin(9.0, lambda: b.values().get("link_state") == "connected" and len(b.imu) > n + 20), \
        f"link did not come back: {b.values()}"
    b.assert_healthy_after(len(b.imu))


def test_autopilot_reboot(bridge):
    """time_boot_ms restarts at 0: detected, streams re-requested, stamps stay on the host clock."""
    b = bridge
    b.ap.reboot()  # also forgets every requested rate, as a real autopilot does
    b.wait_counter("reboots_detected", 1, timeout_s=4.0)
    n = len(b.imu)
    b.assert_healthy_after(n, seconds=3.0)
    assert "reboots_detected" in b.values()["last_problem"]
    assert int(b.values()["reboots"]) >= 1


class SilentTimesync(FakeAutopilot):
    """An autopilot that ignores TIMESYNC (older firmware, or a router that filters it)."""

    def _handle(self, m) -> None:
        if m.get_type() != "TIMESYNC":
            super()._handle(m)


def test_timesync_unanswered(ros_context):
    """No TIMESYNC replies: the bridge maps time by the receive-time envelope and says so."""
    b = Bridge(ros_context, autopilot=SilentTimesync)
    try:
        n = len(b.imu)
        b.spin(1.5)
        assert b.values()["time_source"] == "envelope"
        assert b.values()["rtt_ms"] == "unknown"
        b.assert_healthy_after(n)
        # stamps are sample times: a just-received sample is at most a few ms old, never in the future
        for _ in range(5):
            n = len(b.imu)
            assert b.spin(1.0, lambda: len(b.imu) > n)
            age_ms = (time.time_ns() - msg_to_telemetry(IMU_TOPIC, b.imu[-1]).stamp_ns) / 1e6
            assert -2.0 < age_ms < 50.0
    finally:
        b.close()


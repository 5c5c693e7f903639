"""A simulated autopilot speaking real MAVLink 2 over loopback UDP.

It behaves like ArduPilot SITL with ``--out udp:127.0.0.1:PORT``: it sends to
the bridge's ``udpin`` port, sends HEARTBEAT at 1 Hz, streams the messages it
was asked for with SET_MESSAGE_INTERVAL (or REQUEST_DATA_STREAM), answers
TIMESYNC from its own boot clock, which runs with an offset and a skew against
the host clock, and can reboot, fall silent, sign its packets and inject faults.

The truth is known exactly: :meth:`boot_ns_at` gives the autopilot clock at a
host time, and the telemetry is a deterministic function of the autopilot time.

Run standalone: ``python test/fake_autopilot.py PORT`` (Ctrl-C stops it).
"""
from __future__ import annotations

import math
import threading
import time

from bladevib_ros.core.frames import quaternion_from_rpy
from bladevib_ros.io.mavlink_dialect import mavlink, mavutil

STREAM_MESSAGES = {  # REQUEST_DATA_STREAM group -> messages (ArduPilot-like)
    mavlink.MAV_DATA_STREAM_EXTRA1: ["ATTITUDE"],
    mavlink.MAV_DATA_STREAM_POSITION: ["LOCAL_POSITION_NED"],
    mavlink.MAV_DATA_STREAM_EXTRA3: ["DISTANCE_SENSOR", "GIMBAL_DEVICE_ATTITUDE_STATUS"],
}


def truth_attitude(t_s: float) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad, NED/FRD) at autopilot time t_s: a hover with small oscillations."""
    yaw = math.remainder(1.0 + 0.02 * t_s, 2 * math.pi)  # ArduPilot reports yaw in [-pi, pi]
    return 0.05 * math.sin(2 * math.pi * 0.7 * t_s), -0.03 * math.cos(2 * math.pi * 1.3 * t_s), yaw


def truth_position_ned(t_s: float) -> tuple[float, float, float]:
    return 10.0 + 0.2 * math.sin(0.5 * t_s), -5.0 + 0.1 * t_s, -30.0 + 0.05 * math.cos(t_s)


TRUTH_RANGE_CM = 1234
TRUTH_GIMBAL_RPY = (0.0, -0.3, 0.2)  # roll/pitch to the horizon, yaw relative to the vehicle heading


class FakeAutopilot:
    """See module docstring. ``start()`` runs it in a thread; ``close()`` stops it."""

    def __init__(self, port: int, *, system: int = 1, component: int = 1, offset_s: float = 1234.5,
                 skew_ppm: float = 50.0, support_interval: bool = True, signing_key: bytes | None = None,
                 default_rates_hz: dict[str, float] | None = None):
        self.port = port
        self.system, self.component = system, component
        self.skew = skew_ppm * 1e-6
        self.support_interval = support_interval
        self.signing_key = signing_key
        self._boot_host_ns = time.time_ns() - int(offset_s * 1e9)  # "booted offset_s ago"
        self.rates_hz: dict[str, float] = dict(default_rates_hz or {})
        self._next_send: dict[str, float] = {}
        self.silent_until_ns = 0
        self.received: dict[str, int] = {}
        self.commands: list[tuple[int, float, float]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.conn = self._connect()
        self._thread = threading.Thread(target=self._run, name="fake_autopilot", daemon=True)

    def _connect(self):
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.port}", source_system=self.system,
                                          source_component=self.component)
        if self.signing_key is not None:
            conn.setup_signing(self.signing_key, sign_outgoing=True)
        return conn

    # -- truth ------------------------------------------------------------
    def boot_ns_at(self, host_ns: int) -> int:
        """The autopilot clock at host time ``host_ns``: ``(t - t_boot)(1 + skew)``."""
        return int((host_ns - self._boot_host_ns) * (1.0 + self.skew))

    def host_ns_at(self, boot_ns: int) -> int:
        return self._boot_host_ns + int(boot_ns / (1.0 + self.skew))

    # -- control ----------------------------------------------------------
    def start(self) -> FakeAutopilot:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()

    def reboot(self) -> None:
        """Restart the boot clock at zero and forget every requested rate."""
        with self._lock:
            self._boot_host_ns = time.time_ns()
            self.rates_hz.clear()

    def go_silent(self, duration_s: float) -> None:
        """Link drop: neither send nor listen for ``duration_s``."""
        self.silent_until_ns = time.time_ns() + int(duration_s * 1e9)

    def send_raw(self, data: bytes) -> None:
        self.conn.write(data)

    def foreign_packet(self, system: int, component: int) -> bytes:
        """A valid ATTITUDE from another sender (e.g. a second vehicle), signed if we sign."""
        mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        if self.signing_key is not None:
            self._sign(mav, self.signing_key)
        return mav.attitude_encode(1, 3.0, 1.0, 0.0, 0, 0, 0).pack(mav)

    @staticmethod
    def _sign(mav, key: bytes) -> None:
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)  # 10 us units since 2015

    def unsigned_packet(self) -> bytes:
        mav = mavlink.MAVLink(None, srcSystem=self.system, srcComponent=self.component)
        return mav.attitude_encode(self.boot_ns_at(time.time_ns()) // 1_000_000, 3.0, 1.0, 0.0, 0, 0, 0).pack(mav)

    def signed_packet(self, key: bytes) -> bytes:
        """An ATTITUDE from the autopilot's ids, signed with ``key`` (a wrong key when testing)."""
        mav = mavlink.MAVLink(None, srcSystem=self.system, srcComponent=self.component)
        self._sign(mav, key)
        return mav.attitude_encode(self.boot_ns_at(time.time_ns()) // 1_000_000, 3.0, 1.0, 0.0, 0, 0, 0).pack(mav)

    def send_nan_attitude(self) -> None:
        """A well-formed (and signed, if signing) ATTITUDE whose roll is NaN."""
        with self._lock:
            self.conn.mav.attitude_send(self.boot_ns_at(time.time_ns()) // 1_000_000, float("nan"), 0.0, 0.0, 0, 0, 0)

    def bad_crc_packet(self) -> bytes:
        mav = mavlink.MAVLink(None, srcSystem=self.system, srcComponent=self.component)
        buf = bytearray(mav.attitude_encode(1, 0.1, 0.1, 0.1, 0, 0, 0).pack(mav))
        buf[-1] ^= 0xFF
        return bytes(buf)

    # -- loop -------------------------------------------------------------
    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.time_ns()
            silent = now < self.silent_until_ns
            if self.conn.select(0.002) and not silent:
                while (m := self.conn.recv_msg()) is not None:
                    self._handle(m)
            elif silent:
                while self.conn.recv_msg() is not None:  # packets lost on the dropped link
                    pass
            if silent:
                continue
            t = time.monotonic()
            if t >= next_hb:
                next_hb = t + 1.0
                self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                             0, 0, mavlink.MAV_STATE_ACTIVE)
            with self._lock:
                for name, hz in list(self.rates_hz.items()):
                    due = self._next_send.get(name, 0.0)
                    if t >= due:
                        self._next_send[name] = max(due + 1.0 / hz, t - 0.5 / hz)
                        self._send_stream(name)

    def _send_stream(self, name: str) -> None:
        boot_ns = self.boot_ns_at(time.time_ns())
        ms = boot_ns // 1_000_000
        t_s = ms / 1000.0
        mav = self.conn.mav
        if name == "ATTITUDE":
            mav.attitude_send(ms, *truth_attitude(t_s), 0.0, 0.0, 0.0)
        elif name == "LOCAL_POSITION_NED":
            mav.local_position_ned_send(ms, *truth_position_ned(t_s), 0.0, 0.0, 0.0)
        elif name == "DISTANCE_SENSOR":
            mav.distance_sensor_send(ms, 20, 4000, TRUTH_RANGE_CM, mavlink.MAV_DISTANCE_SENSOR_LASER, 0,
                                     mavlink.MAV_SENSOR_ROTATION_NONE, 0)
        elif name == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            x, y, z, w = quaternion_from_rpy(*TRUTH_GIMBAL_RPY)
            mav.gimbal_device_attitude_status_send(0, 0, ms, mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME,
                                                   [w, x, y, z], 0, 0, 0, 0)

    def _handle(self, m) -> None:
        mtype = m.get_type()
        self.received[mtype] = self.received.get(mtype, 0) + 1
        mav = self.conn.mav
        if mtype == "TIMESYNC" and m.tc1 == 0:
            mav.timesync_send(self.boot_ns_at(time.time_ns()), m.ts1)
        elif mtype == "COMMAND_LONG" and m.command == 511:
            self.commands.append((m.command, m.param1, m.param2))
            if not self.support_interval:
                mav.command_ack_send(m.command, mavlink.MAV_RESULT_UNSUPPORTED)
                return
            name = mavlink.mavlink_map[int(m.param1)].msgname if int(m.param1) in mavlink.mavlink_map else None
            with self._lock:
                if name is not None and m.param2 > 0:
                    self.rates_hz[name] = 1e6 / m.param2
                elif name is not None:
                    self.rates_hz.pop(name, None)
            mav.command_ack_send(m.command, mavlink.MAV_RESULT_ACCEPTED)
        elif mtype == "REQUEST_DATA_STREAM":
            with self._lock:
                for name in STREAM_MESSAGES.get(m.req_stream_id, []):
                    if m.start_stop and m.req_message_rate > 0:
                        self.rates_hz[name] = float(m.req_message_rate)
                    else:
                        self.rates_hz.pop(name, None)


if __name__ == "__main__":
    import sys

    ap = FakeAutopilot(int(sys.argv[1])).start()
    try:
        while True:
            time.sleep(1)
    except KeyboardInterrupt:
        ap.close()
